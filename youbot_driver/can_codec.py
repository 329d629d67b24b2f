"""The hot-path CAN codec: ``struct`` packing of the frames described in ``can_layout``.

Pure functions, no I/O: ``encode_*`` return ``(arbitration_id, data)`` and
:func:`decode_frame` returns one typed message or raises :class:`FrameError`.
``tests/test_can_codec.py`` proves this equal to ``youbot.dbc`` decoded by cantools.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import NamedTuple

from youbot_hil.common.errors import FrameError
from youbot_hil.driver.can_layout import DLC, MAX_NODE, MessageKind, can_id
from youbot_hil.driver.process_image import JointCommand, JointStatus, _mode
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest

_CMD = struct.Struct("<iB")
_STATUS = struct.Struct("<ihh")
_FLAGS = struct.Struct("<I")
_PAIR = struct.Struct("<ii")
_MBX_REQ = struct.Struct(">BBBi")
_MBX_REPLY = struct.Struct(">BBBi")
INT16_MIN, INT16_MAX = -(2**15), 2**15 - 1
_COMMAND_BASE = int(MessageKind.COMMAND)  # can_id(COMMAND, node) = this + node
Fields = tuple[int, ...]
"""The integer fields of one frame, in the layout's order (:func:`decode_fields`)."""


class CommandFrame(NamedTuple):
    """COMMAND: the output image of one node."""

    node: int
    command: JointCommand


class StatusFrame(NamedTuple):
    """STATUS: position [ticks], velocity [rpm] and current [mA] of one node."""

    node: int
    position: int
    velocity: int
    current: int


class FlagsFrame(NamedTuple):
    """FLAGS: the error/status bits of one node."""

    node: int
    flags: int


class TargetsFrame(NamedTuple):
    """TARGETS: target position [ticks] and target velocity [rpm]."""

    node: int
    target_position: int
    target_velocity: int


class RampFrame(NamedTuple):
    """RAMP: target current [mA] and ramp generator velocity [rpm]."""

    node: int
    target_current: int
    ramp_velocity: int


class MailboxRequestFrame(NamedTuple):
    """MBX_REQ: a TMCL request to one node."""

    node: int
    request: MailboxRequest


class MailboxReplyFrame(NamedTuple):
    """MBX_REPLY: a TMCL reply from one node."""

    node: int
    reply: MailboxReply


Frame = (
    CommandFrame | StatusFrame | FlagsFrame | TargetsFrame | RampFrame
    | MailboxRequestFrame | MailboxReplyFrame
)  # fmt: skip


def _sat16(x: int) -> int:
    return INT16_MAX if x > INT16_MAX else INT16_MIN if x < INT16_MIN else x


def encode_command(node: int, command: JointCommand) -> tuple[int, bytes]:
    """COMMAND frame for ``node``."""
    return _COMMAND_BASE + node, _CMD.pack(command.value, command.mode)


def encode_status(node: int, status: JointStatus) -> tuple[int, bytes]:
    """STATUS frame; velocity and current saturate to int16."""
    data = _STATUS.pack(status.position, _sat16(status.velocity), _sat16(status.current))
    return can_id(MessageKind.STATUS, node), data


def encode_flags(node: int, flags: int) -> tuple[int, bytes]:
    """FLAGS frame."""
    return can_id(MessageKind.FLAGS, node), _FLAGS.pack(flags)


def encode_targets(node: int, status: JointStatus) -> tuple[int, bytes]:
    """TARGETS frame."""
    data = _PAIR.pack(status.target_position, status.target_velocity)
    return can_id(MessageKind.TARGETS, node), data


def encode_ramp(node: int, status: JointStatus) -> tuple[int, bytes]:
    """RAMP frame."""
    return can_id(MessageKind.RAMP, node), _PAIR.pack(status.target_current, status.ramp_velocity)


def encode_mailbox_request(node: int, req: MailboxRequest) -> tuple[int, bytes]:
    """MBX_REQ frame (TMCL value big-endian, as TMCL has it)."""
    data = _MBX_REQ.pack(req.command, req.type, req.motor, req.value)
    return can_id(MessageKind.MBX_REQ, node), data


def encode_mailbox_reply(node: int, reply: MailboxReply) -> tuple[int, bytes]:
    """MBX_REPLY frame."""
    data = _MBX_REPLY.pack(reply.status, reply.command, reply.type, reply.value)
    return can_id(MessageKind.MBX_REPLY, node), data


def decode_fields(arbitration_id: int, data: bytes | bytearray) -> tuple[MessageKind, int, Fields]:
    """``(kind, node, fields)`` of one frame: its integer fields in the layout's order
    (COMMAND: value, mode; STATUS: position, velocity, current; FLAGS: flags; TARGETS:
    target position, target velocity; RAMP: target current, ramp velocity; MBX_REQ:
    command, type, motor, value; MBX_REPLY: status, command, type, value). The checks of
    :func:`decode_frame`, without building the typed message (a transport reads several
    frames per node and cycle).

    Raises:
        FrameError: an identifier that is not ours, a wrong DLC, or an unknown mode.
    """
    route = _ROUTES.get(arbitration_id)
    if route is None:
        raise FrameError(f"identifier 0x{arbitration_id:x} is not in the youBot CAN mapping")
    kind, node, dlc, layout = route
    if len(data) != dlc:
        raise FrameError(
            f"{kind.name} frame 0x{arbitration_id:03x} needs {dlc} bytes, got {len(data)}"
        )
    fields = layout.unpack(data)
    if kind is MessageKind.COMMAND:
        _mode(fields[1])  # FrameError on an unknown mode
    return kind, node, fields


def decode_frame(arbitration_id: int, data: bytes | bytearray) -> Frame:
    """Decode one frame of the youBot mapping.

    Raises:
        FrameError: an identifier that is not ours, a wrong DLC, or an unknown mode.
    """
    kind, node, fields = decode_fields(arbitration_id, data)
    return _BUILDERS[kind](node, fields)


def _command(node: int, fields: Fields) -> Frame:
    value, mode = fields
    return CommandFrame(node, JointCommand(_mode(mode), value))


_BUILDERS: dict[MessageKind, Callable[[int, Fields], Frame]] = {
    MessageKind.COMMAND: _command,
    MessageKind.STATUS: lambda node, f: StatusFrame(node, *f),
    MessageKind.FLAGS: lambda node, f: FlagsFrame(node, f[0]),
    MessageKind.TARGETS: lambda node, f: TargetsFrame(node, *f),
    MessageKind.RAMP: lambda node, f: RampFrame(node, *f),
    MessageKind.MBX_REQ: lambda node, f: MailboxRequestFrame(node, MailboxRequest(*f)),
    MessageKind.MBX_REPLY: lambda node, f: MailboxReplyFrame(node, MailboxReply(*f)),
}
_LAYOUTS = {
    MessageKind.COMMAND: _CMD,
    MessageKind.STATUS: _STATUS,
    MessageKind.FLAGS: _FLAGS,
    MessageKind.TARGETS: _PAIR,
    MessageKind.RAMP: _PAIR,
    MessageKind.MBX_REQ: _MBX_REQ,
    MessageKind.MBX_REPLY: _MBX_REPLY,
}
#: identifier -> (kind, node, DLC, struct) for every identifier of the mapping
#: (``can_layout.split_id`` of each, computed once).
_ROUTES: dict[int, tuple[MessageKind, int, int, struct.Struct]] = {
    can_id(kind, node): (kind, node, DLC[kind], _LAYOUTS[kind])
    for kind in MessageKind
    for node in range(1, MAX_NODE + 1)
}
