"""The youBot base: four mecanum wheels (nodes 1-4: LF, RF, LB, RB), twist and odometry."""

from __future__ import annotations

import math
from collections.abc import Sequence

from youbot_hil.common.errors import CommandError
from youbot_hil.driver import limits as lim
from youbot_hil.driver.devices.device import MotorDevice, TargetKind
from youbot_hil.driver.devices.types import DeviceConfig, JointStates
from youbot_hil.driver.mecanum import (
    YOUBOT_BASE,
    MecanumGeometry,
    Pose2D,
    Twist2D,
    WheelOdometry,
    WheelVector,
    twist_to_wheels,
    wheels_to_twist,
)
from youbot_hil.driver.process_image import JointStatus
from youbot_hil.driver.specs import BASE_WHEELS, JointSpec
from youbot_hil.driver.transport import Transport

#: Base timing: 50 Hz.
BASE_CONFIG = DeviceConfig(period=0.02, max_step=0.04)


class Base(MotorDevice):
    """The mecanum base in SI units: twist commands, wheel states, odometry.

    Wheel velocities are shaped as one vector: the velocity limit and the acceleration ramp
    scale all four wheels by a common factor, so the base keeps the commanded direction.

    Args:
        transport: the bus the wheel controllers are on.
        specs: the four wheels in the order LF, RF, LB, RB (default ``BASE_WHEELS``).
        config: timing and watchdog settings (default ``BASE_CONFIG``, 50 Hz).
        geometry: wheel radius and wheel base.
    """

    def __init__(
        self,
        transport: Transport,
        specs: Sequence[JointSpec] = BASE_WHEELS,
        config: DeviceConfig | None = None,
        geometry: MecanumGeometry = YOUBOT_BASE,
        name: str = "base",
    ) -> None:
        if len(specs) != 4:
            raise CommandError(f"{name}: a mecanum base has 4 wheels, got {len(specs)}")
        super().__init__(transport, specs, config if config is not None else BASE_CONFIG, name)
        self.geometry = geometry
        self.odometry = WheelOdometry(geometry)
        self._commanded_at_read = [0.0] * 4
        self._node_set = frozenset(self.nodes)
        self._max_velocities = tuple(lm.max_velocity for lm in self.limits)  # [rad/s]
        self._max_accelerations = tuple(lm.max_acceleration for lm in self.limits)  # [rad/s^2]

    def set_twist(self, vx: float, vy: float, wz: float) -> None:
        """Base velocity: vx [m/s] forward, vy [m/s] left, wz [rad/s] counterclockwise.

        Raises:
            DeviceStateError: not ENABLED.
            CommandError: NaN or inf (the base stops).
        """
        self._require_enabled("a twist command")
        try:
            twist = Twist2D(
                *(
                    lim.require_finite(self.name, n, v)
                    for n, v in (("vx", vx), ("vy", vy), ("wz", wz))
                )
            )
        except CommandError as exc:
            self._refuse(exc)
            raise
        self._set_targets(TargetKind.VELOCITY, twist_to_wheels(twist, self.geometry))

    def set_wheel_velocities(self, velocities: Sequence[float]) -> None:
        """Wheel velocities [rad/s] (LF, RF, LB, RB)."""
        self._set_targets(TargetKind.VELOCITY, velocities)

    @property
    def wheel_state(self) -> JointStates:
        """Measured wheel angles [rad], velocities [rad/s], currents [A], torques [Nm]."""
        return self.joint_state

    @property
    def pose(self) -> Pose2D:
        """Odometry pose (x [m], y [m], yaw [rad]) integrated from the wheel angles."""
        return self.odometry.pose

    @property
    def twist(self) -> Twist2D:
        """Measured base twist from the wheel velocities (zero before any status)."""
        velocities = self.joint_state.velocities
        if any(math.isnan(v) for v in velocities):  # NaN before the first status
            return Twist2D()
        return wheels_to_twist(WheelVector(*velocities), self.geometry)

    @property
    def predicted_twist(self) -> Twist2D:
        """The base twist now: the measured one plus what the commands written since that
        measurement changed (per wheel, ``w_measured + (w_commanded - w_commanded_then)``).

        The wheel statuses arrive at the base rate and the command goes out after them, so
        between two reads the measured twist is up to one base period behind a base that
        accelerates: a fast arm loop that compensates the base's motion (TPIK2) would
        compensate the old twist. The prediction keeps what the measurement shows (slip,
        a blocked wheel, a ramp the firmware has not finished) and adds the known change
        of the input; with no command written since the read it is the measured twist.
        """
        velocities = self.joint_state.velocities
        if any(math.isnan(v) for v in velocities):
            return Twist2D()
        then = self._commanded_at_read
        wheels = [m + c - t for m, c, t in zip(velocities, self._commanded, then, strict=True)]
        return wheels_to_twist(WheelVector(*wheels), self.geometry)

    def reset_odometry(self, pose: Pose2D | None = None) -> None:
        """Restart the odometry at ``pose`` (default: the origin)."""
        self.odometry.reset(pose)

    def _shape_velocities(self, wanted: Sequence[float], dt: float, brake_dt: float) -> list[float]:
        if not all(map(math.isfinite, wanted)):  # the message names the first bad wheel
            for name, w in zip(self._names, wanted, strict=True):
                lim.require_finite(name, "velocity", w)
        capped = lim.scale_to_limits(wanted, self._max_velocities)
        return list(lim.slew_vector(capped, self._commanded, self._max_accelerations, dt))

    def _after_read(self, now: float, fresh: dict[int, JointStatus]) -> None:
        self._commanded_at_read = self._commanded.copy()
        if self._node_set <= fresh.keys():
            self.odometry.update(WheelVector(*self.joint_state.positions))
