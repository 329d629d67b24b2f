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
        # the wheel ramp model behind predicted_twist_at (per wheel, [rad/s]); the last
        # write's command and time are the device's own (_commanded, _last_write): the
        # command before the last write, the modelled velocity at that write, and the
        # tracking offset the statuses show against the model
        self._cmd_before = [0.0] * 4
        self._ramp_from = [0.0] * 4
        self._offset = [0.0] * 4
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

    def predicted_twist_at(self, now: float) -> Twist2D:
        """The base twist [m/s, m/s, rad/s] at ``now`` [s]: the wheels' ramp toward the
        commands written, corrected by what the last statuses showed.

        The wheel statuses arrive at the base rate, and each one was sampled when the
        controller took the command it answers, before that command acted (cyclic process
        data: outputs and inputs in one exchange). A fast arm loop that compensates the
        base's motion (TPIK2) between two base reads would compensate a twist one base
        period old. Here each wheel is modelled as ramping from where it was at the last
        write toward that write's command at the driver's acceleration limit (the
        controller's own ramp is at least as fast, see ``DeviceConfig.following_lag_
        cycles``), so the prediction follows the base through the period. A measured
        velocity between the command before the last write and the last one is a ramp in
        progress (the model restarts from it); beyond them, a tracking offset (slip, a
        blocked wheel) that the prediction keeps: a blocked base stays blocked in it, and
        only the change of the commands is added. The measured twist before the first
        write, zero before the first status.
        """
        if any(math.isnan(v) for v in self.joint_state.velocities):
            return Twist2D()
        if self._last_write is None:
            return self.twist
        wheels = [o + r for o, r in zip(self._offset, self._ramp(now), strict=True)]
        return wheels_to_twist(WheelVector(*wheels), self.geometry)

    def write(self, now: float) -> None:
        """:meth:`MotorDevice.write`, and the ramp model of :meth:`predicted_twist_at` moved
        to this write's commands."""
        self._ramp_from = list(self._commanded) if self._last_write is None else self._ramp(now)
        self._cmd_before = list(self._commanded)
        super().write(now)

    def _ramp(self, now: float) -> list[float]:
        """Each wheel's modelled velocity [rad/s] at ``now`` [s]: from where it was at the
        last write toward that write's command, at the acceleration limit."""
        since = max(0.0, now - self._last_write) if self._last_write is not None else 0.0
        return [
            lim.slew(c, b, acc, since)
            for c, b, acc in zip(self._commanded, self._ramp_from, self._max_accelerations,
                                 strict=True)
        ]  # fmt: skip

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
        velocities = self.joint_state.velocities
        for i, node in enumerate(self.nodes):
            v = velocities[i]
            if node in fresh and not math.isnan(v):
                a, b = self._cmd_before[i], self._commanded[i]
                lo, hi = (a, b) if a <= b else (b, a)
                ramp = lo if v < lo else hi if v > hi else v  # the ramp in progress
                self._ramp_from[i], self._offset[i] = ramp, v - ramp
        if self._node_set <= fresh.keys():
            self.odometry.update(WheelVector(*self.joint_state.positions))
