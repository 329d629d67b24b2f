"""Mecanum kinematics and wheel odometry of the youBot base, as KUKA's driver computes them.

Source: ``FourSwedishWheelOmniBaseKinematic.cpp`` of KUKA's youBot driver (YOUBOT_FACTS.md).
Its numbers (wheel radius 0.0475 m, L = 0.47 m front-rear, W = 0.3 m left-right) are what the
real robot runs; the URDF's wheel positions differ slightly and are not used here.

Frames: x forward, y left, yaw counterclockwise. Wheel order LF, RF, LB, RB. Wheel velocities
are in each wheel motor's own direction (the left wheels turn "backwards" for forward motion),
exactly as the driver's formulas have them:

    LF = -wx + wy + wt,  RF = wx + wy + wt,  LB = -wx - wy + wt,  RB = wx - wy + wt
    with wx = vx / r, wy = vy / r, wt = (L + W) / (2 r) * wz.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from youbot_hil.common.errors import CommandError, ConfigError


@dataclass(frozen=True, slots=True)
class MecanumGeometry:
    """Geometry of a four-wheel mecanum base.

    Attributes:
        wheel_radius: wheel radius r [m].
        length: distance between front and rear axles L [m].
        width: distance between left and right wheels W [m].
    """

    wheel_radius: float = 0.0475
    length: float = 0.47
    width: float = 0.3

    def __post_init__(self) -> None:
        values = (self.wheel_radius, self.length, self.width)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ConfigError(f"mecanum geometry must be positive and finite, got {values}")

    @property
    def rotation_arm(self) -> float:
        """(L + W) / 2 [m]: the lever of a base rotation on the wheel rollers."""
        return (self.length + self.width) / 2.0


YOUBOT_BASE = MecanumGeometry()


@dataclass(frozen=True, slots=True)
class Twist2D:
    """A planar base velocity in the base frame.

    Attributes:
        vx: forward velocity [m/s].
        vy: leftward velocity [m/s].
        wz: counterclockwise yaw rate [rad/s].
    """

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose in the odometry frame.

    Attributes:
        x: position [m].
        y: position [m].
        yaw: heading [rad], wrapped to (-pi, pi].
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


class WheelVector(NamedTuple):
    """One value per wheel, in the order LF, RF, LB, RB (velocities [rad/s] or angles [rad])."""

    lf: float
    rf: float
    lb: float
    rb: float


def _require_finite(what: str, values: Sequence[float]) -> None:
    if not all(map(math.isfinite, values)):
        raise CommandError(f"mecanum: {what} {tuple(values)} is not finite")


def twist_to_wheels(twist: Twist2D, geometry: MecanumGeometry = YOUBOT_BASE) -> WheelVector:
    """Base twist (vx [m/s], vy [m/s], wz [rad/s]) -> wheel velocities [rad/s].

    Raises:
        CommandError: a component is NaN or infinite.
    """
    _require_finite("twist", (twist.vx, twist.vy, twist.wz))
    r = geometry.wheel_radius
    wx, wy = twist.vx / r, twist.vy / r
    wt = geometry.rotation_arm / r * twist.wz
    return WheelVector(-wx + wy + wt, wx + wy + wt, -wx - wy + wt, wx - wy + wt)


def wheels_to_twist(wheels: WheelVector, geometry: MecanumGeometry = YOUBOT_BASE) -> Twist2D:
    """Wheel velocities [rad/s] -> base twist; also maps wheel angle increments [rad] to
    base displacement increments (dx [m], dy [m], dyaw [rad]) since the map is linear.

    Raises:
        CommandError: a wheel value is NaN or infinite.
    """
    _require_finite("wheel vector", wheels)
    return Twist2D(*_wheels_to_twist(wheels, geometry))


def _wheels_to_twist(
    wheels: Sequence[float], geometry: MecanumGeometry
) -> tuple[float, float, float]:
    lf, rf, lb, rb = wheels
    q = geometry.wheel_radius / 4.0
    return (
        (-lf + rf - lb + rb) * q,
        (lf + rf - lb - rb) * q,
        (lf + rf + lb + rb) * q / geometry.rotation_arm,
    )


def wrap_angle(angle: float) -> float:
    """Wrap ``angle`` [rad] to (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def integrate_pose(pose: Pose2D, delta: Twist2D) -> Pose2D:
    """Advance ``pose`` by a body-frame increment (dx [m], dy [m], dyaw [rad]).

    Midpoint rule: the translation is rotated by the heading halfway through the step.
    """
    return _integrate_pose(pose, delta.vx, delta.vy, delta.wz)


def _integrate_pose(pose: Pose2D, dx: float, dy: float, dyaw: float) -> Pose2D:
    mid = pose.yaw + dyaw / 2.0
    c, s = math.cos(mid), math.sin(mid)
    return Pose2D(pose.x + c * dx - s * dy, pose.y + s * dx + c * dy, wrap_angle(pose.yaw + dyaw))


class WheelOdometry:
    """Integrates wheel angles [rad] into the base pose in the odometry frame.

    The first :meth:`update` only takes the reference angles; each later one integrates the
    increments since the previous call (midpoint rule).

    Args:
        geometry: base geometry.
        pose: the initial pose.
    """

    def __init__(self, geometry: MecanumGeometry = YOUBOT_BASE, pose: Pose2D | None = None) -> None:
        self.geometry = geometry
        self._pose = pose if pose is not None else Pose2D()
        self._last: WheelVector | None = None

    @property
    def pose(self) -> Pose2D:
        """The current pose estimate."""
        return self._pose

    def reset(self, pose: Pose2D | None = None) -> None:
        """Restart from ``pose`` (default: the origin); the next update takes new references."""
        self._pose = pose if pose is not None else Pose2D()
        self._last = None

    def update(self, angles: WheelVector) -> Pose2D:
        """Integrate the wheel angles [rad] (LF, RF, LB, RB) read now; returns the new pose.

        Raises:
            CommandError: an angle is NaN or infinite (the pose is left unchanged).
        """
        _require_finite("wheel angles", angles)
        lf, rf, lb, rb = angles
        last, self._last = self._last, WheelVector(lf, rf, lb, rb)
        if last is not None:  # wheels_to_twist and integrate_pose, without the objects between
            increments = (lf - last.lf, rf - last.rf, lb - last.lb, rb - last.rb)
            _require_finite("wheel vector", increments)
            twist = _wheels_to_twist(increments, self.geometry)
            self._pose = _integrate_pose(self._pose, *twist)
        return self._pose
