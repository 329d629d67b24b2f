"""Vehicle-arm coordination: closed-loop kinematic simulations, TPIK2 forms, cooperation terms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.agent.vehicle_arm import (
    YOUBOT_ICAT_ARM,
    ControllerLimits,
    VehicleArmController,
    youbot_solvers,
)
from youbot_hil.control.model.youbot import (
    BASE_BOTTOM_Z,
    BASE_LENGTH,
    BASE_WIDTH,
    READY_POSE,
    YoubotModel,
)
from youbot_hil.control.solvers.hqp import HqpSolver
from youbot_hil.control.solvers.icat import IcatSolver
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.control.tasks.stack import DefaultStack, default_stack

DT = 0.02  # TPIK1 period [s]
ARM_TICKS = 5  # TPIK2 runs 5x faster (250 Hz)


def integrate(q: np.ndarray, arm: np.ndarray, base: np.ndarray, dt: float) -> None:
    c, s = np.cos(q[7]), np.sin(q[7])
    q[:5] += dt * arm
    q[5] += dt * (c * base[0] - s * base[1])
    q[6] += dt * (s * base[0] + c * base[1])
    q[7] += dt * base[2]


def make(
    offset: tuple[float, float, float], obstacles: tuple[Hemisphere, ...] = (), qp: bool = False
) -> tuple[VehicleArmController, DefaultStack, pin.SE3]:
    m = YoubotModel()
    m.update(m.neutral())
    target = m.tool_placement()
    target.translation += np.array(offset)
    st_ = default_stack(m, target, obstacles)
    if qp:
        ctrl = VehicleArmController(m, st_.manager, st_.tool, HqpSolver(), HqpSolver(n=5))
    else:
        ctrl = VehicleArmController(m, st_.manager, st_.tool, *youbot_solvers())
    return ctrl, st_, target


def run(
    ctrl: VehicleArmController,
    seconds: float,
    q: np.ndarray,
    disturbance=None,  # type: ignore[no-untyped-def]
    watch=None,  # type: ignore[no-untyped-def]
) -> np.ndarray:
    """Closed loop: TPIK1 at 50 Hz -> base; TPIK2 at 250 Hz on the measured base twist."""
    t = 0.0
    for _ in range(int(seconds / DT)):
        base_cmd = ctrl.tpik1(q, t).base_twist
        for _ in range(ARM_TICKS):
            base = base_cmd + (disturbance(t) if disturbance is not None else 0.0)
            arm = ctrl.tpik2(q, base, t)
            integrate(q, arm, base, DT / ARM_TICKS)
            t += DT / ARM_TICKS
            if watch is not None:
                watch(q)
    return q


def tool_error(ctrl: VehicleArmController, q: np.ndarray, target: pin.SE3) -> tuple[float, float]:
    ctrl.model.update(q)
    tool = ctrl.model.tool_placement()
    pos = float(np.linalg.norm(tool.translation - target.translation))
    rot = float(np.linalg.norm(pin.log3(target.rotation @ tool.rotation.T)))
    return pos, rot


@pytest.mark.slow
@pytest.mark.parametrize("qp", [False, True])
def test_reach_target_within_joint_limits(qp: bool) -> None:
    ctrl, st_, target = make((0.5, 0.3, 0.0), qp=qp)
    st_.shape.preferred[1] = ctrl.model.arm_lower[1] - 0.3  # asks joint 2 beyond its limit
    lo, hi = ctrl.model.arm_lower, ctrl.model.arm_upper
    worst = [np.inf]

    def watch(q: np.ndarray) -> None:
        worst[0] = min(worst[0], float(np.min(q[:5] - lo)), float(np.min(hi - q[:5])))

    q = run(ctrl, 12.0, ctrl.model.neutral(), watch=watch)
    pos, rot = tool_error(ctrl, q, target)
    assert pos < 0.01 and rot < 0.02
    assert worst[0] > 0.0  # never outside the real limits
    assert q[1] - lo[1] > 0.03  # the joint-limit task held joint 2 inside its margin


def robot_clearance(m: YoubotModel, q: np.ndarray, ob: Hemisphere) -> float:
    """Smallest distance from the obstacle centre to the joint frames, densely sampled link
    segments and the base footprint rectangle (independent of the task's geometry)."""
    m.update(q)
    c = np.array(ob.center)
    chain = m.chain_points()
    s = np.linspace(0.0, 1.0, 21)[:, None]
    pts = [chain[:5]]
    pts += [chain[i] + s * (chain[i + 1] - chain[i]) for i in range(5)]
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, 41), np.linspace(-0.5, 0.5, 31))
    local = np.stack([u.ravel() * BASE_LENGTH, v.ravel() * BASE_WIDTH], axis=1)
    xy = q[5:7] + local @ m.base_rotation2().T
    pts.append(np.column_stack([xy, np.full(len(xy), BASE_BOTTOM_Z)]))
    return float(np.min(np.linalg.norm(np.vstack(pts) - c, axis=1)))


@pytest.mark.slow
def test_pass_a_hemisphere_obstacle() -> None:
    ob = Hemisphere((1.2, 0.12, 0.0), 0.3)
    ctrl, _, target = make((2.0, 0.0, 0.0), (ob,))
    clearance = [np.inf]
    heading = [0.0]

    def watch(q: np.ndarray) -> None:
        clearance[0] = min(clearance[0], robot_clearance(ctrl.model, q, ob))
        heading[0] = max(heading[0], abs(float(q[7])))

    q = ctrl.model.neutral()
    start = robot_clearance(ctrl.model, q, ob)
    q = run(ctrl, 25.0, q, watch=watch)
    pos, _ = tool_error(ctrl, q, target)
    assert start > ob.radius + 0.2  # it started clear, then had to pass the obstacle
    assert clearance[0] > ob.radius  # no joint frame, link point or base point inside r
    assert pos < 0.02  # and got past it to the target (stepping aside: ~22 s, turning: 18 s)
    # the base stepped aside instead of turning: heading within the task's limit (20
    # degrees) plus what the obstacle level, above it, took (the target does not turn)
    assert heading[0] < np.radians(25.0)


@pytest.mark.slow
def test_tpik2_compensates_base_disturbance() -> None:
    """Longitudinal wheel slip (up to 0.05 m/s): the 5-DOF arm can absorb base motion in its
    own plane (x, z, pitch) exactly; lateral slip at a fixed tool orientation it cannot."""

    def slip(t: float) -> np.ndarray:
        return np.array([0.05 * np.sin(2.0 * t), 0.0, 0.0])

    ctrl, _, target = make((0.3, 0.1, 0.0))
    q = run(ctrl, 6.0, ctrl.model.neutral())  # converge first
    assert tool_error(ctrl, q, target)[0] < 0.01
    worst = [0.0]

    def watch(qq: np.ndarray) -> None:
        worst[0] = max(worst[0], tool_error(ctrl, qq, target)[0])

    run(ctrl, 4.0, q, disturbance=slip, watch=watch)
    # without TPIK2 the tool would drift with the base (~0.1 m/s for seconds); with it the
    # arm absorbs the measured base motion
    assert worst[0] < 0.005
    # baseline: actuate TPIK1's own arm part instead (the whole-body solution)
    ctrl2, _, _ = make((0.3, 0.1, 0.0))
    q2 = run(ctrl2, 6.0, ctrl2.model.neutral())
    drift = 0.0
    t = 0.0
    for _ in range(int(4.0 / DT)):
        r = ctrl2.tpik1(q2, t)
        integrate(q2, r.ydot[:5], r.base_twist + slip(t), DT)
        t += DT
        drift = max(drift, tool_error(ctrl2, q2, target)[0])
    assert drift > 3.0 * worst[0]


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.floats(-0.3, 0.3), min_size=5, max_size=5),
    st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
)
def test_reduced_tpik2_equals_stacked(dq: list[float], v: list[float]) -> None:
    """Eliminating the vehicle level gives the literal stacked TPIK2 (up to regularization)."""
    m = YoubotModel()
    q = np.array([*(np.array(READY_POSE) + dq), 0.2, -0.1, 0.4])
    m.update(m.neutral())
    target = m.tool_placement()
    target.translation += np.array([0.3, 0.2, 0.0])
    st1 = default_stack(m, target)
    reduced = VehicleArmController(m, st1.manager, st1.tool, *youbot_solvers())
    st2 = default_stack(m, target)
    # the stacked form solves TPIK2 with its one solver: the arm tuning, to compare alike
    stacked = VehicleArmController(m, st2.manager, st2.tool, IcatSolver(YOUBOT_ICAT_ARM))
    a = reduced.tpik2(q, np.array(v), 5.0)
    b = stacked.tpik2(q, np.array(v), 5.0)
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_qp_and_icat_controllers_agree_without_active_bounds() -> None:
    ci, _, _ = make((0.1, 0.05, 0.0))
    cq, _, _ = make((0.1, 0.05, 0.0), qp=True)
    q = ci.model.neutral()
    r1, r2 = ci.tpik1(q, 1.0), cq.tpik1(q, 1.0)
    np.testing.assert_allclose(r1.ydot, r2.ydot, atol=1e-3)
    # (TPIK2 is not compared: its 6-D tool level on the 5-DOF arm is overdetermined and
    # ill-conditioned, sigma_min ~0.03, where iCAT's damping and the QP legitimately differ)


def test_cooperation_report_and_top_priority_x_tilde() -> None:
    ctrl, _, _ = make((0.3, 0.2, 0.0))
    q = ctrl.model.neutral()
    r = ctrl.tpik1(q, 1.0, report=True)
    assert r.tool_velocity is not None and r.admissible is not None
    j_t = ctrl.model.tool_jacobian()
    np.testing.assert_allclose(r.tool_velocity, j_t @ r.ydot)
    h = r.admissible
    np.testing.assert_allclose(h, h.T, atol=1e-12)
    w = np.linalg.eigvalsh(h)
    assert np.all(w > -1e-9) and np.all(w < 1 + 1e-9)
    assert w.min() > 0.9  # 8 DOF, nothing active above the tool level: all 6 directions
    x_tilde = np.array([0.05, -0.02, 0.01, 0.0, 0.0, 0.1])
    r2 = ctrl.tpik1(q, 1.0, x_tilde=x_tilde)
    assert r2.levels[0] == "cooperative_velocity"
    np.testing.assert_allclose(j_t @ r2.ydot, x_tilde, atol=1e-3)
    arm = ctrl.tpik2(q, r2.base_twist, 1.0, x_tilde=x_tilde)
    np.testing.assert_allclose(j_t @ np.concatenate([arm, r2.base_twist]), x_tilde, atol=1e-3)


def _reach_controller(limits: ControllerLimits | None) -> tuple[VehicleArmController, np.ndarray]:
    m = YoubotModel()
    st_ = default_stack(m, m.tool_placement())
    ctrl = VehicleArmController(m, st_.manager, st_.tool, *youbot_solvers(), limits=limits)
    return ctrl, ctrl.model.neutral()


ACC = (1.5, 1.5, 1.5, 1.5, 1.5)  # the driver's arm ramp [rad/s^2]


Lag = tuple[VehicleArmController, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _joint_3_lags() -> Lag:
    """The arm runs at the velocity the hierarchy asks, but joint 3 lags by 0.1 rad/s; one
    TPIK2 of a controller that knows the arm's 1.5 rad/s^2 -> (controller, its output,
    x_tilde, the velocities asked without that knowledge, the arm's velocities now)."""
    x_tilde = np.array([0.12, 0.04, -0.03, 0.0, 0.08, 0.0])
    free, q = _reach_controller(None)
    wanted = free.tpik2(q, np.zeros(3), 1.0, x_tilde)
    held, _ = _reach_controller(ControllerLimits(arm_acceleration=ACC))
    now = wanted.copy()
    now[2] -= 0.1
    out = held.tpik2(q, np.zeros(3), 1.0, x_tilde, arm_velocity=now, dt=0.004)
    return held, out, x_tilde, wanted, now


def test_tpik2_commands_only_reachable_arm_velocities() -> None:
    """Joint 3 is held at what it reaches in one period (4 ms), and the other joints take
    over what they can."""
    held, out, x_tilde, wanted, now = _joint_3_lags()
    step = np.array(ACC) * 0.004
    assert np.all(out >= now - step - 1e-12) and np.all(out <= now + step + 1e-12)
    assert held.reach_limited == 1
    # holding and solving again is no worse for the top task than clipping each joint
    j_t = held.model.tool_jacobian()
    clipped = np.clip(wanted, now - step, now + step)
    miss_clip = np.linalg.norm(j_t[:, :5] @ clipped - x_tilde)
    assert held.last_residual <= miss_clip + 1e-9
    assert held.last_residual < 0.999 * miss_clip  # ... and here strictly better


def test_tpik2_holding_a_joint_compiles_nothing_in_the_tick() -> None:
    """The re-solves run on arrays of the types jit.warmup compiled for: a held joint on a
    fresh machine must not start a compile inside a control tick."""
    from youbot_hil.control import jit
    from youbot_hil.control.solvers import kernels

    if not kernels.JIT_ENABLED:
        pytest.skip("the compiled kernels are disabled here")
    jit.warmup()
    before = set(kernels.icat_solve_rows_c.signatures)
    held, *_ = _joint_3_lags()
    assert held.reach_limited == 1
    assert set(kernels.icat_solve_rows_c.signatures) == before


def test_tpik2_reachable_box_changes_nothing_it_does_not_bind() -> None:
    x_tilde = np.array([0.05, -0.02, 0.01, 0.0, 0.0, 0.1])
    free, q = _reach_controller(None)
    wanted = free.tpik2(q, np.zeros(3), 1.0, x_tilde)
    held, _ = _reach_controller(ControllerLimits(arm_acceleration=ACC))
    out = held.tpik2(q, np.zeros(3), 1.0, x_tilde, arm_velocity=wanted, dt=0.004)
    np.testing.assert_array_equal(out, wanted)
    assert held.reach_limited == 0
    # without the arm's velocity (or with dt = 0) nothing is limited either
    np.testing.assert_array_equal(held.tpik2(q, np.zeros(3), 1.0, x_tilde), wanted)


@pytest.mark.parametrize("acc", [(1.5,) * 4, (1.5, 1.5, 0.0, 1.5, 1.5), (1.5, np.nan, 1, 1, 1)])
def test_controller_limits_reject_bad_arm_accelerations(acc: tuple[float, ...]) -> None:
    with pytest.raises(ConfigError, match=r"arm acceleration|finite and > 0"):
        ControllerLimits(arm_acceleration=acc)


def test_admissible_space_shrinks_when_a_safety_level_is_active() -> None:
    ctrl, _, _ = make((0.3, 0.2, 0.0))
    q = ctrl.model.neutral()
    q[1] = ctrl.model.arm_lower[1] + 0.06  # joint 2 in its limit band: the level above holds it
    q[4] = ctrl.model.arm_lower[4] + 0.06
    q[0] = ctrl.model.arm_lower[0] + 0.06
    r = ctrl.tpik1(q, 1.0, report=True)
    assert r.admissible is not None
    assert "physical" in r.levels
    w = np.linalg.eigvalsh(r.admissible)
    assert np.all(w < 1 + 1e-9)
    assert np.sum(w) < 5.9  # some tool direction is (partly) taken by the limits


def test_bad_inputs() -> None:
    ctrl, st_, _ = make((0.3, 0.2, 0.0))
    q = ctrl.model.neutral()
    with pytest.raises(CommandError):
        ctrl.tpik2(q, np.array([np.nan, 0.0, 0.0]), 0.0)
    with pytest.raises(CommandError):
        ctrl.tpik1(q, 0.0, x_tilde=np.zeros(3))
    m = YoubotModel()
    other = default_stack(m)
    with pytest.raises(ConfigError):
        VehicleArmController(m, other.manager, st_.tool, IcatSolver())


@settings(max_examples=20, deadline=None)
@given(
    arm=st.lists(st.floats(-0.5, 0.5), min_size=5, max_size=5),
    twist=st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6),
)
def test_tpik2_tracks_the_cooperative_velocity_where_tpik1_did(
    arm: list[float], twist: list[float]
) -> None:
    """With the base doing what TPIK1 asked, TPIK2 (solving the correction to TPIK1's arm
    part) leaves no more cooperative residual than TPIK1; the full re-solve is damped."""
    ctrl, _, _ = make((0.0, 0.0, 0.0))
    q = ctrl.model.neutral()
    q[:5] += arm
    x_tilde = np.array(twist)
    r1 = ctrl.tpik1(q, 5.0, x_tilde=x_tilde)
    res1 = float(np.linalg.norm(ctrl.model.tool_jacobian() @ r1.ydot - x_tilde))
    ctrl.tpik2(q, r1.base_twist, 5.0, x_tilde)
    assert ctrl.last_residual <= res1 + 1e-6
    ctrl.use_prior = False
    ctrl.tpik2(q, r1.base_twist, 5.0, x_tilde)
    assert ctrl.last_residual >= -1e-12


def test_tpik2_correction_keeps_only_the_safety_levels() -> None:
    """The optimisation levels shaped TPIK1's solution; in TPIK2's correction they would
    leak into the arm's weak directions. A different preferred arm shape changes TPIK1,
    never the correction to the same prior (the agent's solvers: IcatSolver defaults)."""
    m = YoubotModel()
    st_ = default_stack(m)
    ctrl = VehicleArmController(m, st_.manager, st_.tool, IcatSolver(), IcatSolver(n=5))
    q = ctrl.model.neutral()
    q[:5] = (3.24, 2.03, -1.04, 0.51, 2.95)  # near-singular arm (sigma_min 0.07, obstacle-ahead)
    x_tilde = np.array([0.05, 0.02, 0.0, 0.0, 0.0, 0.1])
    r1 = ctrl.tpik1(q, 5.0, x_tilde=x_tilde)
    measured = r1.base_twist + np.array([0.01, -0.01, 0.02])  # the base did not quite follow
    first = ctrl.tpik2(q, measured, 5.0, x_tilde)
    st_.shape.preferred[:] += 0.8
    again = ctrl.tpik2(q, measured, 5.0, x_tilde)
    np.testing.assert_allclose(again, first, atol=1e-12)
    ctrl.use_prior = False  # the full re-solve still carries them
    assert not np.allclose(ctrl.tpik2(q, measured, 5.0, x_tilde), first, atol=1e-6)


def _fused_pair() -> tuple[VehicleArmController, VehicleArmController]:
    """Two TPIK2 controllers that differ only in the compiled reduced solve (an obstacle
    near the arm, the driver's arm ramp known)."""
    out = []
    for fused in (True, False):
        m = YoubotModel()
        obstacle = Hemisphere((0.45, 0.1, 0.0), 0.12)
        st_ = default_stack(m, m.tool_placement(), (obstacle,))
        limits = ControllerLimits(arm_acceleration=ACC)
        ctrl = VehicleArmController(m, st_.manager, st_.tool, *youbot_solvers(), limits=limits)
        ctrl.fused = fused
        out.append(ctrl)
    return out[0], out[1]


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.05, 0.95), min_size=5, max_size=5),
    st.lists(st.floats(-0.15, 0.15), min_size=6, max_size=6),
    st.lists(st.floats(-0.6, 0.6), min_size=5, max_size=5),
    st.sampled_from([0.0, 0.004, 0.012]),
    st.booleans(),
)
def test_the_compiled_tpik2_is_the_numpy_path(
    frac: list[float], xt: list[float], arm_now: list[float], dt: float, cooperative: bool
) -> None:
    """kernels.tpik2_reduced gives the numpy path's arm velocities bit for bit, with and
    without TPIK1's prior and the reachable velocities (joints held or not), and the same
    count of held solves; the residual (a diagnostic, a BLAS dot there) to round-off."""
    from youbot_hil.control.solvers import kernels

    if not kernels.JIT_ENABLED:
        pytest.skip("the compiled kernels are disabled here")
    fused, numpy_path = _fused_pair()
    lo, hi = fused.model.arm_lower, fused.model.arm_upper
    q = np.concatenate([lo + np.array(frac) * (hi - lo), [0.1, -0.05, 0.3]])
    x_tilde = np.array(xt) if cooperative else None
    twist = np.array([0.05, -0.02, 0.1])
    for ctrl in (fused, numpy_path):
        if x_tilde is not None:  # the cooperative TPIK1 sets the prior
            ctrl.tpik1(q, 1.0, x_tilde=x_tilde)
    outs = [c.tpik2(q, twist, 1.0, x_tilde, np.array(arm_now), dt) for c in (fused, numpy_path)]
    np.testing.assert_array_equal(outs[0], outs[1])
    assert fused.reach_limited == numpy_path.reach_limited
    assert fused.last_residual == pytest.approx(numpy_path.last_residual, rel=1e-12, abs=1e-15)


def test_the_compiled_tpik2_refuses_a_non_finite_solution() -> None:
    """A NaN in the stack (a task gone wrong past its own checks) is a SolverError from the
    compiled path too, never a NaN command."""
    from youbot_hil.common.errors import SolverError
    from youbot_hil.control.solvers import kernels

    if not kernels.JIT_ENABLED:
        pytest.skip("the compiled kernels are disabled here")
    fused, _ = _fused_pair()
    q = fused.model.neutral()
    fused.arm_prior[:] = np.nan  # a corrupted prior reaches the references unchecked
    fused._prior_valid = True
    with pytest.raises(SolverError, match="TPIK2"):
        fused.tpik2(q, np.zeros(3), 1.0, np.zeros(6), np.zeros(5), 0.004)
