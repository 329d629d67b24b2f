"""The hot-path CAN codec: ``struct`` packing of the frames described in ``can_layout``.

Pure functions, no I/O: ``encode_*`` return ``(arbitration_id, data)`` and
:func:`decode_frame` returns one typed message or raises :class:`FrameError`.
``tests/test_can_codec.py`` proves this equal to ``youbot.dbc`` decoded by cantools.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from youbot_hil.common.errors import FrameError
from youbot_hil.driver.can_layout import DLC, MessageKind, can_id, split_id
from youbot_hil.driver.process_image import JointCommand, JointStatus, _mode
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest

_CMD = struct.Struct("<iB")
_STATUS = struct.Struct("<ihh")
_FLAGS = struct.Struct("<I")
_PAIR = struct.Struct("<ii")
_MBX_REQ = struct.Struct(">BBBi")
_MBX_REPLY = struct.Struct(">BBBi")
INT16_MIN, INT16_MAX = -(2**15), 2**15 - 1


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
    return can_id(MessageKind.COMMAND, node), _CMD.pack(command.value, command.mode)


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


def decode_frame(arbitration_id: int, data: bytes | bytearray) -> Frame:
    """Decode one frame of the youBot mapping.

    Raises:
        FrameError: an identifier that is not ours, a wrong DLC, or an unknown mode.
    """
    parsed = split_id(arbitration_id)
    if parsed is None:
        raise FrameError(f"identifier 0x{arbitration_id:x} is not in the youBot CAN mapping")
    kind, node = parsed
    if len(data) != DLC[kind]:
        raise FrameError(
            f"{kind.name} frame 0x{arbitration_id:03x} needs {DLC[kind]} bytes, got {len(data)}"
        )
    return _DECODERS[kind](node, bytes(data))


def _dec_command(node: int, data: bytes) -> Frame:
    value, mode = _CMD.unpack(data)
    return CommandFrame(node, JointCommand(_mode(mode), value))


def _dec_status(node: int, data: bytes) -> Frame:
    return StatusFrame(node, *_STATUS.unpack(data))


def _dec_flags(node: int, data: bytes) -> Frame:
    return FlagsFrame(node, _FLAGS.unpack(data)[0])


def _dec_targets(node: int, data: bytes) -> Frame:
    return TargetsFrame(node, *_PAIR.unpack(data))


def _dec_ramp(node: int, data: bytes) -> Frame:
    return RampFrame(node, *_PAIR.unpack(data))


def _dec_mbx_req(node: int, data: bytes) -> Frame:
    return MailboxRequestFrame(node, MailboxRequest(*_MBX_REQ.unpack(data)))


def _dec_mbx_reply(node: int, data: bytes) -> Frame:
    return MailboxReplyFrame(node, MailboxReply(*_MBX_REPLY.unpack(data)))


_DECODERS = {
    MessageKind.COMMAND: _dec_command,
    MessageKind.STATUS: _dec_status,
    MessageKind.FLAGS: _dec_flags,
    MessageKind.TARGETS: _dec_targets,
    MessageKind.RAMP: _dec_ramp,
    MessageKind.MBX_REQ: _dec_mbx_req,
    MessageKind.MBX_REPLY: _dec_mbx_reply,
}
