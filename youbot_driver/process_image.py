"""The youBot motor controller's process image, per joint slave, as the real firmware has it.

Out (master -> controller), 5 bytes, little-endian, packed: ``int32 value; uint8 mode``.
In (controller -> master), 32 bytes: ``int32 actual position [ticks], actual current [mA],
actual velocity [motor rpm]; uint32 error flags; int32 target position, target current,
target velocity, ramp generator velocity`` (``YouBotSlaveMsg.hpp`` in KUKA's driver).

Both transports carry exactly this image: EtherCAT byte for byte, CAN split into frames
(``can_codec``).
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from youbot_hil.common.errors import FrameError

COMMAND_SIZE = 5
STATUS_SIZE = 32
_COMMAND = struct.Struct("<iB")
_STATUS = struct.Struct("<iiiIiiii")
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
#: Velocity commands :func:`velocity_command` keeps (a youBot axis spans a few thousand rpm
#: either way; beyond that the least recently used are built again).
VELOCITY_COMMANDS_CACHED = 16384


class ControllerMode(IntEnum):
    """Controller modes of the output process image."""

    MOTOR_STOP = 0
    POSITION = 1
    VELOCITY = 2
    NO_MORE_ACTION = 3
    SET_POSITION_TO_REFERENCE = 4
    CURRENT = 6
    INITIALIZE = 7


class StatusFlag(IntFlag):
    """Error and status bits of the input process image."""

    OVER_CURRENT = 0x1
    UNDER_VOLTAGE = 0x2
    OVER_VOLTAGE = 0x4
    OVER_TEMPERATURE = 0x8
    MOTOR_HALTED = 0x10
    HALL_SENSOR_ERROR = 0x20
    VELOCITY_MODE = 0x200
    POSITION_MODE = 0x400
    TORQUE_MODE = 0x800
    POSITION_REACHED = 0x4000
    INITIALIZED = 0x8000
    TIMEOUT = 0x10000
    I2T_EXCEEDED = 0x20000


#: Bits that mean the axis is in trouble (the rest are status bits).
ERROR_FLAGS = (
    StatusFlag.OVER_CURRENT
    | StatusFlag.UNDER_VOLTAGE
    | StatusFlag.OVER_VOLTAGE
    | StatusFlag.OVER_TEMPERATURE
    | StatusFlag.HALL_SENSOR_ERROR
    | StatusFlag.TIMEOUT
    | StatusFlag.I2T_EXCEEDED
)


def describe_flags(flags: int) -> str:
    """Names of the set bits, e.g. ``"OVER_CURRENT|TIMEOUT"``, or ``"none"``."""
    names = [f.name for f in StatusFlag if flags & f and f.name]
    unknown = flags & ~sum(StatusFlag)
    if unknown:
        names.append(f"0x{unknown:x}")
    return "|".join(names) if names else "none"


@dataclass(frozen=True, slots=True)
class JointCommand:
    """Output image: a controller mode and its setpoint.

    Attributes:
        mode: the controller mode.
        value: setpoint in controller units: ticks (position), motor rpm (velocity),
            mA (current); ignored for the other modes.
    """

    mode: ControllerMode
    value: int = 0

    def pack(self) -> bytes:
        """The 5-byte output image."""
        return _COMMAND.pack(self.value, self.mode)

    @classmethod
    def unpack(cls, data: bytes) -> JointCommand:
        """Parse a 5-byte output image; FrameError on a wrong size or an unknown mode."""
        if len(data) != COMMAND_SIZE:
            raise FrameError(f"command image is {COMMAND_SIZE} bytes, got {len(data)}")
        value, mode = _COMMAND.unpack(data)
        return cls(mode=_mode(mode), value=value)


_MODES = {int(m): m for m in ControllerMode}


def _mode(raw: int) -> ControllerMode:
    mode = _MODES.get(raw)  # a dict lookup: calling the enum costs several times more
    if mode is None:
        valid = ", ".join(f"{m.value}={m.name}" for m in ControllerMode)
        raise FrameError(f"unknown controller mode {raw} (valid: {valid})")
    return mode


STOP_COMMAND = JointCommand(ControllerMode.VELOCITY, 0)


@functools.lru_cache(maxsize=VELOCITY_COMMANDS_CACHED)
def velocity_command(rpm: int) -> JointCommand:
    """The output image ``JointCommand(VELOCITY, rpm)`` [motor rpm], one shared immutable
    object per value: a device sends one per axis every cycle, and a frozen dataclass costs
    more to build than to look up."""
    return JointCommand(ControllerMode.VELOCITY, rpm)


def pack_status(
    position: int, current: int, velocity: int, flags: int, target_position: int,
    target_current: int, target_velocity: int, ramp_velocity: int,
) -> bytes:  # fmt: skip
    """The 32-byte input image of these fields (as :class:`JointStatus`, whose ``pack`` this
    is), without building the object: for a simulated firmware answering every cycle."""
    return _STATUS.pack(position, current, velocity, flags, target_position, target_current,
                        target_velocity, ramp_velocity)  # fmt: skip


@dataclass(frozen=True, slots=True)
class JointStatus:
    """Input image: what the controller reports, in controller units.

    Attributes:
        position: actual position [ticks].
        current: actual current [mA].
        velocity: actual velocity [motor rpm].
        flags: error and status bits (:class:`StatusFlag`).
        target_position: position setpoint [ticks].
        target_current: current setpoint [mA].
        target_velocity: velocity setpoint [motor rpm].
        ramp_velocity: ramp generator velocity [motor rpm].
    """

    position: int
    current: int
    velocity: int
    flags: int
    target_position: int = 0
    target_current: int = 0
    target_velocity: int = 0
    ramp_velocity: int = 0

    def pack(self) -> bytes:
        """The 32-byte input image."""
        return pack_status(
            self.position, self.current, self.velocity, self.flags,
            self.target_position, self.target_current, self.target_velocity,
            self.ramp_velocity,
        )  # fmt: skip

    @classmethod
    def unpack(cls, data: bytes) -> JointStatus:
        """Parse a 32-byte input image; FrameError on a wrong size."""
        if len(data) != STATUS_SIZE:
            raise FrameError(f"status image is {STATUS_SIZE} bytes, got {len(data)}")
        return cls(*_STATUS.unpack(data))

    @property
    def errors(self) -> int:
        """Only the error bits of ``flags``."""
        return self.flags & ERROR_FLAGS
