"""The shared motor device: lifecycle, command shaping, watchdogs and faults for a set of axes.

One cycle is ``write(now)`` (shape the commands through the limits and send one output image
per node) then ``read(now, timeout)`` (take the statuses, update the state, run the
watchdogs). ``now`` [s] comes from a Clock, so the same code runs on the wall clock or in
lockstep with a simulation. ``cycle(now, timeout)`` does both.

Nothing at run time raises out of ``write``/``read``: a silent node, error flags, an
over-current, a bus failure or a reply that fails a plausibility check move the device to
FAULT (see :attr:`MotorDevice.fault`) and the device keeps sending velocity commands that
ramp every motor to zero, then zeros, so the controllers' own communication timeout only
latches when the host is really gone. Command setters raise: DeviceStateError when the
device is not ENABLED, CommandError for NaN, inf and out-of-range values (and the device
then stops).

Bus plausibility (``plausibility``, docs/bus-plausibility.md): every reply is a suspect. A
position that jumped further than the velocity limit allows (POSITION_JUMP, the status is
not taken), a second controller answering for a node (DUPLICATE_NODE), a velocity beyond
the limit plus a margin (OVERSPEED), a velocity the commands cannot explain
(FOLLOWING_ERROR), a controller mode the driver did not command (MODE_MISMATCH) and a
receive that exceeds its bounded budget of frames (RX_FLOOD) each fault the device under
their own :class:`StopKind`; the motors are then commanded to ramp to zero as for any fault.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Sequence
from dataclasses import replace
from enum import Enum

from youbot_hil.common.errors import (
    BusError,
    CommandError,
    DeviceFault,
    DeviceStateError,
    MailboxError,
    MailboxTimeout,
)
from youbot_hil.driver import limits as lim
from youbot_hil.driver.devices.plausibility import Plausibility, Violation
from youbot_hil.driver.devices.types import (
    DeviceConfig,
    DeviceState,
    FaultRecord,
    JointStates,
    StopKind,
)
from youbot_hil.driver.limits import AxisLimits
from youbot_hil.driver.process_image import (
    STOP_COMMAND,
    ControllerMode,
    JointCommand,
    JointStatus,
    StatusFlag,
    describe_flags,
    velocity_command,
)
from youbot_hil.driver.specs import JointSpec, iround
from youbot_hil.driver.tmcl import (
    MailboxRequest,
    TmclCommand,
    TmclParam,
    clear_timeout_flag,
    set_param,
)
from youbot_hil.driver.transport import Transport

log = logging.getLogger("youbot_hil.driver.devices")

#: Zero-velocity cycles :meth:`MotorDevice.close` sends before it lets go.
CLOSE_STOP_CYCLES = 3


#: Encoder ticks by which the braking envelope stays inside each position limit: the
#: reading lags the true position by up to one tick, and the rpm rounding adds a little.
BRAKE_MARGIN_TICKS = 4


#: The SI row of an axis without a status yet.
_NO_ROW = (math.nan, math.nan, math.nan, math.nan)
_NO_MORE_ACTION = ControllerMode.NO_MORE_ACTION
_SET_REFERENCE = ControllerMode.SET_POSITION_TO_REFERENCE
_OVER_CURRENT = int(StatusFlag.OVER_CURRENT)


def _brake_limits(spec: JointSpec) -> AxisLimits:
    """The axis limits with the position range shrunk by ``BRAKE_MARGIN_TICKS``."""
    limits = AxisLimits.from_spec(spec)
    if limits.lower is None or limits.upper is None:
        return limits
    margin = BRAKE_MARGIN_TICKS * abs(spec.ticks_to_angle(1))
    return replace(limits, lower=limits.lower + margin, upper=limits.upper - margin)


class TargetKind(Enum):
    """What an axis is asked to do."""

    VELOCITY = "velocity"  # value [rad/s]
    POSITION = "position"  # value [rad], reached by a driver-side velocity profile
    CURRENT = "current"  # value [A] in the axis direction


class MotorDevice:
    """A set of motor axes on one transport, with lifecycle, limits and watchdogs.

    Args:
        transport: the bus (``CanTransport``, EtherCAT...). The device does not close it.
        specs: one :class:`JointSpec` per axis, in axis order.
        config: timing and watchdog settings; may be replaced as an attribute.
        name: device name for messages ("arm", "base").
    """

    def __init__(
        self,
        transport: Transport,
        specs: Sequence[JointSpec],
        config: DeviceConfig | None = None,
        name: str = "device",
    ) -> None:
        if not specs:
            raise DeviceStateError(f"{name}: a device needs at least one axis")
        self.transport = transport
        self.specs: tuple[JointSpec, ...] = tuple(specs)
        self.limits: tuple[AxisLimits, ...] = tuple(AxisLimits.from_spec(s) for s in specs)
        self._brake_limits = tuple(_brake_limits(s) for s in specs)
        self.config = config if config is not None else DeviceConfig()
        self.name = name
        self.nodes: tuple[int, ...] = tuple(s.node for s in specs)
        self._names = tuple(s.name for s in specs)
        self._max_currents = tuple(lm.max_current for lm in self.limits)  # [A]
        self.firmware: dict[int, int | None] = {}
        self.history: list[FaultRecord] = []
        self.cycles = 0
        self._state = DeviceState.CONNECTED
        self._fault: FaultRecord | None = None
        self._last_stop: FaultRecord | None = None
        self._now = math.nan
        self._reset_runtime()

    def _reset_runtime(self) -> None:
        n = len(self.specs)
        self._zero_targets()
        self._commanded = [0.0] * n
        self._predicted = [math.nan] * n  # position estimate for the limits [rad]
        self._predicted_at = [math.nan] * n  # time of that estimate [s]
        # per axis: the last accepted status, its time [s] (NaN: none yet) and flags
        self._status: list[JointStatus | None] = [None] * n
        self._status_time = [math.nan] * n
        self._flags = [0] * n
        self._rows = [_NO_ROW] * n  # SI (angle, velocity, current, torque) of each status
        self._joint_state: JointStates | None = None  # built on first use after a status
        self._missed = [0] * n  # consecutive reads without a status, per axis
        self._over = [0] * n  # consecutive statuses over the current limit, per axis
        self._serial = self._seen_serial = 0
        self._last_command_time: float | None = None
        self._last_write: float | None = None
        self._last_commands: dict[int, JointCommand] = {}
        self._overrides: dict[int, JointCommand] = {}
        self._plaus = Plausibility(self.specs, self.config)
        self._velocity_modes = [ControllerMode.VELOCITY] * n
        self._modes = [ControllerMode.VELOCITY] * n  # mode sent this cycle, per axis
        self._modes_before = [ControllerMode.VELOCITY] * n  # ... and the cycle before

    # --- properties ------------------------------------------------------------------
    @property
    def state(self) -> DeviceState:
        """The lifecycle state."""
        return self._state

    @property
    def fault(self) -> FaultRecord | None:
        """The record of the current fault (None unless the state is FAULT)."""
        return self._fault

    @property
    def last_stop(self) -> FaultRecord | None:
        """The record of the most recent stop or fault, whatever caused it."""
        return self._last_stop

    @property
    def commanded_velocities(self) -> tuple[float, ...]:
        """The velocity [rad/s] each axis was commanded by the last ``write()``, after the
        limits (velocity, braking, acceleration ramp, rpm rounding): where the next
        ``write()`` ramps from. 0 for an axis in CONFIGURED or not yet written."""
        return tuple(self._commanded)

    def ramp_interval(self, now: float) -> float:
        """The interval [s] a ``write(now)`` ramps the commands over (at the acceleration
        limit): the time since the last write, within [1e-6, ``config.max_step``]; the
        nominal period before the first write."""
        dt = self.config.period if self._last_write is None else now - self._last_write
        dt = 1e-6 if dt < 1e-6 else dt  # max(dt, 1e-6), min(dt, max_step): comparisons
        max_step = self.config.max_step
        return max_step if max_step < dt else dt

    @property
    def last_commands(self) -> dict[int, JointCommand]:
        """The output images sent by the last ``write()``, node -> command."""
        return dict(self._last_commands)

    @property
    def joint_state(self) -> JointStates:
        """Measured positions [rad], velocities [rad/s], currents [A], torques [Nm] (one
        immutable snapshot per accepted status set: built once, shared by every reader)."""
        if self._joint_state is None:
            self._joint_state = self._build_joint_state()
        return self._joint_state

    def _build_joint_state(self) -> JointStates:
        positions, velocities, currents, torques = zip(*self._rows, strict=True)
        return JointStates(
            self._names, positions, velocities, currents, torques, tuple(self._flags),
            min(self._status_time),
        )  # fmt: skip

    def _axis_state(self, i: int) -> tuple[float, float, float, float]:
        """(angle [rad], velocity [rad/s], current [A], torque [Nm]) of axis ``i``'s last
        accepted status, NaN before any (``JointSpec.status_to_si``, kept from the read)."""
        return self._rows[i]

    def _position(self, i: int) -> float:
        """Position estimate [rad] now: the last status advanced by the velocity commanded
        since (a status is one cycle old when the next command goes out, more when frames
        are lost); the limits brake on it."""
        return self._predicted[i]

    def _predict(self, now: float) -> None:
        predicted, at, commanded = self._predicted, self._predicted_at, self._commanded
        for i, v in enumerate(commanded):
            elapsed = now - at[i]
            predicted[i] += v * (elapsed if elapsed > 0.0 else 0.0)  # max(0.0, elapsed)
            at[i] = now

    # --- lifecycle ---------------------------------------------------------------------
    def configure(self, clear: bool = True) -> None:
        """Read each controller's firmware, set its communication timeout (TMCL 90) and
        clear its latched timeout flag (TMCL 158). CONNECTED/CONFIGURED -> CONFIGURED.

        ``clear`` False leaves the clearing to the caller: :func:`clear_timeouts` over
        every device it runs, right before its loop commands them (a clear re-arms the
        node's timeout; see there).

        Raises:
            DeviceStateError: called while ENABLED, STOPPING or FAULT.
            DeviceFault: a node did not answer its mailbox (the fault names it).
        """
        if self._state not in (DeviceState.CONNECTED, DeviceState.CONFIGURED):
            raise DeviceStateError(
                f"{self.name}: configure() needs CONNECTED or CONFIGURED, "
                f"state is {self._state.value}"
            )
        timeout_ms = iround(self.config.controller_timeout * 1000.0)
        for node in self.nodes:
            self.firmware[node] = self._read_firmware(node)
            if timeout_ms > 0:
                self._mailbox(node, set_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT, timeout_ms))
        if clear:
            clear_timeouts([self])
        self._reset_runtime()
        self._state = DeviceState.CONFIGURED
        log.info("%s: configured nodes %s", self.name, self.nodes)

    def _ask(self, node: int, request: MailboxRequest) -> int:
        """One configuration request (idempotent: read a value, set a parameter, clear a
        flag), asked up to ``config.mailbox_attempts`` times while it times out: on a
        lossy bus one lost request or reply is a timeout, not a dead node. A refusal or
        any other error is not retried."""
        attempts, timeout = self.config.mailbox_attempts, self.config.mailbox_timeout
        for attempt in range(1, attempts):
            try:
                return self.transport.mailbox(node, request, timeout).value
            except MailboxTimeout as exc:
                log.warning(
                    "%s: %s; asking again (%d of %d)", self.name, exc, attempt + 1, attempts
                )
        try:  # the last attempt
            return self.transport.mailbox(node, request, timeout).value
        except MailboxTimeout as exc:
            raise MailboxTimeout(f"{exc} ({attempts} attempts)") from exc

    def _read_firmware(self, node: int) -> int | None:
        request = MailboxRequest(TmclCommand.FIRMWARE_VERSION, 1, 0, 0)
        try:
            return self._ask(node, request)
        except MailboxError as exc:
            if "refused" in str(exc):  # the node answered, it just has no such command
                return None
            raise DeviceFault(f"{self.name}: no mailbox reply ({exc})", node) from exc

    def _mailbox(self, node: int, request: MailboxRequest) -> int:
        try:
            return self._ask(node, request)
        except (MailboxError, BusError) as exc:
            raise DeviceFault(f"{self.name}: mailbox failed ({exc})", node) from exc

    def enable(self) -> None:
        """CONFIGURED -> ENABLED. Every axis starts at zero velocity.

        Raises:
            DeviceStateError: not CONFIGURED, or a node has not reported a status since
                ``configure()``/``reset_fault()`` (run one ``cycle()`` first), or reports
                error flags.
        """
        if self._state is not DeviceState.CONFIGURED:
            raise DeviceStateError(self._state_message("enable()", DeviceState.CONFIGURED))
        missing = [n for n, status in zip(self.nodes, self._status, strict=True) if status is None]
        if missing:
            raise DeviceStateError(
                f"{self.name}: no status yet from nodes {missing}; run cycle() before enable()"
            )
        self._zero_targets()
        self._last_command_time = None
        self._seen_serial = self._serial
        self._state = DeviceState.ENABLED
        log.info("%s: enabled", self.name)

    def stop(self) -> None:
        """Ramp every motor to zero at its deceleration (ENABLED -> STOPPING). Never raises."""
        with contextlib.suppress(Exception):
            if self._state is DeviceState.ENABLED:
                self._begin_stop(StopKind.USER, "stop() called", None)

    def reset_fault(self) -> None:
        """FAULT -> CONFIGURED: clear the controllers' timeout flags and the watchdogs.

        The device needs fresh statuses (one ``cycle()``) and an explicit ``enable()`` to
        move again; a condition that persists faults it again on the next ``read()``.

        Raises:
            DeviceStateError: the device is not in FAULT.
            DeviceFault: a node did not answer (the device stays in FAULT).
        """
        if self._state is not DeviceState.FAULT:
            raise DeviceStateError(self._state_message("reset_fault()", DeviceState.FAULT))
        clear_timeouts([self])
        self._fault = None
        self._reset_runtime()
        self._state = DeviceState.CONFIGURED
        log.info("%s: fault reset", self.name)

    def close(self) -> None:
        """Send zero velocity to every node a few times and go back to CONNECTED.

        Never raises. The transport stays open (its owner closes it).
        """
        for _ in range(CLOSE_STOP_CYCLES):
            with contextlib.suppress(Exception):
                self.transport.send_commands(dict.fromkeys(self.nodes, STOP_COMMAND))
        self._state = DeviceState.CONNECTED
        self._zero_targets()

    def _state_message(self, what: str, needed: DeviceState) -> str:
        msg = f"{self.name}: {what} needs {needed.value}, state is {self._state.value}"
        if self._fault is not None:
            msg += f" ({self._fault})"
        return msg

    # --- commands ----------------------------------------------------------------------
    def _set_targets(self, kind: TargetKind, values: Sequence[float]) -> None:
        """Validate and store one target per axis; refusing stops the device."""
        if self._state is not DeviceState.ENABLED:
            self._require_enabled(f"a {kind.value} command")
        try:
            lim.require_length(self.name, values, len(self.specs))
            if kind is TargetKind.POSITION:
                checked = [
                    lim.check_position(lm, v) for lm, v in zip(self.limits, values, strict=True)
                ]
            else:
                what, finite = kind.value, lim.require_finite
                checked = [
                    finite(name, what, v) for name, v in zip(self._names, values, strict=True)
                ]
        except CommandError as exc:
            self._refuse(exc)
            raise
        self._target_kind, self._target_values = kind, checked
        self._serial += 1

    def _zero_targets(self) -> None:
        """Every axis: velocity 0 (what stop, fault and enable start from)."""
        self._target_kind = TargetKind.VELOCITY
        self._target_values = [0.0] * len(self.specs)

    def _require_enabled(self, what: str) -> None:
        if self._state is not DeviceState.ENABLED:
            raise DeviceStateError(self._state_message(what, DeviceState.ENABLED))

    def _refuse(self, exc: CommandError) -> None:
        if self._state is DeviceState.ENABLED:
            self._begin_stop(StopKind.COMMAND_REFUSED, str(exc), None)

    def _begin_stop(self, kind: StopKind, reason: str, node: int | None) -> None:
        self._record(kind, reason, node)
        self._state = DeviceState.STOPPING
        self._zero_targets()
        level = logging.INFO if kind is StopKind.USER else logging.WARNING
        log.log(level, "%s: stopping: %s", self.name, self._last_stop)

    def _enter_fault(self, kind: StopKind, reason: str, node: int | None) -> None:
        """Go to FAULT (the first fault wins; never raises)."""
        if self._state in (DeviceState.FAULT, DeviceState.CONNECTED):
            return
        self._fault = self._record(kind, reason, node)
        self._state = DeviceState.FAULT
        self._zero_targets()
        log.error("%s: FAULT: %s", self.name, self._fault)

    def _record(self, kind: StopKind, reason: str, node: int | None) -> FaultRecord:
        record = FaultRecord(self._now, kind, reason, node, self._state, dict(self._last_commands))
        self._last_stop = record
        self.history.append(record)
        return record

    # --- the cycle ---------------------------------------------------------------------
    def cycle(self, now: float, timeout: float = 0.0) -> JointStates:
        """``write(now)`` then ``read(now, timeout)``; returns the joint state."""
        self.write(now)
        return self.read(now, timeout)

    def write(self, now: float) -> None:
        """Shape the commands through the limits and send one output image per node.

        Args:
            now: current time [s] from the device's clock.

        Raises:
            DeviceStateError: the device is CONNECTED (``configure()`` first).
        """
        if self._state is DeviceState.CONNECTED:
            raise DeviceStateError(f"{self.name}: write() before configure()")
        self._now = now
        dt = self.ramp_interval(now)
        self._last_write = now
        self._check_application(now)
        self._predict(now)
        period = self.config.period
        brake_dt = (period if period > dt else dt) * self.config.brake_cycles  # max(dt, period)
        commands = self._compute_commands(dt, brake_dt)
        self._last_commands = commands
        try:
            self.transport.send_commands(commands)
        except BusError as exc:
            self._enter_fault(StopKind.BUS, f"send failed: {exc}", None)
        self.cycles += 1

    def _check_application(self, now: float) -> None:
        if self._state is not DeviceState.ENABLED or not self._watch_application():
            return
        if self._serial != self._seen_serial or self._last_command_time is None:
            self._seen_serial, self._last_command_time = self._serial, now
            return
        age = now - self._last_command_time
        if age > self.config.app_timeout:
            limit = self.config.app_timeout * 1e3
            reason = f"no command for {age * 1e3:.1f} ms (timeout {limit:.1f} ms)"
            self._begin_stop(StopKind.APPLICATION_WATCHDOG, reason, None)

    def _watch_application(self) -> bool:
        """False while the device itself commands (homing)."""
        return True

    def _compute_commands(self, dt: float, brake_dt: float) -> dict[int, JointCommand]:
        if self._state is DeviceState.CONFIGURED:
            self._commanded = [0.0] * len(self.specs)
            commands = dict.fromkeys(self.nodes, STOP_COMMAND)
        else:
            commands = self._shaped_commands(dt, brake_dt)
            if self._state is DeviceState.STOPPING and self._all_stopped():
                self._state = DeviceState.CONFIGURED
                log.info("%s: stopped", self.name)
        overridden = bool(self._overrides)
        if overridden:
            commands.update(self._overrides)
            self._overrides = {}
        self._note_modes(commands, not overridden and self._target_kind is not TargetKind.CURRENT)
        return commands

    def _note_modes(self, commands: dict[int, JointCommand], all_velocity: bool) -> None:
        """Remember the modes sent (for the mode check) and rebase the jump check of an
        axis sent SET_POSITION_TO_REFERENCE (its encoder is set anew). ``all_velocity``:
        the commands are velocity commands, one per axis (no loop needed)."""
        self._modes_before, self._modes = self._modes, self._modes_before
        modes = self._modes
        if all_velocity:
            modes[:] = self._velocity_modes
            return
        for i, node in enumerate(self.nodes):
            mode = commands[node].mode if node in commands else _NO_MORE_ACTION
            modes[i] = mode
            if mode is _SET_REFERENCE:
                self._plaus.rebase(i, self._now)

    def _all_stopped(self) -> bool:
        return all(abs(v) <= self.config.stop_epsilon for v in self._commanded)

    def _shaped_commands(self, dt: float, brake_dt: float) -> dict[int, JointCommand]:
        """Per axis: velocity/position targets through the limits, currents clipped."""
        if self._target_kind is TargetKind.CURRENT:
            return {
                node: self._current_command(i, current)
                for i, (node, current) in enumerate(
                    zip(self.nodes, self._target_values, strict=True)
                )
            }
        velocities = self._shape_velocities(self._wanted_velocities(brake_dt), dt, brake_dt)
        # Per axis the rpm the official driver rounds to, or one rpm toward zero when
        # rounding up would leave the braking envelope; _commanded: the velocity it is.
        # A braked velocity (brake_at_limits(v) == v) rounded toward zero stays inside the
        # envelope (0 < vq <= v <= the braking speed, or the mirror): no check needed.
        braked = self._shaping_brakes()
        commands: dict[int, JointCommand] = {}
        commanded, predicted, brake = self._commanded, self._predicted, lim.brake_at_limits
        for i, (spec, limits, v) in enumerate(
            zip(self.specs, self._brake_limits, velocities, strict=True)
        ):
            rpm, vq = spec.quantize_velocity(v)
            outward = not braked or (vq > v if v > 0.0 else vq < v)  # |vq| > |v|
            limited = limits.lower is not None  # (a wheel: brake_at_limits(v) is v)
            if rpm and outward and limited and brake(limits, vq, predicted[i], brake_dt) != vq:
                rpm -= 1 if rpm > 0 else -1
                vq = spec.rpm_to_velocity(rpm)
            commanded[i] = vq
            commands[spec.node] = velocity_command(rpm)
        return commands

    def _wanted_velocities(self, brake_dt: float) -> Sequence[float]:
        """The velocity [rad/s] each axis' target asks for, before the limits: a velocity
        target itself, a position target's approach velocity (a current target does not
        come here). Read only: it may be the device's own list of targets."""
        if self._target_kind is TargetKind.VELOCITY:
            return self._target_values
        gain, predicted = self.config.position_gain, self._predicted
        return [
            lim.approach_velocity(limits, target, predicted[i], brake_dt, gain)
            for i, (limits, target) in enumerate(
                zip(self._brake_limits, self._target_values, strict=True)
            )
        ]

    def _shaping_brakes(self) -> bool:
        """True when every velocity :meth:`_shape_velocities` returns is braked at the
        position limits (``brake_at_limits(v) == v``); False while a subclass shapes some
        axes without the brake (drive-to-stop homing)."""
        return True

    def _shape_velocities(self, wanted: Sequence[float], dt: float, brake_dt: float) -> list[float]:
        """Each axis on its own: velocity limit, braking before limits, acceleration."""
        shape, commanded, predicted = lim.shape_velocity, self._commanded, self._predicted
        return [
            shape(limits, w, commanded[i], predicted[i], dt, brake_dt)
            for i, (limits, w) in enumerate(zip(self._brake_limits, wanted, strict=True))
        ]

    def _current_command(self, i: int, current: float) -> JointCommand:
        limits, spec, q = self.limits[i], self.specs[i], self._position(i)
        amps = lim.clip_current(limits, current)
        outside_up = limits.upper is not None and q >= limits.upper and amps > 0
        outside_low = limits.lower is not None and q <= limits.lower and amps < 0
        if outside_up or outside_low:
            amps = 0.0
        measured = self._rows[i][1]
        self._commanded[i] = 0.0 if math.isnan(measured) else measured
        return JointCommand(ControllerMode.CURRENT, spec.sign * iround(amps * 1000.0))

    def read(self, now: float, timeout: float = 0.0) -> JointStates:
        """Take the statuses that arrived, update the state, run the node watchdogs.

        Per axis, in axis order: the node watchdog (silent node), the position-jump check
        (an implausible status is not taken), the error flags, the current limit, then the
        bus plausibility checks. The violations fault the device in this order: node
        watchdog, flags and current of every axis first, then position jumps, then
        plausibility, then the receive budget; the first one wins.

        Args:
            now: current time [s] from the device's clock.
            timeout: longest wait for every node's status [s] (0 in lockstep).

        Raises:
            DeviceStateError: the device is CONNECTED.
        """
        if self._state is DeviceState.CONNECTED:
            raise DeviceStateError(f"{self.name}: read() before configure()")
        self._now = now
        plaus = self._plaus
        try:
            fresh = self.transport.receive(self.nodes, timeout, plaus.budget)
        except BusError:
            fresh = {}
        report = self.transport.report
        answers, flags_fresh = report.answers, report.flags_fresh
        config = self.config
        n_silent, over_cycles = config.node_timeout_cycles, config.over_current_cycles
        mask = config.fault_flags
        pushing = self._pushing_axes()
        taken, times, missed, over = self._status, self._status_time, self._missed, self._over
        rows, flags_of, commanded = self._rows, self._flags, self._commanded
        predicted, predicted_at = self._predicted, self._predicted_at
        in_current = self._target_kind is TargetKind.CURRENT  # no following-error check
        modes, modes_before, max_currents = self._modes, self._modes_before, self._max_currents
        node_faults: list[Violation] = []  # watchdog, flags, current: entered first
        jumps: list[Violation] = []
        implausible: list[Violation] = []
        for i, spec in enumerate(self.specs):
            node = spec.node
            status = fresh.get(node)
            if status is None:
                missed[i] += 1
            else:  # (no status before: no jump check, whatever dt is)
                jump = plaus.position_jump(i, status, taken[i], now - times[i], now)
                if jump is not None:  # not taken: nothing downstream sees it
                    jumps.append((StopKind.POSITION_JUMP, jump, node))
                    del fresh[node]
                    status = None
            if status is None:
                if missed[i] >= n_silent:
                    node_faults.append(self._silent(i))
                continue
            flags, current = status.flags, status.current
            taken[i], times[i], flags_of[i] = status, now, flags
            self._joint_state = None
            rows[i] = row = spec.status_to_si(status.position, status.velocity, current)
            predicted[i], predicted_at[i] = row[0], now
            missed[i] = 0
            push = pushing is not None and pushing[i]
            bad = flags & (mask & ~_OVER_CURRENT if push else mask)
            if bad:
                reason = f"{spec.name}: error flags {describe_flags(bad)} (0x{flags:x})"
                node_faults.append((StopKind.NODE_ERROR, reason, node))
            amps = abs(current) / 1000.0
            over[i] = over[i] + 1 if amps > max_currents[i] else 0
            if over[i] >= over_cycles:
                node_faults.append((StopKind.OVER_CURRENT,
                    f"{spec.name}: current {amps:.3f} A above {max_currents[i]} A for "
                    f"{over[i]} cycles", node))  # fmt: skip
            follow = None if push or in_current else commanded[i]
            violation = plaus.check_axis(
                i, status, row[1], follow, (modes[i], modes_before[i]),
                node in flags_fresh, answers.get(node, 0) if answers else 0,
            )  # fmt: skip
            if violation is not None:
                implausible.append(violation)
        for violation in node_faults:
            self._enter_fault(*violation)
        for violation in jumps:
            self._enter_fault(*violation)
        for violation in implausible:
            self._enter_fault(*violation)
        violation = plaus.check_receive(report.over_budget, report.parsed, report.unparsed)
        if violation is not None:
            self._enter_fault(*violation)
        self._after_read(now, fresh)
        return self.joint_state

    def _silent(self, i: int) -> Violation:
        """The NODE_SILENT fault of axis ``i`` (its node missed too many reads)."""
        spec = self.specs[i]
        last = self._status_time[i]
        since = "never" if self._status[i] is None else f"last at t={last:.4f}s"
        link = self.transport.link_problem()
        cause = f"; {link}" if link else ""
        reason = f"{spec.name}: no status for {self._missed[i]} cycles ({since}){cause}"
        return (StopKind.NODE_SILENT, reason, spec.node)

    def _pushing_axes(self) -> Sequence[bool] | None:
        """Per axis: True while it pushes into a stop on purpose (hook for homing): its
        OVER_CURRENT flag is then expected and its following error is not checked. None
        (the usual case): no axis does."""
        return None

    def _after_read(self, now: float, fresh: dict[int, JointStatus]) -> None:
        """Hook for subclasses (odometry, homing); called after every ``read()``."""


def clear_timeouts(devices: Sequence[MotorDevice]) -> None:
    """Clear the latched communication timeout (TMCL 158) of every node of ``devices``, in
    one pass (device by device, node by node) that no lost frame interrupted.

    A clear also re-arms the node's timeout (TMCL 90): from then on the node waits at most
    ``controller_timeout`` for its next COMMAND, then brakes and latches the flag again. A
    lost request or reply costs one ``mailbox_timeout`` (100 ms by default, as long as the
    controllers' own timeout), in which the nodes cleared before it would time out again.
    So a pass in which a reply times out starts over from the first node, up to
    ``mailbox_attempts`` passes: the pass that gets through clears every node within a few
    round trips, and the caller's loop commands them from then on (the CONFIGURED state
    sends zero-velocity commands). On EtherCAT the process data keeps every node commanded
    anyway; on a lossy CAN bus a clear per node with its own retries let the nodes cleared
    first time out while a later node's reply was waited for (``rehearse --robot-bus can``
    with ``tools/scenarios/lossy-can.toml``). A refusal or any other error is not retried.

    Raises:
        DeviceFault: a node's clear failed, or timed out in every pass (the fault names
            the device and the node).
    """
    if not devices:
        return
    passes = max(d.config.mailbox_attempts for d in devices)
    for k in range(1, passes + 1):
        device, node = devices[0], -1  # the one being cleared when a mailbox call fails
        try:
            for device in devices:
                for node in device.nodes:
                    device.transport.mailbox(
                        node, clear_timeout_flag(), device.config.mailbox_timeout
                    )
            return
        except MailboxTimeout as exc:
            if k == passes:
                raise DeviceFault(
                    f"{device.name}: mailbox failed ({exc}; {passes} passes)", node
                ) from exc
            log.warning("%s: %s; clearing every node's timeout again (pass %d of %d)",
                        device.name, exc, k + 1, passes)  # fmt: skip
        except (MailboxError, BusError) as exc:
            raise DeviceFault(f"{device.name}: mailbox failed ({exc})", node) from exc
