"""The carried object as a body: shapes, clearance, avoidance rows (Jacobian vs finite
differences on Pinocchio kinematics)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.control.tasks.carried import (
    ObjectAvoidanceTask,
    ObjectBox,
    ObjectCapsule,
    object_clearance,
)
from youbot_hil.control.tasks.stack import default_stack

BAR = ObjectCapsule((0.0, -0.45, 0.0), (0.0, 0.45, 0.0), 0.03)
BOX = ObjectBox((0.03, 0.5, 0.02))


def test_shapes_validate() -> None:
    with pytest.raises(ConfigError):
        ObjectBox((0.1, 0.0, 0.1))
    with pytest.raises(ConfigError):
        ObjectCapsule((0, 0, 0), (1, 0, 0), -0.1)
    with pytest.raises(ConfigError):
        ObjectAvoidanceTask(BOX, [])


def test_clearance_of_a_bar_over_a_hemisphere() -> None:
    at = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.5]))
    obstacles = [(np.zeros(3), 0.3)]
    assert object_clearance(BAR, at, obstacles) == pytest.approx(0.5 - 0.03 - 0.3)
    assert object_clearance(BOX, at, obstacles) == pytest.approx(0.5 - 0.02 - 0.3)
    assert object_clearance(BOX, at, []) == np.inf


@settings(max_examples=25, deadline=None)
@given(
    arm=st.lists(st.floats(-0.4, 0.4), min_size=5, max_size=5),
    yaw=st.floats(-np.pi, np.pi),
    ydot=st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8),
    box=st.booleans(),
)
def test_object_row_is_the_derivative_of_the_distance(
    arm: list[float], yaw: float, ydot: list[float], box: bool
) -> None:
    """J y_dot = d x / dt (finite differences of the object-to-obstacle distance)."""
    m = YoubotModel(tool_offset=pin.SE3(np.eye(3), np.array([0.0, 0.1, 0.05])))
    q = m.neutral()
    q[:5] += arm
    q[7] = yaw
    m.update(q)
    centre = m.tool_placement().translation.copy()
    centre[2] = 0.0
    task = ObjectAvoidanceTask(BOX if box else BAR, [Hemisphere(tuple(centre), 0.2)], delta=10.0)
    task.update(m)
    assert task.a_int[0] > 0.0
    v = np.array(ydot)
    rate = float(task.J[0] @ v)
    h = 1e-6

    def dist(sign: float) -> float:
        qq = q.copy()
        qq[:5] += sign * h * v[:5]
        c, s = np.cos(q[7]), np.sin(q[7])
        qq[5] += sign * h * (c * v[5] - s * v[6])
        qq[6] += sign * h * (s * v[5] + c * v[6])
        qq[7] += sign * h * v[7]
        m.update(qq)
        task.update(m)
        return float(task.x[0])

    fd = (dist(1.0) - dist(-1.0)) / (2 * h)
    assert rate == pytest.approx(fd, abs=1e-5)


def test_object_rows_join_the_obstacle_level() -> None:
    m = YoubotModel()
    stack = default_stack(m, obstacles=[Hemisphere((1.0, 0.0, 0.0), 0.2)], carried=BAR)
    assert stack.object_obstacles is not None
    assert stack.object_obstacles in stack.levels["obstacles"].tasks
    assert default_stack(m, carried=BAR).object_obstacles is None  # no obstacle, no rows
