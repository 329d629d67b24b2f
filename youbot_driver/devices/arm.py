"""The youBot arm: five joints (nodes 5-9) and the gripper on the joint-5 controller."""

from __future__ import annotations

import math
from collections.abc import Sequence

from youbot_hil.common.errors import CommandError, DeviceStateError
from youbot_hil.driver import limits as lim
from youbot_hil.driver.devices.device import MotorDevice, TargetKind
from youbot_hil.driver.devices.gripper import Gripper
from youbot_hil.driver.devices.homing import HOMING_SPEED, DriveToStop, HomingMethod
from youbot_hil.driver.devices.types import DeviceConfig, DeviceState, StopKind
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus
from youbot_hil.driver.specs import ARM_JOINTS, GRIPPER, GripperSpec, JointSpec
from youbot_hil.driver.transport import Transport

SET_REFERENCE = JointCommand(ControllerMode.SET_POSITION_TO_REFERENCE, 0)
#: After a joint reached its stop in drive-to-stop homing, its OVER_CURRENT flag is expected
#: this long [s] while the stall current decays (the zero command acts one cycle later).
STALL_GRACE = 0.1


class Arm(MotorDevice):
    """Five arm joints in SI units, with limits, watchdogs, homing and the gripper.

    Args:
        transport: the bus the joint controllers are on.
        specs: the joints (default ``ARM_JOINTS``, nodes 5-9).
        config: timing and watchdog settings (default: 250 Hz arm timing).
        gripper: the gripper constants, or None for an arm without one.
    """

    def __init__(
        self,
        transport: Transport,
        specs: Sequence[JointSpec] = ARM_JOINTS,
        config: DeviceConfig | None = None,
        gripper: GripperSpec | None = GRIPPER,
        name: str = "arm",
    ) -> None:
        super().__init__(transport, specs, config, name)
        self.homed = False
        self._homing: DriveToStop | None = None
        self._stall_until = [-math.inf] * len(self.specs)
        self._stall_last = -math.inf  # the latest of _stall_until [s]
        self._gripper = (
            Gripper(transport, gripper, self.config.mailbox_timeout) if gripper else None
        )

    # --- joint commands ----------------------------------------------------------------
    def set_joint_velocities(self, velocities: Sequence[float]) -> None:
        """Joint velocities [rad/s], one per joint. Saturated to the velocity limit, braked
        before the position limits, ramped at the acceleration limit.

        Raises:
            DeviceStateError: not ENABLED (or homing).
            CommandError: NaN/inf or a wrong count (the arm stops).
        """
        self._require_free()
        self._set_targets(TargetKind.VELOCITY, velocities)

    def set_joint_positions(self, positions: Sequence[float]) -> None:
        """Joint position targets [rad], reached by a driver-side velocity profile that
        keeps every limit (velocity mode on the controllers).

        Raises:
            DeviceStateError: not ENABLED (or homing).
            CommandError: NaN/inf, a position outside the joint range, a wrong count.
        """
        self._require_free()
        self._set_targets(TargetKind.POSITION, positions)

    def set_joint_torques(self, torques: Sequence[float]) -> None:
        """Joint torques [Nm] as motor current setpoints (current = torque * gear / Kt),
        clipped to the current limit; zero current at a position limit pushing outward.

        Raises:
            DeviceStateError: not ENABLED (or homing).
            CommandError: NaN/inf or a wrong count (the arm stops).
        """
        self._require_free()
        try:
            lim.require_length(self.name, torques, len(self.specs))
            currents = [
                lim.require_finite(s.name, "torque", t) * s.gear_ratio / s.torque_constant
                for s, t in zip(self.specs, torques, strict=True)
            ]
        except CommandError as exc:
            self._refuse(exc)
            raise
        self._set_targets(TargetKind.CURRENT, currents)

    def _require_free(self) -> None:
        if self._homing is not None:
            raise DeviceStateError(f"{self.name}: homing in progress")

    # --- homing --------------------------------------------------------------------------
    @property
    def homing(self) -> bool:
        """True while a drive-to-stop homing runs."""
        return self._homing is not None

    def home(self, method: HomingMethod = HomingMethod.MANUAL, speed: float = HOMING_SPEED) -> None:
        """Set the joints' zero.

        MANUAL (default, CONFIGURED): the current position becomes home on the next
        ``write()``. DRIVE_TO_STOP (ENABLED, explicit): starts the official driver's homing
        at ``speed`` [rad/s]; it runs in the following cycles until :attr:`homed`.

        Raises:
            DeviceStateError: the state does not fit the method.
        """
        if method is HomingMethod.MANUAL:
            if self._state is not DeviceState.CONFIGURED:
                raise DeviceStateError(self._state_message("manual homing", DeviceState.CONFIGURED))
            self._overrides.update(dict.fromkeys(self.nodes, SET_REFERENCE))
            self.homed = True
            return
        if self._state is not DeviceState.ENABLED:
            raise DeviceStateError(self._state_message("drive-to-stop homing", DeviceState.ENABLED))
        self.homed = False
        self._homing = DriveToStop.for_joints(self.specs, speed)
        self._zero_targets()

    def _watch_application(self) -> bool:
        return self._homing is None

    def _wanted_velocities(self, brake_dt: float) -> Sequence[float]:
        homing = self._homing
        if homing is not None and self._state is DeviceState.ENABLED:
            return [homing.velocity(i) for i in range(len(self.specs))]
        return super()._wanted_velocities(brake_dt)

    def _shaping_brakes(self) -> bool:
        return self._homing is None or self._state is not DeviceState.ENABLED

    def _shape_velocities(self, wanted: Sequence[float], dt: float, brake_dt: float) -> list[float]:
        shaped = super()._shape_velocities(wanted, dt, brake_dt)
        homing = self._homing
        if homing is None or self._state is not DeviceState.ENABLED:
            return shaped
        for i, limits in enumerate(self.limits):
            if not homing.done[i]:  # no position limit on the way to the stop
                v = lim.clamp(wanted[i], limits.max_velocity)
                shaped[i] = lim.slew(v, self._commanded[i], limits.max_acceleration, dt)
        return shaped

    def _after_read(self, now: float, fresh: dict[int, JointStatus]) -> None:
        homing = self._homing
        if homing is None:
            return
        if self._state is not DeviceState.ENABLED:
            self._homing = None
            return
        if homing.started is None:
            homing.started = now
        state = self.joint_state
        for i in homing.update(state.currents, state.velocities):
            self._commanded[i] = 0.0  # stalled in its stop: zero at once
            self._overrides[self.specs[i].node] = SET_REFERENCE
            self._stall_until[i] = now + STALL_GRACE
            self._stall_last = max(self._stall_until)
        if homing.finished:
            self._homing, self.homed = None, True
            self._last_command_time = None
        elif homing.expired(now):
            self._homing = None
            reason = f"drive-to-stop not done after {homing.timeout:.0f} s (done: {homing.done})"
            self._enter_fault(StopKind.HOMING, reason, None)

    def _pushing_axes(self) -> list[bool] | None:
        """While a joint homes, and for ``STALL_GRACE`` after it reached its stop, it pushes
        into the stop on purpose: its OVER_CURRENT flag is expected (every other error bit
        still faults the arm, and so does the driver's own current limit) and its
        following error is not checked (the commanded velocity is meant not to be
        reached)."""
        homing, now = self._homing, self._now
        if homing is None and now >= self._stall_last:
            return None
        return [
            (homing is not None and not homing.done[i]) or now < self._stall_until[i]
            for i in range(len(self.specs))
        ]

    # --- gripper -----------------------------------------------------------------------
    @property
    def gripper(self) -> Gripper:
        """The gripper (mailbox; blocks up to ``config.mailbox_timeout`` per call).

        Raises:
            DeviceStateError: this arm has no gripper.
        """
        if self._gripper is None:
            raise DeviceStateError(f"{self.name}: no gripper configured")
        return self._gripper

    def set_gripper_spacing(self, spacing: float) -> None:
        """Finger spacing [m] (0..0.023). Needs CONFIGURED or ENABLED.

        Raises:
            DeviceStateError: wrong state. CommandError: NaN or outside the travel.
            DeviceFault: the controller did not answer.
        """
        if self._state not in (DeviceState.CONFIGURED, DeviceState.ENABLED):
            raise DeviceStateError(self._state_message("a gripper command", DeviceState.ENABLED))
        self.gripper.set_spacing(spacing)

    def open_gripper(self) -> None:
        """Open the gripper fully."""
        self.set_gripper_spacing(self.gripper.spec.max_spacing)

    def close_gripper(self) -> None:
        """Close the gripper fully."""
        self.set_gripper_spacing(0.0)

    def gripper_spacing(self) -> float:
        """Measured finger spacing [m] (mailbox read)."""
        return self.gripper.spacing()
