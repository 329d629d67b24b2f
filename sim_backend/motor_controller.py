"""One youBot motor controller's firmware, simulated: the node answers on the bus as a real one.

The model works in the controller's own units (encoder ticks, motor rpm, mA) and its own
direction: the driver's ``inverse`` flag is the driver's business, exactly as on the robot.

What it models (YOUBOT_FACTS.md, can_layout):

- modes: motor stop, position, velocity, current, set position to reference, initialize,
  no more action (keeps the previous motion);
- a velocity loop with an acceleration limit (TMCL param 11 [rpm/s]); a position mode that
  approaches its target on a trapezoid (accelerate, cruise at param 4 [rpm], brake);
- encoder quantization to whole ticks; reported velocity rounded to whole rpm;
- a current estimate: ``I = k_a * acceleration + k_v * velocity + Coulomb`` (gravity-free),
  and a stall current that rises to the current limit (param 6 [mA]) while the motor pushes
  into a mechanical stop, which raises OVER_CURRENT. The coefficients are plausible
  magnitudes (20 % of the current limit at full acceleration or full speed), not identified;
- mechanical stops at the joint's zero (home) and ``stop_margin`` beyond its far software
  limit (none on a wheel);
- the communication timeout (param 90 [ms], default 100 ms, 0 = off): armed by the first
  COMMAND; when no COMMAND arrives in time the motor brakes to zero, flag 0x10000 latches and
  motion commands are ignored until SAP 158 clears it;
- TMCL: GAP/SAP of params 0, 1 (get/set), 2, 3 (get), 4, 6, 11, 90, 156 (get), 158 (set
  clears the timeout); FIRMWARE_VERSION; MVP (absolute/relative) which, on the gripper node,
  moves the gripper bar ``motor`` 0 or 1 at a finite speed.

On every COMMAND the node replies with FLAGS (on change and every ``FLAGS_EVERY`` commands),
TARGETS and RAMP (every ``EXTENDED_EVERY`` commands) and, last, STATUS.

The firmware identity (controller 1610, version 148) is a stand-in: the official driver
checks a version string the 7-byte CAN reply cannot carry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.can_codec import (
    encode_flags,
    encode_mailbox_reply,
    encode_ramp,
    encode_status,
    encode_targets,
)
from youbot_hil.driver.can_layout import EXTENDED_EVERY, FLAGS_EVERY
from youbot_hil.driver.process_image import (
    ControllerMode,
    JointCommand,
    JointStatus,
    StatusFlag,
    pack_status,
)
from youbot_hil.driver.specs import TWO_PI, GripperSpec, JointSpec, iround
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest, TmclCommand, TmclParam, TmclStatus

RawFrame = tuple[int, bytes]
"""One CAN frame as (arbitration id, data)."""

CONTROLLER_TYPE = 1610
FIRMWARE_VERSION = 148
FIRMWARE_VALUE = (CONTROLLER_TYPE << 16) | FIRMWARE_VERSION
TARGET_SPEED = 2
ACTUAL_SPEED = 3
MVP_ABSOLUTE = 0
MVP_RELATIVE = 1
# plain ints: IntFlag arithmetic is slow on the per-frame path
_OVER_CURRENT = int(StatusFlag.OVER_CURRENT)
_HALTED = int(StatusFlag.MOTOR_HALTED)
_VELOCITY_MODE = int(StatusFlag.VELOCITY_MODE)
_POSITION_MODE = int(StatusFlag.POSITION_MODE)
_TORQUE_MODE = int(StatusFlag.TORQUE_MODE)
_REACHED = int(StatusFlag.POSITION_REACHED)
_INITIALIZED = int(StatusFlag.INITIALIZED)
_TIMEOUT = int(StatusFlag.TIMEOUT)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Constants of a simulated controller that the real one keeps in EEPROM or hardware.

    Attributes:
        timeout_ms: communication timeout at power-up (param 90) [ms]; 0 disables it.
        stop_margin: the far mechanical stop lies this far beyond the far limit [rad].
        acceleration_factor: default acceleration (param 11) = factor x the spec's limit.
        velocity_factor: motor speed limit = factor x the spec's velocity limit.
        stall_rise_time: time for the stall current to reach the current limit [s].
        max_substep: physics integration step [s].
        initialized: the node starts initialized (flag 0x8000); else it needs mode 7.
        init_time: duration of the initialization (mode 7) [s].
        gripper_travel_time: time a gripper bar takes over its full travel [s].
    """

    timeout_ms: int = 100
    stop_margin: float = 0.01
    acceleration_factor: float = 2.0
    velocity_factor: float = 2.0
    stall_rise_time: float = 0.05
    max_substep: float = 0.001
    initialized: bool = True
    init_time: float = 0.05
    gripper_travel_time: float = 1.0

    def __post_init__(self) -> None:
        positive = (self.acceleration_factor, self.velocity_factor, self.stall_rise_time,
                    self.max_substep, self.gripper_travel_time)  # fmt: skip
        if not all(math.isfinite(v) and v > 0 for v in positive):
            raise ConfigError(f"controller config: factors and times must be > 0: {self}")
        if not (0 <= self.timeout_ms <= 0xFFFF and self.stop_margin >= 0 and self.init_time >= 0):
            raise ConfigError(f"controller config: timeout, margin or init time invalid: {self}")


DEFAULT_CONFIG = ControllerConfig()


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _wrap32(x: int) -> int:
    return ((x + 2**31) & 0xFFFFFFFF) - 2**31


def _sgn(x: float) -> float:
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


class GripperBars:
    """The two gripper bars on the joint-5 controller: positions in encoder counts.

    Args:
        spec: the gripper (counts over the full travel of one bar).
        travel_time: time over the full travel [s].
    """

    def __init__(self, spec: GripperSpec, travel_time: float) -> None:
        self.spec = spec
        self.positions = [0.0, 0.0]
        self.targets = [0, 0]
        self._speed = spec.counts_full_travel / travel_time  # [counts/s]

    def move(self, bar: int, target: int) -> int:
        """Start bar ``bar`` towards ``target`` counts (clamped to its travel); the target."""
        self.targets[bar] = int(_clamp(target, 0, self.spec.counts_full_travel))
        return self.targets[bar]

    def advance(self, dt: float) -> None:
        """Move both bars for ``dt`` [s]."""
        step = self._speed * dt
        for i, target in enumerate(self.targets):
            self.positions[i] += _clamp(target - self.positions[i], -step, step)

    def spacing(self) -> float:
        """Finger spacing [m]: the two bar travels added (each counts / full * max / 2)."""
        full = self.spec.counts_full_travel
        return sum(self.positions) / full * self.spec.max_spacing / 2.0


class MotorController:
    """One node: a youBot motor controller's firmware on the bus.

    Args:
        spec: the axis it drives (its ``node`` is the bus node unless ``node`` is given).
        angle: initial joint angle [rad], driver convention; the encoder reads it as homed
            (``spec.angle_to_ticks(angle)``).
        node: bus node number, default ``spec.node``.
        config: firmware and physical constants.
        gripper: the gripper this controller carries (joint 5), or None.
        now: time of power-up [s].
    """

    def __init__(self, spec: JointSpec, *, angle: float = 0.0, node: int | None = None,
                 config: ControllerConfig = DEFAULT_CONFIG, gripper: GripperSpec | None = None,
                 now: float = 0.0) -> None:  # fmt: skip
        if not math.isfinite(angle):
            raise ConfigError(f"{spec.name}: initial angle {angle!r} is not finite")
        self.spec = spec
        self.node = spec.node if node is None else node
        self.config = config
        self.gripper = GripperBars(gripper, config.gripper_travel_time) if gripper else None
        self._ticks_per_rad = spec.ticks_per_rev / (spec.gear_ratio * TWO_PI)  # motor ticks
        self._tps_per_rpm = spec.ticks_per_rev / 60.0
        self._pos = spec.sign * angle * self._ticks_per_rad  # true position [ticks]
        self._vel = 0.0  # [rpm]
        self._lo, self._hi = self._stops(spec, config.stop_margin)
        self._offset = 0  # reported position = floor(true) - offset
        max_rpm = spec.max_velocity / (spec.gear_ratio * TWO_PI) * 60.0
        self.max_positioning_velocity = iround(max_rpm)  # param 4 [rpm]
        self.max_current = iround(spec.max_current * 1000.0)  # param 6 [mA]
        accel = spec.max_acceleration / (spec.gear_ratio * TWO_PI) * 60.0
        self.acceleration = iround(config.acceleration_factor * accel)  # param 11 [rpm/s]
        self.timeout_ms = config.timeout_ms  # param 90 [ms]
        self._vmax = config.velocity_factor * max_rpm
        imax = spec.max_current
        self._kv = 0.2 * imax / max_rpm  # [A/rpm]
        self._ka = 0.2 * imax / self.acceleration  # [A/(rpm/s)]
        self._coulomb = 0.03 * imax  # [A]
        self._motion = ControllerMode.MOTOR_STOP
        self._target_pos = self._pos  # [true ticks]
        self._target_vel = 0  # [rpm]
        self._target_current = 0  # [mA]
        self._current = 0.0  # [A]
        self._stall = 0.0  # [A]
        self._over_current = False
        self._reached = False
        self._initialized = config.initialized
        self._init_done_at: float | None = None
        self._timed_out = False
        self._last_command: float | None = None
        self._t = now
        self._commands = 0
        self._sent_flags: int | None = None
        self.stuck_encoder = False
        self._stuck_at = 0
        self.cruise = True
        """Integrate a joint cruising at its velocity target without the substep calls
        (bit-identical, :meth:`_cruise`); False: every substep (the reference)."""

    @staticmethod
    def _stops(spec: JointSpec, margin: float) -> tuple[float, float]:
        if spec.lower is None or spec.upper is None:
            return -math.inf, math.inf
        # The home-side stop is the driver convention's zero (YOUBOT_FACTS.md: "zero of each
        # joint is its mechanical stop"); the far stop lies ``margin`` beyond the far limit.
        k = spec.sign * spec.ticks_per_rev / (spec.gear_ratio * TWO_PI)
        lo, hi = (0.0, spec.upper + margin) if spec.lower >= 0.0 else (spec.lower - margin, 0.0)
        a, b = lo * k, hi * k
        return min(a, b), max(a, b)

    # --- ground truth (SI, driver convention) ---------------------------------------
    @property
    def time(self) -> float:
        """Time the physics has reached [s]."""
        return self._t

    @property
    def angle(self) -> float:
        """True joint angle [rad] (driver convention, not quantized)."""
        return self.spec.sign * self._pos / self._ticks_per_rad

    @property
    def velocity(self) -> float:
        """True joint velocity [rad/s]."""
        return self.spec.sign * self._vel / 60.0 * self.spec.gear_ratio * TWO_PI

    @property
    def current(self) -> float:
        """Motor current estimate [A], in the controller's direction."""
        return self._current

    @property
    def timed_out(self) -> bool:
        """True while the communication-timeout flag is latched."""
        return self._timed_out

    @property
    def mode(self) -> ControllerMode:
        """The motion mode in force (stop, position, velocity or current)."""
        return self._motion

    def set_stuck_encoder(self, stuck: bool) -> None:
        """Freeze (True) or release the reported position at its current value."""
        if stuck and not self.stuck_encoder:
            self._stuck_at = self._encoder()
        self.stuck_encoder = stuck

    # --- physics -----------------------------------------------------------------------
    def advance(self, now: float) -> None:
        """Run the firmware and the physics up to ``now`` [s] (earlier times are ignored)."""
        if now <= self._t:
            return
        deadline = self._timeout_deadline()
        if deadline is not None and deadline < now:
            self._integrate(max(deadline, self._t))
            self._latch_timeout()
        self._integrate(now)

    def _timeout_deadline(self) -> float | None:
        if self._timed_out or self._last_command is None or self.timeout_ms == 0:
            return None
        return self._last_command + self.timeout_ms / 1000.0

    def _latch_timeout(self) -> None:
        self._timed_out = True
        self._motion = ControllerMode.MOTOR_STOP

    def _integrate(self, now: float) -> None:
        dt = now - self._t
        if dt <= 0:
            return
        if self._init_done_at is not None and now >= self._init_done_at:
            self._initialized, self._init_done_at = True, None
        if self.gripper is not None:
            self.gripper.advance(dt)
        self._t = now
        if self._idle():
            self._current = 0.0
            return
        n = min(max(1, math.ceil(dt / self.config.max_substep - 1e-9)), 2000)
        h = dt / n
        if self.cruise and self._cruise(n, h):
            return
        for _ in range(n):
            self._substep(h)

    def _cruise(self, n: int, h: float) -> bool:
        """``n`` substeps of ``h`` [s] at a velocity already at its VELOCITY target (the
        common case: a joint between two commands), done with the very additions the
        substeps would do, in the same order (bit-identical), without their calls. False,
        with nothing changed, when a substep could do more than add: not cruising, or the
        position would reach a limit."""
        if self._motion != ControllerMode.VELOCITY or self._stall != 0.0 or self._blocked():
            return False
        v = self._vel
        if v != _clamp(self._target_vel, -self._vmax, self._vmax):
            return False
        inc = 0.5 * (v + v) * h * self._tps_per_rpm
        pos = self._pos
        for _ in range(n):
            pos = pos + inc
        if not self._lo < pos < self._hi:  # monotonic: inside at the end, inside throughout
            return False
        self._pos = pos
        imax = self.max_current / 1000.0
        estimate = self._ka * 0.0 + self._kv * v + self._coulomb * _sgn(v)  # acc = 0
        self._current = _clamp(estimate, -imax, imax)
        self._over_current = False
        return True

    def _idle(self) -> bool:
        if self._vel != 0.0 or self._stall != 0.0:
            return False
        motion = self._motion
        if motion == ControllerMode.VELOCITY:
            return self._target_vel == 0 or self._blocked()
        if motion == ControllerMode.POSITION:
            return self._reached or self._blocked()
        return motion == ControllerMode.MOTOR_STOP

    def _blocked(self) -> bool:
        return self._timed_out or not self._initialized

    def _desired_velocity(self) -> float:
        if self._blocked() or self._motion == ControllerMode.MOTOR_STOP:
            return 0.0
        if self._motion == ControllerMode.VELOCITY:
            return _clamp(self._target_vel, -self._vmax, self._vmax)
        err = self._target_pos - self._pos  # POSITION
        brake = math.sqrt(1.8 * self.acceleration * self._tps_per_rpm * abs(err))
        return _sgn(err) * min(self.max_positioning_velocity, brake / self._tps_per_rpm)

    def _substep(self, h: float) -> None:
        v0 = self._vel
        amax = self.acceleration * h
        torque_mode = self._motion == ControllerMode.CURRENT and not self._blocked()
        if torque_mode:
            i_cmd = _clamp(self._target_current / 1000.0, -self.spec.max_current,
                           self.spec.max_current)  # fmt: skip
            acc = (i_cmd - self._kv * v0 - self._coulomb * _sgn(v0)) / self._ka
            v1 = _clamp(v0 + _clamp(acc * h, -amax, amax), -self._vmax, self._vmax)
            drive = _sgn(i_cmd)
        else:
            desired = self._desired_velocity()
            v1 = v0 + _clamp(desired - v0, -amax, amax)
            drive = _sgn(desired)
        pos = self._pos + 0.5 * (v0 + v1) * h * self._tps_per_rpm
        if self._motion == ControllerMode.POSITION and not self._blocked():
            err0, err1 = self._target_pos - self._pos, self._target_pos - pos
            if err0 * err1 < 0:  # the step would cross the target: arrive instead
                pos, v1 = self._target_pos, 0.0
        pushing = False
        if pos >= self._hi:
            pos, pushing = self._hi, drive > 0
            v1 = min(v1, 0.0)
        elif pos <= self._lo:
            pos, pushing = self._lo, drive < 0
            v1 = max(v1, 0.0)
        self._pos, self._vel = pos, v1
        self._update_current(v0, v1, h, pushing, drive, torque_mode)
        if self._motion == ControllerMode.POSITION and not torque_mode:
            self._check_reached(amax)

    def _update_current(self, v0: float, v1: float, h: float, pushing: bool, drive: float,
                        torque_mode: bool) -> None:  # fmt: skip
        imax = self.max_current / 1000.0
        if pushing:
            limit = abs(self._target_current) / 1000.0 if torque_mode else imax
            self._stall = min(limit, self._stall + imax / self.config.stall_rise_time * h)
            self._current = drive * self._stall
            self._over_current = self._stall >= imax
            return
        self._stall = 0.0
        if torque_mode:
            self._current = _clamp(self._target_current / 1000.0, -imax, imax)
            self._over_current = abs(self._target_current) > self.max_current
            return
        acc = (v1 - v0) / h
        estimate = self._ka * acc + self._kv * v1 + self._coulomb * _sgn(v1)
        self._current = _clamp(estimate, -imax, imax)
        self._over_current = False

    def _check_reached(self, amax: float) -> None:
        err = self._target_pos - self._pos
        if abs(err) < 1.0 and abs(self._vel) <= amax:
            self._pos, self._vel, self._reached = self._target_pos, 0.0, True
        else:
            self._reached = False

    # --- process data ----------------------------------------------------------------
    def command(self, command: JointCommand, now: float) -> list[RawFrame]:
        """Apply one COMMAND received at ``now`` [s]; the frames of the reply, STATUS last."""
        self.take(command, now)
        return self._reply()

    def take(self, command: JointCommand, now: float) -> None:
        """Apply one process-data command received at ``now`` [s], whatever bus carried it.

        Re-arms the communication timeout (param 90), as every COMMAND does.
        """
        self.advance(now)
        self._last_command = now
        self._apply(command.mode, command.value, now)

    def _apply(self, mode: ControllerMode, value: int, now: float) -> None:
        if mode == ControllerMode.NO_MORE_ACTION:
            return
        if mode == ControllerMode.MOTOR_STOP:
            self._motion = mode
        elif mode == ControllerMode.SET_POSITION_TO_REFERENCE:
            self._offset = math.floor(self._pos) - value
        elif mode == ControllerMode.INITIALIZE:
            if not self._initialized and self._init_done_at is None:
                self._init_done_at = now + self.config.init_time
        elif not self._blocked():
            self._set_motion(mode, value)

    def _set_motion(self, mode: ControllerMode, value: int) -> None:
        self._motion = mode
        if mode == ControllerMode.VELOCITY:
            self._target_vel = value
        elif mode == ControllerMode.POSITION:
            self._target_pos = float(value + self._offset)
            self._reached = False
        elif mode == ControllerMode.CURRENT:
            self._target_current = value

    def _encoder(self) -> int:
        return _wrap32(math.floor(self._pos) - self._offset)

    def flags(self) -> int:
        """The error/status bits now."""
        f = _INITIALIZED if self._initialized else 0
        if self._over_current:
            f |= _OVER_CURRENT
        if -0.5 < self._vel < 0.5:
            f |= _HALTED
        motion = self._motion
        if motion == ControllerMode.VELOCITY:
            f |= _VELOCITY_MODE
        elif motion == ControllerMode.POSITION:
            f |= _POSITION_MODE | (_REACHED if self._reached else 0)
        elif motion == ControllerMode.CURRENT:
            f |= _TORQUE_MODE
        if self._timed_out:
            f |= _TIMEOUT
        return f

    def status(self) -> JointStatus:
        """The input process image now (what the controller reports)."""
        return JointStatus(*self._status_fields())

    def status_image(self) -> bytes:
        """:meth:`status` packed (the 32 bytes of the input image), built directly."""
        return pack_status(*self._status_fields())

    def _status_fields(self) -> tuple[int, int, int, int, int, int, int, int]:
        """position, current, velocity, flags, target position, target current, target
        velocity, ramp velocity: the fields of :class:`JointStatus` in order."""
        stuck = self.stuck_encoder
        rpm = 0 if stuck else iround(self._vel)
        return (
            self._stuck_at if stuck else self._encoder(),
            iround(self._current * 1000.0),
            rpm,
            self.flags(),
            _wrap32(iround(self._target_pos) - self._offset),
            self._target_current,
            self._target_vel,
            rpm,
        )

    def _reply(self) -> list[RawFrame]:
        status = self.status()
        frames: list[RawFrame] = []
        count, self._commands = self._commands, self._commands + 1
        if status.flags != self._sent_flags or count % FLAGS_EVERY == 0:
            frames.append(encode_flags(self.node, status.flags))
            self._sent_flags = status.flags
        if count % EXTENDED_EVERY == 0:
            frames.append(encode_targets(self.node, status))
            frames.append(encode_ramp(self.node, status))
        frames.append(encode_status(self.node, status))
        return frames

    # --- TMCL mailbox --------------------------------------------------------------------
    def mailbox(self, request: MailboxRequest, now: float) -> RawFrame:
        """Answer one TMCL request received at ``now`` [s] with its MBX_REPLY frame."""
        return encode_mailbox_reply(self.node, self.tmcl(request, now))

    def tmcl(self, request: MailboxRequest, now: float) -> MailboxReply:
        """Answer one TMCL request received at ``now`` [s], whatever bus carried it."""
        self.advance(now)
        status, value = self._tmcl(request, now)
        return MailboxReply(int(status), request.command, request.type, _wrap32(value))

    def _tmcl(self, req: MailboxRequest, now: float) -> tuple[TmclStatus, int]:
        cmd = req.command
        if cmd == TmclCommand.FIRMWARE_VERSION:
            return TmclStatus.OK, FIRMWARE_VALUE
        if self.gripper is not None and req.motor in (0, 1) and self._is_gripper_request(req):
            return self._gripper_tmcl(req)
        if req.motor != 0:
            return TmclStatus.INVALID_VALUE, req.value
        if cmd == TmclCommand.GAP:
            return self._get(req.type)
        if cmd == TmclCommand.SAP:
            return self._set(req.type, req.value, now)
        if cmd == TmclCommand.MVP:
            return self._mvp(req.type, req.value)
        return TmclStatus.INVALID_COMMAND, req.value

    @staticmethod
    def _is_gripper_request(req: MailboxRequest) -> bool:
        if req.command == TmclCommand.MVP:
            return True
        position_params = (TmclParam.TARGET_POSITION, TmclParam.ACTUAL_POSITION)
        return req.command == TmclCommand.GAP and req.type in position_params

    def _gripper_tmcl(self, req: MailboxRequest) -> tuple[TmclStatus, int]:
        bars = self.gripper
        if bars is None:  # pragma: no cover - guarded by the caller
            return TmclStatus.INVALID_COMMAND, req.value
        if req.command == TmclCommand.GAP:
            if req.type == TmclParam.TARGET_POSITION:
                return TmclStatus.OK, bars.targets[req.motor]
            return TmclStatus.OK, iround(bars.positions[req.motor])
        if req.type == MVP_ABSOLUTE:
            return TmclStatus.OK, bars.move(req.motor, req.value)
        if req.type == MVP_RELATIVE:
            return TmclStatus.OK, bars.move(req.motor, bars.targets[req.motor] + req.value)
        return TmclStatus.WRONG_TYPE, req.value

    def _get(self, param: int) -> tuple[TmclStatus, int]:
        values = {
            TmclParam.TARGET_POSITION: _wrap32(iround(self._target_pos) - self._offset),
            TmclParam.ACTUAL_POSITION: self._stuck_at if self.stuck_encoder else self._encoder(),
            TARGET_SPEED: self._target_vel,
            ACTUAL_SPEED: iround(self._vel),
            TmclParam.MAX_POSITIONING_VELOCITY: self.max_positioning_velocity,
            TmclParam.MAX_CURRENT: self.max_current,
            TmclParam.ACCELERATION: self.acceleration,
            TmclParam.MOTOR_CONTROLLER_TIMEOUT: self.timeout_ms,
            TmclParam.ERROR_AND_STATUS: self.flags(),
            TmclParam.CLEAR_TIMEOUT_FLAG: int(self._timed_out),
        }
        if param not in values:
            return TmclStatus.WRONG_TYPE, 0
        return TmclStatus.OK, values[param]

    def _set(self, param: int, value: int, now: float) -> tuple[TmclStatus, int]:
        if param == TmclParam.CLEAR_TIMEOUT_FLAG:
            self._timed_out = False
            self._last_command = now
            return TmclStatus.OK, value
        if param == TmclParam.ACTUAL_POSITION:
            self._offset = math.floor(self._pos) - value
            return TmclStatus.OK, value
        if param == TmclParam.TARGET_POSITION:
            return self._mvp(MVP_ABSOLUTE, value)
        return self._set_limit(param, value)

    def _set_limit(self, param: int, value: int) -> tuple[TmclStatus, int]:
        if param == TmclParam.MOTOR_CONTROLLER_TIMEOUT:
            if not 0 <= value <= 0xFFFF:
                return TmclStatus.INVALID_VALUE, value
            self.timeout_ms = value
        elif param in (TmclParam.MAX_POSITIONING_VELOCITY, TmclParam.ACCELERATION,
                       TmclParam.MAX_CURRENT):  # fmt: skip
            if value <= 0:
                return TmclStatus.INVALID_VALUE, value
            if param == TmclParam.MAX_POSITIONING_VELOCITY:
                self.max_positioning_velocity = value
            elif param == TmclParam.ACCELERATION:
                self.acceleration = value
            else:
                self.max_current = value
        else:
            return TmclStatus.WRONG_TYPE, value
        return TmclStatus.OK, value

    def _mvp(self, kind: int, value: int) -> tuple[TmclStatus, int]:
        if kind not in (MVP_ABSOLUTE, MVP_RELATIVE):
            return TmclStatus.WRONG_TYPE, value
        if self._blocked():
            return TmclStatus.COMMAND_NOT_AVAILABLE, value
        target = value if kind == MVP_ABSOLUTE else iround(self._target_pos) - self._offset + value
        self._set_motion(ControllerMode.POSITION, _wrap32(target))
        return TmclStatus.OK, target
