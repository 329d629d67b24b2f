"""The coordinator's mission law: pose error, saturated desired velocity, fused pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.cooperation.mission import (
    MissionConfig,
    desired_velocity,
    goal_reached,
    mean_pose,
    pose_error,
)

UNIT = (0.0, 0.0, 0.0, 1.0)


def yaw(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def test_pose_error_in_world_frame() -> None:
    mission = MissionConfig(goal_position=(1.0, 2.0, 0.5), goal_quaternion=yaw(0.3))
    e_pos, e_rot = pose_error([0.5, 2.0, 0.5], yaw(0.1), mission)
    np.testing.assert_allclose(e_pos, [0.5, 0.0, 0.0])
    np.testing.assert_allclose(e_rot, [0.0, 0.0, 0.2], atol=1e-12)


@settings(max_examples=100)
@given(st.lists(st.floats(-10, 10), min_size=3, max_size=3), st.floats(-3.0, 3.0))
def test_desired_velocity_is_saturated_and_points_to_goal(p: list[float], angle: float) -> None:
    mission = MissionConfig(goal_position=(0.0, 0.0, 0.0), max_linear_speed=0.1)
    v = desired_velocity(p, yaw(angle), mission)
    assert np.linalg.norm(v[:3]) <= 0.1 + 1e-12
    assert np.linalg.norm(v[3:]) <= mission.max_angular_speed + 1e-12
    assert float(np.dot(v[:3], -np.asarray(p))) >= 0.0
    assert v[5] * angle <= 1e-12  # turns back toward yaw 0


def test_goal_reached_needs_both_tolerances() -> None:
    mission = MissionConfig(goal_position=(1.0, 0.0, 0.0))
    assert goal_reached([1.005, 0.0, 0.0], UNIT, mission)
    assert not goal_reached([1.02, 0.0, 0.0], UNIT, mission)
    assert not goal_reached([1.0, 0.0, 0.0], yaw(0.05), mission)


def test_mean_pose_aligns_quaternion_signs_and_reports_spread() -> None:
    q = np.array(yaw(0.4))
    p, quat, spread = mean_pose([[0, 0, 0], [0.2, 0, 0]], [q, -q])
    np.testing.assert_allclose(p, [0.1, 0, 0])
    np.testing.assert_allclose(quat, q, atol=1e-12)
    assert math.isclose(spread, 0.1)


def test_bad_inputs() -> None:
    mission = MissionConfig(goal_position=(1.0, 0.0, 0.0))
    with pytest.raises(CommandError):
        desired_velocity([math.nan, 0, 0], UNIT, mission)
    with pytest.raises(CommandError):
        desired_velocity([0, 0, 0], (0.0, 0.0, 0.0, 0.0), mission)
    with pytest.raises(CommandError):
        mean_pose([[0, 0, 0]], [[0, 0, 0, math.inf]])
    with pytest.raises(ConfigError, match="gain_linear"):
        MissionConfig(goal_position=(1.0, 0.0, 0.0), gain_linear=-1.0)
    with pytest.raises(ConfigError, match="finite"):
        MissionConfig(goal_position=(math.nan, 0.0, 0.0))
