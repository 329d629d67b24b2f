"""TMCL (Trinamic Motion Control Language) mailbox messages of the youBot controllers.

A request names a command, a type (the parameter number for SAP/GAP), a motor (bank) and a
32-bit value; the reply carries a status (100 = ok) and a value. The same messages travel
over the EtherCAT mailbox and, in this project's CAN mapping, over MBX_REQ / MBX_REPLY.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from youbot_hil.common.errors import FrameError

UINT8_MAX = 0xFF
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


class TmclCommand(IntEnum):
    """TMCL instruction numbers used by the youBot driver."""

    ROR = 1
    ROL = 2
    MST = 3
    MVP = 4
    SAP = 5
    GAP = 6
    STAP = 7
    RSAP = 8
    SGP = 9
    GGP = 10
    FIRMWARE_VERSION = 136


class TmclParam(IntEnum):
    """Axis parameters (the ``type`` of SAP/GAP) this project reads or writes."""

    TARGET_POSITION = 0
    ACTUAL_POSITION = 1
    MAX_POSITIONING_VELOCITY = 4
    MAX_CURRENT = 6
    ACCELERATION = 11
    MOTOR_CONTROLLER_TIMEOUT = 90
    ERROR_AND_STATUS = 156
    CLEAR_TIMEOUT_FLAG = 158


class TmclStatus(IntEnum):
    """Reply status codes (100 = success)."""

    WRONG_CHECKSUM = 1
    INVALID_COMMAND = 2
    WRONG_TYPE = 3
    INVALID_VALUE = 4
    EEPROM_LOCKED = 5
    COMMAND_NOT_AVAILABLE = 6
    OK = 100
    LOADED_INTO_EEPROM = 101


#: Motor (bank) numbers of the gripper's two bars on the joint-5 controller.
GRIPPER_BAR_LEFT = 0
GRIPPER_BAR_RIGHT = 1


@dataclass(frozen=True, slots=True)
class MailboxRequest:
    """A TMCL request: ``command`` with ``type`` (parameter), ``motor`` (bank), ``value``."""

    command: int
    type: int
    motor: int
    value: int

    def __post_init__(self) -> None:
        _check_u8("command", self.command)
        _check_u8("type", self.type)
        _check_u8("motor", self.motor)
        _check_i32(self.value)


@dataclass(frozen=True, slots=True)
class MailboxReply:
    """A TMCL reply: ``status`` (100 = ok), echo of ``command`` and ``type``, ``value``."""

    status: int
    command: int
    type: int
    value: int

    def __post_init__(self) -> None:
        _check_u8("status", self.status)
        _check_u8("command", self.command)
        _check_u8("type", self.type)
        _check_i32(self.value)

    @property
    def ok(self) -> bool:
        """True when the controller accepted the request."""
        return self.status in (TmclStatus.OK, TmclStatus.LOADED_INTO_EEPROM)


def _check_u8(name: str, value: int) -> None:
    if not 0 <= value <= UINT8_MAX:
        raise FrameError(f"TMCL {name} {value} outside 0..255")


def _check_i32(value: int) -> None:
    if not INT32_MIN <= value <= INT32_MAX:
        raise FrameError(f"TMCL value {value} outside int32")


def set_param(param: int, value: int, motor: int = 0) -> MailboxRequest:
    """SAP: set axis parameter ``param`` to ``value``."""
    return MailboxRequest(TmclCommand.SAP, param, motor, value)


def get_param(param: int, motor: int = 0) -> MailboxRequest:
    """GAP: read axis parameter ``param``."""
    return MailboxRequest(TmclCommand.GAP, param, motor, 0)


def clear_timeout_flag(motor: int = 0) -> MailboxRequest:
    """SAP 158: clear the latched communication-timeout flag (0x10000)."""
    return set_param(TmclParam.CLEAR_TIMEOUT_FLAG, 0, motor)
