"""The task library: values, Jacobians (against finite differences), references, activations."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.model.youbot import READY_POSE, YoubotModel
from youbot_hil.control.tasks import (
    ArmShapeTask,
    BaseVelocityLimitTask,
    CooperativeVelocityTask,
    DampingTask,
    Hemisphere,
    JointLimitsTask,
    ManipulabilityTask,
    ObstacleTask,
    ToolPoseTask,
    VehicleVelocityTask,
    closest_on_segment,
)

MODEL = YoubotModel()
H = 1e-6


def ready(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return np.array([*READY_POSE, x, y, yaw])


def step(q: np.ndarray, ydot: np.ndarray, h: float) -> np.ndarray:
    out = q.copy()
    out[:5] += h * ydot[:5]
    c, s = np.cos(q[7]), np.sin(q[7])
    out[5] += h * (c * ydot[5] - s * ydot[6])
    out[6] += h * (s * ydot[5] + c * ydot[6])
    out[7] += h * ydot[7]
    return out


@st.composite
def arm_configs(draw: st.DrawFn) -> np.ndarray:
    lo, hi = MODEL.arm_lower, MODEL.arm_upper
    frac = np.array([draw(st.floats(0.05, 0.95)) for _ in range(5)])
    yaw = draw(st.floats(-np.pi, np.pi))
    return np.array([*(lo + frac * (hi - lo)), 0.0, 0.0, yaw])


def test_joint_limits_activation_and_reference() -> None:
    m = YoubotModel()
    task = JointLimitsTask(m.arm_lower, m.arm_upper, margin=0.05, band=0.15, gain=2.0)
    m.update(ready())
    task.update(m)
    assert np.all(task.a_int == 0.0)
    q = ready()
    q[1] = m.arm_lower[1] + 0.05  # at the margin: fully active, pushed up
    q[3] = m.arm_upper[3] - 0.1  # inside the upper band: partly active, pushed down
    m.update(q)
    task.update(m)
    assert task.a_int[1] == pytest.approx(1.0)
    assert 0.0 < task.a_int[3] < 1.0
    assert task.xdot[1] > 0.0 and task.xdot[3] < 0.0
    assert task.xdot[1] == pytest.approx(min(2.0 * 0.15, 0.5))
    np.testing.assert_array_equal(task.J[:, :5], np.eye(5))
    with pytest.raises(ConfigError):
        JointLimitsTask(m.arm_lower, m.arm_upper, margin=-0.1)


def test_tool_pose_task() -> None:
    m = YoubotModel()
    m.update(ready())
    target = m.tool_placement()
    task = ToolPoseTask(target, gain=1.0, max_linear=0.2, max_angular=0.5)
    task.update(m)
    assert np.allclose(task.xdot, 0.0, atol=1e-12)
    np.testing.assert_allclose(task.J, m.tool_jacobian())
    far = target.copy()
    far.translation += np.array([1.0, 0.0, 0.0])
    far.rotation = pin.utils.rpyToMatrix(0.0, 0.0, 1.0) @ far.rotation
    task.set_target(far)
    task.update(m)
    assert np.linalg.norm(task.xdot[:3]) == pytest.approx(0.2)  # saturated
    assert np.linalg.norm(task.xdot[3:]) == pytest.approx(0.5)
    np.testing.assert_allclose(task.xdot[:3] / 0.2, [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(task.xdot[3:] / 0.5, [0.0, 0.0, 1.0], atol=1e-9)
    with pytest.raises(ConfigError):
        ToolPoseTask(target, gain=-1.0)


@settings(max_examples=15, deadline=None)
@given(arm_configs())
def test_manipulability_jacobian(q: np.ndarray) -> None:
    m = YoubotModel()
    task = ManipulabilityTask(mu_min=0.05, band=0.05)  # active almost everywhere
    m.update(q)
    task.update(m)
    assert task.x[0] == pytest.approx(m.manipulability())
    ydot = np.zeros(8)
    ydot[:5] = task.J[0, :5] / (np.linalg.norm(task.J[0, :5]) + 1e-12)
    h = 1e-4
    m.update(step(q, ydot, h))
    hi = m.manipulability()
    m.update(step(q, ydot, -h))
    lo = m.manipulability()
    assert (hi - lo) / (2 * h) == pytest.approx(task.J[0] @ ydot, rel=1e-3, abs=1e-8)
    assert task.a_int[0] > 0.0 and task.xdot[0] > 0.0


def test_manipulability_inactive_when_well_conditioned() -> None:
    m = YoubotModel()
    m.update(ready())
    task = ManipulabilityTask()
    task.update(m)
    assert task.a_int[0] == 0.0 and np.all(task.J == 0.0)


def obstacle_near_arm(m: YoubotModel, clearance: float) -> Hemisphere:
    """A hemisphere under the wrist whose surface is ``clearance`` from joint 4's frame."""
    m.update(ready())
    p = m.joint_positions()[3]
    center = (float(p[0]), float(p[1]), 0.0)
    return Hemisphere(center, float(p[2]) - clearance)


def test_seed_obstacle_task_is_eqs_13_14() -> None:
    """joints only, margin 0: x_dot = gamma((r + Delta) - ||d||), J = n^T J_pos (eqs 13-14)."""
    m = YoubotModel()
    ob = obstacle_near_arm(m, 0.05)
    task = ObstacleTask([ob], links=False, base=False, margin=0.0, delta=0.2, gain=1.5, max_rate=9)
    m.update(ready())
    task.update(m)
    c = np.array(ob.center)
    p = m.joint_positions()
    d = p - c
    dist = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(task.x, dist)
    active = dist < ob.radius + 0.2
    assert active[3]
    np.testing.assert_allclose(task.xdot[active], 1.5 * ((ob.radius + 0.2) - dist[active]))
    for i in np.flatnonzero(active):
        n = d[i] / dist[i]
        np.testing.assert_allclose(task.J[i], n @ m.joint_jacobian(i)[:3], atol=1e-12)
    assert np.all(task.a_int[~active] == 0.0) and np.all(task.a_int[active] > 0.0)


@settings(max_examples=15, deadline=None)
@given(st.floats(0.0, 0.12), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
def test_obstacle_rows_match_finite_differences(clear: float, vx: float, wz: float) -> None:
    m = YoubotModel()
    ob = obstacle_near_arm(m, clear)
    task = ObstacleTask([ob, Hemisphere((0.3, -0.5, 0.0), 0.2)])
    q = ready()
    m.update(q)
    task.update(m)
    assert task.dim == 22
    rng = np.random.default_rng(int(clear * 1e6))
    ydot = np.concatenate([rng.uniform(-1, 1, 5), [vx, 0.1, wz]])
    active = task.a_int > 0.0
    assert active.any()
    m.update(step(q, ydot, H))
    task.update(m)
    plus = task.x.copy()
    m.update(step(q, ydot, -H))
    task.update(m)
    minus = task.x.copy()
    m.update(q)
    task.update(m)
    # the closest points move along the links, but the distance derivative is the same
    np.testing.assert_allclose(task.J[active] @ ydot, ((plus - minus) / (2 * H))[active], atol=1e-5)


def test_obstacle_broad_phase_and_validation() -> None:
    m = YoubotModel()
    m.update(ready())
    task = ObstacleTask([Hemisphere((5.0, 5.0, 0.0), 0.5)])
    task.update(m)
    assert np.all(task.a_int == 0.0) and np.all(task.J == 0.0)
    with pytest.raises(ConfigError):
        ObstacleTask([])
    with pytest.raises(ConfigError):
        ObstacleTask([Hemisphere((0.0, 0.0, 0.0), -1.0)])
    with pytest.raises(ConfigError):
        task.set_obstacles([Hemisphere((0.0, 0.0, 0.0), 1.0)] * 2)


def test_base_footprint_row() -> None:
    m = YoubotModel()
    m.update(ready(yaw=0.3))
    task = ObstacleTask([Hemisphere((0.0, -0.45, 0.0), 0.2)], joints=False, links=False)
    task.update(m)
    p = task.points[0]
    # the closest footprint point lies on the right edge, under the base frame's y = -0.188
    local = m.base_rotation2().T @ (p[:2] - m.q_view[5:7])
    assert local[1] == pytest.approx(-0.188)
    assert task.a_int[0] > 0.0
    assert np.all(task.J[0, :5] == 0.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=9, max_size=9))
def test_closest_on_segment(v: list[float]) -> None:
    a, b, c = np.array(v[:3]), np.array(v[3:6]), np.array(v[6:])
    p = closest_on_segment(a, b, c)
    samples = a + np.linspace(0, 1, 101)[:, None] * (b - a)
    assert np.linalg.norm(p - c) <= np.linalg.norm(samples - c, axis=1).min() + 1e-12


def test_velocity_tasks() -> None:
    m = YoubotModel()
    m.update(ready())
    veh = VehicleVelocityTask()
    veh.set_measured(np.array([0.1, -0.2, 0.3]))
    veh.update(m)
    np.testing.assert_array_equal(veh.J[:, 5:], np.eye(3))
    np.testing.assert_array_equal(veh.J[:, :5], 0.0)
    np.testing.assert_array_equal(veh.xdot, [0.1, -0.2, 0.3])
    with pytest.raises(CommandError):
        veh.set_measured(np.array([np.nan, 0.0, 0.0]))
    coop = CooperativeVelocityTask()
    coop.set_velocity(np.arange(6.0))
    coop.update(m)
    np.testing.assert_allclose(coop.J, m.tool_jacobian())
    with pytest.raises(CommandError):
        coop.set_velocity(np.zeros(5))
    lim = BaseVelocityLimitTask(v_max=np.array([0.5, 0.5, 1.0]), band=np.array([0.1, 0.1, 0.2]))
    lim.observe(np.array([0.2, -0.5, 0.9]))
    lim.update(m)
    assert lim.a_int[0] == 0.0 and lim.a_int[1] == pytest.approx(1.0)
    assert 0.0 < lim.a_int[2] < 1.0
    np.testing.assert_allclose(lim.xdot[1:], [-0.4, 0.8])
    damp = DampingTask()
    np.testing.assert_array_equal(damp.J, np.eye(8))
    np.testing.assert_array_equal(damp.xdot, 0.0)


def test_arm_shape_task() -> None:
    m = YoubotModel()
    q = ready()
    q[0] += 0.2
    m.update(q)
    task = ArmShapeTask(np.array(READY_POSE), gain=0.5, max_rate=0.3)
    task.update(m)
    np.testing.assert_allclose(task.xdot, [-0.1, 0, 0, 0, 0], atol=1e-12)
    with pytest.raises(ConfigError):
        ArmShapeTask(np.zeros(4))
