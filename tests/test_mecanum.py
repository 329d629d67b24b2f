"""Mecanum kinematics of the youBot base (KUKA's driver formulas) and wheel odometry."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.driver.mecanum import (
    YOUBOT_BASE,
    MecanumGeometry,
    Pose2D,
    Twist2D,
    WheelOdometry,
    WheelVector,
    integrate_pose,
    twist_to_wheels,
    wheels_to_twist,
    wrap_angle,
)

R, L, W = 0.0475, 0.47, 0.3
speed = st.floats(-2.0, 2.0, allow_nan=False)
rate = st.floats(-3.0, 3.0, allow_nan=False)
wheel = st.floats(-50.0, 50.0, allow_nan=False)


@settings(max_examples=200)
@given(speed, speed, rate)
def test_twist_round_trip(vx: float, vy: float, wz: float) -> None:
    back = wheels_to_twist(twist_to_wheels(Twist2D(vx, vy, wz)))
    assert back.vx == pytest.approx(vx, abs=1e-12)
    assert back.vy == pytest.approx(vy, abs=1e-12)
    assert back.wz == pytest.approx(wz, abs=1e-12)


@settings(max_examples=200)
@given(wheel, wheel, wheel)
def test_wheel_round_trip_in_the_image(a: float, b: float, c: float) -> None:
    """Four wheels, three twist dimensions: wheels -> twist -> wheels is the projection on
    the feasible (non-slipping) wheel velocities; a feasible wheel vector comes back."""
    feasible = twist_to_wheels(wheels_to_twist(WheelVector(a, b, c, 0.0)))
    again = twist_to_wheels(wheels_to_twist(feasible))
    assert again == pytest.approx(feasible, abs=1e-9)
    # the feasible set: LF - RF - LB + RB = 0
    assert feasible.lf - feasible.rf - feasible.lb + feasible.rb == pytest.approx(0.0, abs=1e-9)


@given(rate)
def test_pure_rotation_turns_all_wheels_equally(wz: float) -> None:
    w = twist_to_wheels(Twist2D(0.0, 0.0, wz))
    expected = (L + W) / (2 * R) * wz
    assert w == pytest.approx((expected,) * 4, abs=1e-12)
    back = wheels_to_twist(w)
    assert (back.vx, back.vy) == pytest.approx((0.0, 0.0), abs=1e-12)


@given(speed, speed)
def test_pure_translation_has_no_rotation(vx: float, vy: float) -> None:
    w = twist_to_wheels(Twist2D(vx, vy, 0.0))
    assert sum(w) == pytest.approx(0.0, abs=1e-9)
    assert wheels_to_twist(w).wz == pytest.approx(0.0, abs=1e-12)


def test_known_values() -> None:
    # forward 0.475 m/s: wx = 10 rad/s, left wheels negative (mirror-mounted motors)
    assert twist_to_wheels(Twist2D(0.475, 0, 0)) == pytest.approx((-10, 10, -10, 10))
    # left 0.095 m/s: wy = 2 rad/s
    assert twist_to_wheels(Twist2D(0, 0.095, 0)) == pytest.approx((2, 2, -2, -2))
    # 1 rad/s: wt = (0.47 + 0.3) / (2 * 0.0475) = 8.1052631...
    assert twist_to_wheels(Twist2D(0, 0, 1.0)) == pytest.approx((0.77 / 0.095,) * 4)
    # the driver's inverse formula on one wheel
    t = wheels_to_twist(WheelVector(4.0, 0.0, 0.0, 0.0))
    assert (t.vx, t.vy, t.wz) == pytest.approx((-0.0475, 0.0475, 0.0475 / 0.385))


def test_nan_refused() -> None:
    with pytest.raises(CommandError, match="not finite"):
        twist_to_wheels(Twist2D(math.nan, 0, 0))
    with pytest.raises(CommandError):
        wheels_to_twist(WheelVector(0, math.inf, 0, 0))
    with pytest.raises(ConfigError):
        MecanumGeometry(wheel_radius=0.0)


def _drive(twist: Twist2D, duration: float, dt: float) -> WheelOdometry:
    """Integrate wheel angles of a constant twist into odometry."""
    odo = WheelOdometry()
    w = twist_to_wheels(twist)
    steps = round(duration / dt)
    for k in range(steps + 1):
        odo.update(WheelVector(*(wi * k * dt for wi in w)))
    return odo


@settings(max_examples=30, deadline=None)
@given(speed, speed)
def test_odometry_straight_line(vx: float, vy: float) -> None:
    pose = _drive(Twist2D(vx, vy, 0.0), 2.0, 0.02).pose
    assert (pose.x, pose.y, pose.yaw) == pytest.approx((2 * vx, 2 * vy, 0.0), abs=1e-9)


@pytest.mark.parametrize(("vx", "wz"), [(0.3, 0.5), (0.2, -1.0), (0.5, 2.0)])
def test_odometry_circle(vx: float, wz: float) -> None:
    """Constant vx and wz trace a circle of radius vx / wz around (0, vx / wz)."""
    radius = vx / wz
    period = 2 * math.pi / abs(wz)
    odo = WheelOdometry()
    w = twist_to_wheels(Twist2D(vx, 0.0, wz))
    steps = 600
    for k in range(steps + 1):
        t = period * k / steps
        odo.update(WheelVector(*(wi * t for wi in w)))
        p = odo.pose
        assert math.hypot(p.x, p.y - radius) == pytest.approx(abs(radius), rel=1e-4)
    end = odo.pose
    assert (end.x, end.y) == pytest.approx((0.0, 0.0), abs=1e-4)
    assert wrap_angle(end.yaw) == pytest.approx(0.0, abs=1e-9)


def test_midpoint_step_is_exact_for_a_chord() -> None:
    """A quarter turn in one step: midpoint heading 45 deg."""
    p = integrate_pose(Pose2D(), Twist2D(1.0, 0.0, math.pi / 2))
    assert (p.x, p.y, p.yaw) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5), math.pi / 2))


def test_odometry_first_update_only_references() -> None:
    odo = WheelOdometry(YOUBOT_BASE, Pose2D(1.0, 2.0, 0.5))
    assert odo.update(WheelVector(100.0, -3.0, 7.0, 1.0)) == Pose2D(1.0, 2.0, 0.5)
    odo.reset()
    assert odo.pose == Pose2D()


@given(st.floats(-100, 100))
def test_wrap_angle_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
