"""The base heading task and the head-on detour: the mecanum base steps aside."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.youbot import READY_POSE, YoubotModel
from youbot_hil.control.tasks.heading import YAW_COLUMN, BaseHeadingTask, vertical_rotation, wrap
from youbot_hil.control.tasks.obstacle import Hemisphere, ObstacleTask


def _q(yaw: float = 0.0, x: float = 0.0, y: float = 0.0, q1: float | None = None) -> np.ndarray:
    q = np.array([*READY_POSE, x, y, yaw], dtype=float)
    if q1 is not None:
        q[0] = q1
    return q


@settings(max_examples=50, deadline=None)
@given(
    angle=st.floats(-3.1, 3.1),
    axis=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    tilt=st.floats(0.0, 3.1),
)
def test_vertical_rotation_reads_the_turn_about_the_world_vertical(
    angle: float, axis: list[float], tilt: float
) -> None:
    """Any frame orientation r0 (even with its own x axis vertical) turned by ``angle``
    about the world z: the turn is read back."""
    a = np.array(axis)
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-3 else np.array([1.0, 0.0, 0.0])
    r0 = pin.exp3(tilt * a)
    r = pin.exp3(np.array([0.0, 0.0, angle])) @ r0
    assert vertical_rotation(r, r0) == pytest.approx(angle, abs=1e-9)
    assert wrap(angle + 2.0 * math.pi) == pytest.approx(angle, abs=1e-9)


def test_heading_is_free_inside_its_band_and_pushed_back_beyond() -> None:
    m = YoubotModel()
    task = BaseHeadingTask(max_dev=math.radians(20.0), band=math.radians(10.0))
    m.update(_q(0.3))
    task.update(m)  # captures the grasp: base yaw 0.3 and the tool's heading
    assert task.deviation == 0.0 and task.a_int[0] == 0.0
    assert task.J[0, YAW_COLUMN] == 1.0 and np.count_nonzero(task.J) == 1
    m.update(_q(0.3 + math.radians(8.0)))  # the whole robot turned: the tool turned too
    task.update(m)
    assert task.deviation == pytest.approx(0.0, abs=1e-9)
    # the base turns under a tool that keeps its heading (arm joint 1, its axis pointing
    # down in the URDF, turns the other way)
    m.update(_q(0.3 + math.radians(8.0), q1=READY_POSE[0] + math.radians(8.0)))
    task.update(m)
    assert task.deviation == pytest.approx(math.radians(8.0), abs=1e-6)
    assert task.a_int[0] == 0.0 and task.xdot[0] == 0.0  # inside the free range
    for dev, sign in ((15.0, -1.0), (-15.0, 1.0), (25.0, -1.0)):
        m.update(_q(0.3 + math.radians(dev), q1=READY_POSE[0] + math.radians(dev)))
        task.update(m)
        assert 0.0 < task.a_int[0] <= 1.0
        assert math.copysign(1.0, task.xdot[0]) == sign  # back toward the free range
        assert abs(task.xdot[0]) <= task.max_rate
    assert task.a_int[0] == 1.0  # beyond max_dev: fully active
    task.reset()
    task.update(m)
    assert task.deviation == 0.0 and task.a_int[0] == 0.0  # a new grasp


def test_heading_band_must_fit() -> None:
    with pytest.raises(ConfigError, match="band"):
        BaseHeadingTask(max_dev=0.1, band=0.2)
    with pytest.raises(ConfigError):
        BaseHeadingTask(max_dev=-0.1)


def _front_row(obstacle: Hemisphere, q: np.ndarray) -> ObstacleTask:
    m = YoubotModel()
    m.update(q)
    task = ObstacleTask([obstacle], joints=False, links=False, base=True)
    task.update(m)
    return task


def test_detour_steps_aside_toward_the_given_side_when_dead_ahead() -> None:
    # base at the origin facing +x; an obstacle right in front of its front edge
    task = _front_row(Hemisphere((0.62, 0.0, 0.0), 0.2), _q())
    assert task.a_int[-1] > 0.0
    left = task.detour(np.array([0.15, 0.0]), np.array([0.0, 0.5]), 0.1)
    right = task.detour(np.array([0.15, 0.0]), np.array([0.0, -0.5]), 0.1)
    assert left[0] == pytest.approx(0.0, abs=1e-12) and 0.0 < left[1] <= 0.1
    np.testing.assert_allclose(right, -left)
    # moving away from it, or not moving: no detour
    assert not task.detour(np.array([-0.15, 0.0]), np.array([0.0, 0.5]), 0.1).any()
    assert not task.detour(np.zeros(2), np.array([0.0, 0.5]), 0.1).any()


def test_detour_leaves_an_obstacle_off_to_the_side_to_its_normal() -> None:
    task = _front_row(Hemisphere((0.0, 0.55, 0.0), 0.2), _q())  # beside the base
    assert task.a_int[-1] > 0.0
    assert not task.detour(np.array([0.15, 0.0]), np.array([0.0, 0.5]), 0.1).any()
    far = _front_row(Hemisphere((3.0, 0.0, 0.0), 0.2), _q())  # out of reach
    assert not far.detour(np.array([0.15, 0.0]), np.array([0.0, 0.5]), 0.1).any()
