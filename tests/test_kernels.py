"""Compiled kernels (control/solvers/kernels.py) equal their numpy reference on random problems."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.control import jit as control_jit
from youbot_hil.control.agent.vehicle_arm import VehicleArmController, youbot_solvers
from youbot_hil.control.model.levels import TaskLevel, VelocityBounds
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.solvers.icat import IcatConfig, IcatSolver
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.control.tasks.stack import default_stack

needs_jit = pytest.mark.skipif(not kernels.JIT_ENABLED, reason="numba not available or disabled")
seeds = st.integers(0, 2**32 - 1)


def _levels(rng: np.random.Generator, n: int, ms: list[int]) -> list[TaskLevel]:
    out = []
    for k, m in enumerate(ms):
        a = rng.uniform(size=m)
        a[rng.uniform(size=m) < 0.3] = 0.0
        a[rng.uniform(size=m) < 0.3] = 1.0
        J = rng.normal(size=(m, n)) * rng.choice([1e-3, 0.1, 1.0])
        if rng.uniform() < 0.3:  # a strided view, like the reduced TPIK2 rows
            J = np.hstack([J, rng.normal(size=(m, 3))])[:, :n]
        out.append(TaskLevel(f"L{k}", J, rng.normal(size=m), a))
    return out


def _update_both(ref: Any, jit: Any, model: YoubotModel, names: tuple[str, ...]) -> None:
    """Update task ``ref`` on its numpy reference and ``jit`` on the kernels at ``model``;
    the arrays ``names`` agree to 1e-12."""
    ref.jit = False
    assert jit.jit
    ref.update(model)
    jit.update(model)
    for name in names:
        np.testing.assert_allclose(getattr(jit, name), getattr(ref, name), rtol=0, atol=1e-12)


@needs_jit
@settings(max_examples=80, deadline=None)
@given(
    seeds,
    st.sampled_from([5, 8]),
    st.lists(st.integers(1, 9), min_size=1, max_size=6),
    st.sampled_from([1.0, 5.0]),
    st.booleans(),
)
def test_icat_kernel_equals_numpy_reference(
    seed: int, n: int, ms: list[int], eta: float, bounded: bool
) -> None:
    rng = np.random.default_rng(seed)
    levels = _levels(rng, n, ms)
    lim = rng.uniform(0.05, 2.0, size=n)
    bounds = VelocityBounds(-lim, lim) if bounded else None
    cfg = IcatConfig(eta=eta, s_th=float(rng.choice([1e-3, 1e-2])))
    ref, jit = IcatSolver(cfg, n=n), IcatSolver(cfg, n=n)
    ref.jit = False
    assert jit.jit
    r_ref, r_jit = ref.solve(levels, bounds), jit.solve(levels, bounds)
    scale = 1.0 + float(np.abs(r_ref.ydot).max())
    np.testing.assert_allclose(r_jit.ydot, r_ref.ydot, rtol=0, atol=1e-8 * scale)
    for p_jit, p_ref in zip(r_jit.projectors, r_ref.projectors, strict=True):
        np.testing.assert_allclose(p_jit, p_ref, rtol=0, atol=1e-8)


@needs_jit
@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(1, 8))
def test_jacobi_eigh_decomposes_symmetric_matrices(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(rng.integers(1, 9), n)) * rng.choice([1e-4, 1.0, 10.0])
    M = X.T @ X
    w, V = kernels._jacobi_eigh_c(M)
    np.testing.assert_allclose(V.T @ V, np.eye(n), atol=1e-12)
    np.testing.assert_allclose((V * w) @ V.T, M, atol=1e-12 * (1.0 + np.abs(M).max()))
    np.testing.assert_allclose(
        np.sort(w), np.linalg.eigvalsh(M), atol=1e-12 * (1 + np.abs(M).max())
    )


def test_warmup_reports_times() -> None:
    times = control_jit.warmup()
    assert set(times) >= {"icat"}
    assert all(t >= 0.0 for t in times.values())
    if not kernels.JIT_ENABLED:
        assert all(t == 0.0 for t in times.values())


@needs_jit
@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(1, 3), st.booleans(), st.booleans(), st.booleans())
def test_obstacle_kernel_equals_numpy_reference(
    seed: int, count: int, joints: bool, links: bool, base: bool
) -> None:
    from youbot_hil.control.model.youbot import YoubotModel
    from youbot_hil.control.tasks.obstacle import Hemisphere, ObstacleTask

    if not (joints or links or base):
        joints = True
    rng = np.random.default_rng(seed)
    model = YoubotModel()
    q = model.neutral()
    q[:5] += rng.uniform(-0.8, 0.8, size=5)
    q[5:] = rng.uniform(-0.5, 0.5, size=3)
    model.update(q)
    obs = []
    for _ in range(count):
        near = model.chain_points()[rng.integers(0, 6)]
        c = near[:2] + rng.normal(scale=0.25, size=2)
        obs.append(Hemisphere((float(c[0]), float(c[1]), 0.0), float(rng.uniform(0.05, 0.4))))
    ref = ObstacleTask(obs, joints=joints, links=links, base=base)
    jit = ObstacleTask(obs, joints=joints, links=links, base=base)
    _update_both(ref, jit, model, ("x", "xdot", "a_int", "J", "points"))


@needs_jit
@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(1, 3), st.booleans())
def test_object_kernel_equals_numpy_reference(seed: int, count: int, box: bool) -> None:
    """The carried object's rows: points, distances, activations, rates and Jacobians."""
    import pinocchio as pin

    from youbot_hil.control.tasks.carried import ObjectAvoidanceTask, ObjectBox, ObjectCapsule

    rng = np.random.default_rng(seed)
    offset = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-0.5, 0.5, 3)), rng.uniform(-0.1, 0.1, 3))
    model = YoubotModel(tool_offset=offset)
    q = model.neutral()
    q[:5] += rng.uniform(-0.8, 0.8, size=5)
    q[5:] = rng.uniform(-0.5, 0.5, size=3)
    model.update(q)
    tool = model.tool_placement().translation
    obs = []
    for _ in range(count):
        c = tool[:2] + rng.normal(scale=0.4, size=2)
        obs.append(Hemisphere((float(c[0]), float(c[1]), 0.0), float(rng.uniform(0.05, 0.4))))
    shape = (
        ObjectBox(tuple(rng.uniform(0.02, 0.5, 3)))
        if box
        else ObjectCapsule(tuple(rng.uniform(-0.8, 0.8, 3)), tuple(rng.uniform(-0.8, 0.8, 3)),
                           float(rng.uniform(0.01, 0.1)))
    )  # fmt: skip
    ref = ObjectAvoidanceTask(shape, obs, delta=float(rng.uniform(0.05, 0.5)))
    jit = ObjectAvoidanceTask(shape, obs, delta=ref.delta)
    _update_both(ref, jit, model, ("x", "xdot", "a_int", "points"))
    # an obstacle centre inside the box has no normal (its direction is rounding noise)
    defined = np.linalg.norm(ref.points - ref.centers, axis=1) > 1e-9
    np.testing.assert_allclose(jit.J[defined], ref.J[defined], rtol=0, atol=1e-12)


@needs_jit
@settings(max_examples=80, deadline=None)
@given(seeds, st.floats(0.0, 1.0))
def test_joint_limits_kernel_equals_numpy_reference(seed: int, near: float) -> None:
    from youbot_hil.control.model.youbot import YoubotModel
    from youbot_hil.control.tasks.limits import JointLimitsTask

    rng = np.random.default_rng(seed)
    model = YoubotModel()
    lo, hi = model.arm_lower_view, model.arm_upper_view
    q = model.neutral()
    # near the limits with probability `near`, else anywhere in range
    edge = np.where(rng.uniform(size=5) < 0.5, lo, hi) + rng.uniform(-0.3, 0.3, size=5)
    q[:5] = np.where(rng.uniform(size=5) < near, edge, rng.uniform(lo, hi))
    model.update(q)
    ref, jit = JointLimitsTask(lo, hi), JointLimitsTask(lo, hi)
    _update_both(ref, jit, model, ("x", "xdot", "a_int", "J"))


@needs_jit
@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.5, 1.5) | st.just(0.0), min_size=3, max_size=3))
def test_base_limit_kernel_equals_numpy_reference(v: list[float]) -> None:
    from youbot_hil.control.model.youbot import YoubotModel
    from youbot_hil.control.tasks.velocity import BaseVelocityLimitTask

    model = YoubotModel()
    ref, jit = BaseVelocityLimitTask(), BaseVelocityLimitTask()
    ref.jit = False
    assert jit.jit
    for task in (ref, jit):
        task.observe(np.array(v))
        task.update(model)
    for name in ("x", "xdot", "a_int", "J"):
        np.testing.assert_allclose(getattr(jit, name), getattr(ref, name), rtol=0, atol=1e-12)


@needs_jit
@settings(max_examples=40, deadline=None)
@given(seeds, st.sampled_from([5, 8]), st.lists(st.integers(1, 9), min_size=1, max_size=6))
def test_solve_rows_equals_solve_of_the_levels(seed: int, n: int, ms: list[int]) -> None:
    rng = np.random.default_rng(seed)
    levels = _levels(rng, n, ms)
    J = np.vstack([lv.J for lv in levels])
    xdot = np.concatenate([lv.xdot for lv in levels])
    A = np.concatenate([lv.A for lv in levels])
    ends = np.cumsum(ms).astype(np.int64)
    starts = (ends - np.asarray(ms)).astype(np.int64)
    lim = rng.uniform(0.05, 2.0, size=n)
    bounds = VelocityBounds(-lim, lim)
    ref = IcatSolver(n=n)
    ref.jit = False
    r_ref = ref.solve(levels, bounds)
    r_rows = IcatSolver(n=n).solve_rows(J, xdot, A, starts, ends, bounds)
    np.testing.assert_allclose(
        r_rows.ydot, r_ref.ydot, rtol=0, atol=1e-8 * (1 + np.abs(r_ref.ydot).max())
    )
    for p_rows, p_ref in zip(r_rows.projectors, r_ref.projectors, strict=True):
        np.testing.assert_allclose(p_rows, p_ref, rtol=0, atol=1e-8)


def _controller(jit: bool) -> VehicleArmController:
    model = YoubotModel()
    target = model.tool_placement()
    target.translation += np.array([0.4, 0.2, -0.1])
    stack = default_stack(model, target, [Hemisphere((0.9, 0.3, 0.0), 0.25)])
    ctrl = VehicleArmController(model, stack.manager, stack.tool, *youbot_solvers())
    if not jit:
        ctrl._stack.jit = False
        for solver in (ctrl.solver, ctrl.arm_solver):
            solver.jit = False  # type: ignore[union-attr]
        for lv in ctrl.actions.hierarchy:
            for task in lv.tasks:
                if hasattr(task, "jit"):
                    task.jit = False
    return ctrl


@needs_jit
@settings(max_examples=25, deadline=None)
@given(seeds)
def test_controller_with_kernels_equals_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    jit, ref = _controller(True), _controller(False)
    q = jit.model.neutral()
    q[:5] += rng.uniform(-1.0, 1.0, size=5)
    q[5:] = rng.uniform(-0.3, 0.3, size=3)
    v = rng.uniform(-0.4, 0.4, size=3)
    t = float(rng.uniform(0.0, 3.0))
    x_tilde = rng.uniform(-0.1, 0.1, size=6)  # cooperative: TPIK2 corrects TPIK1's arm part

    def tick(ctrl: VehicleArmController) -> tuple[np.ndarray, ...]:
        alone = (ctrl.tpik1(q, t).ydot, ctrl.tpik2(q, v, t))
        coop = (ctrl.tpik1(q, t, x_tilde).ydot, ctrl.tpik2(q, v, t, x_tilde))
        return (*alone, *coop, np.array([ctrl.last_residual]))

    out_jit = tick(jit)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(kernels, "JIT_ENABLED", False)
        out_ref = tick(ref)
    for a, b in zip(out_jit, out_ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)


@needs_jit
@settings(max_examples=60, deadline=None)
@given(seeds, st.floats(0.0, 2.0), st.floats(0.0, 2.0))
def test_shape_and_tool_kernels_equal_numpy_reference(seed: int, lin: float, ang: float) -> None:
    import pinocchio as pin

    from youbot_hil.control.tasks.limits import ArmShapeTask
    from youbot_hil.control.tasks.tool import ToolPoseTask

    rng = np.random.default_rng(seed)
    model = YoubotModel()
    q = model.neutral()
    q[:5] += rng.uniform(-1.0, 1.0, size=5)
    model.update(q)
    target = model.tool_placement() * pin.exp6(
        pin.Motion(rng.normal(size=6) * np.array([lin, lin, lin, ang, ang, ang]))
    )
    twist = rng.normal(size=6) * 0.1
    weights = rng.uniform(size=5)
    tasks = []
    for jit in (True, False):
        shape = ArmShapeTask(model.neutral()[:5], weights=weights)
        tool = ToolPoseTask(target, max_linear=0.2, max_angular=0.5)
        tool.set_target(target, twist)
        shape.jit = tool.jit = jit
        shape.update(model)
        tool.update(model)
        tasks.append((shape, tool))
    for t_jit, t_ref in zip(tasks[0], tasks[1], strict=True):
        for name in ("x", "xdot", "a_int", "J"):
            np.testing.assert_allclose(
                getattr(t_jit, name), getattr(t_ref, name), rtol=0, atol=1e-12
            )


@needs_jit
def test_warmup_covers_every_signature_a_run_uses() -> None:
    """After ``jit.warmup`` no kernel gets a new signature in a run: a new one is compiled
    (seconds) or loaded from the cache (~0.1 s) inside a control tick, past the motor
    controllers' 100 ms command timeout."""
    from youbot_hil.tools.demo.lockstep import LockstepDemo
    from youbot_hil.tools.demo.scenario import load_scenario

    control_jit.warmup(None)
    before = {id(d): len(d.signatures) for d in kernels.COMPILED}
    demo = LockstepDemo(load_scenario(None), seed=0)
    try:
        demo.start()
        demo.run(3.0)
    finally:
        demo.close()
    new = {
        d.py_func.__name__: d.signatures[before[id(d)] :]
        for d in kernels.COMPILED
        if len(d.signatures) != before[id(d)]
    }
    assert new == {}
