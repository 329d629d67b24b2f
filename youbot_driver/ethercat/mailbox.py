"""TMCL over the youBot's EtherCAT mailbox: the 8-byte messages and their raw exchange.

The youBot controllers do not speak CoE in their mailbox: KUKA's driver writes 8 raw bytes
into sync manager 0 with SOEM's ``ec_mbxsend`` (no mailbox header) and reads 8 raw bytes
back from sync manager 1 with ``ec_mbxreceive`` (``EthercatMaster.cpp``,
``sendMailboxMessage`` / ``receiveMailboxMessage``):

request: ``module address, command, type, motor, value`` (value int32 big-endian);
reply:   ``reply address, module address, status, command, value`` (big-endian).

The reply carries no type: :func:`decode_reply` takes it from the request. The firmware
version reply (command 136, type 0) is not a status reply but 8 ASCII characters such as
``"1610V200"`` (controller 1610, firmware 2.00; KUKA's ``FirmWareRequest::GetOutput``).

pysoem exposes no raw mailbox call, so :func:`exchange` does what ``ec_mbxsend`` and
``ec_mbxreceive`` do, with the slave's configured-address read/write primitives
(``_fprd`` / ``_fpwr``): wait for SM0 empty, write the whole mailbox, poll SM1's
"mailbox full" bit, read the whole mailbox (which frees it).
"""

from __future__ import annotations

import re
import struct
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, TypeVar

from youbot_hil.common.errors import FrameError, MailboxError
from youbot_hil.driver.ethercat.soem import (
    REG_SM0,
    REG_SM1,
    SM_MAILBOX_FULL,
    SM_STATUS_OFFSET,
    SlaveLike,
)
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest, TmclCommand, TmclParam, TmclStatus

T = TypeVar("T")

TMCL_SIZE = 8
_REQUEST = struct.Struct(">BBBBi")
_REPLY = struct.Struct(">BBBBi")
_SM = struct.Struct("<HH")
_FIRMWARE = re.compile(r"(\d+)V(\d+)")


class ModuleAddress(IntEnum):
    """TMCL module addresses on a youBot controller (KUKA ``ProtocolDefinitions.hpp``)."""

    DRIVE = 1
    GRIPPER = 2


#: Axis parameters only the gripper is asked for by mailbox (the drives' positions travel
#: in the process image): target (0) and actual (1) position.
_GRIPPER_PARAMS = (TmclParam.TARGET_POSITION, TmclParam.ACTUAL_POSITION)


def infer_module(request: MailboxRequest) -> ModuleAddress:
    """The module a project request is meant for, when the caller did not say.

    The generic :class:`MailboxRequest` carries no module address, and KUKA's firmware
    needs GRIPPER (2) for the gripper bars. The project never sends MVP to a drive (a
    drive's motion goes through the process image; an MVP on DRIVE would move joint 5),
    never addresses motor (bank) != 0 on a single-axis drive, and reads positions only of
    the gripper: those go to GRIPPER, everything else to DRIVE.
    """
    if request.command == TmclCommand.MVP or request.motor != 0:
        return ModuleAddress.GRIPPER
    is_axis_param = request.command in (TmclCommand.GAP, TmclCommand.SAP)
    if is_axis_param and request.type in _GRIPPER_PARAMS:
        return ModuleAddress.GRIPPER
    return ModuleAddress.DRIVE


def encode_request(request: MailboxRequest, module: int = ModuleAddress.DRIVE) -> bytes:
    """The 8 bytes KUKA's driver writes into the mailbox for ``request``."""
    if not 0 <= module <= 0xFF:
        raise FrameError(f"TMCL module address {module} outside 0..255")
    return _REQUEST.pack(module, request.command, request.type, request.motor, request.value)


def decode_reply(data: bytes, request: MailboxRequest) -> MailboxReply:
    """Parse a status reply (first 8 bytes of the mailbox) to ``request``.

    Raises:
        FrameError: fewer than 8 bytes, or the reply answers another command.
    """
    if len(data) < TMCL_SIZE:
        raise FrameError(f"TMCL reply is {TMCL_SIZE} bytes, got {len(data)}")
    _reply_addr, _module, status, command, value = _REPLY.unpack_from(data)
    if command != request.command:
        raise FrameError(f"TMCL reply to command {command}, expected {request.command}")
    return MailboxReply(status=status, command=command, type=request.type, value=value)


@dataclass(frozen=True, slots=True)
class FirmwareVersion:
    """A controller's firmware identification.

    Attributes:
        controller: controller type number (e.g. 174, 1610, 1632).
        version: firmware version number as the controller writes it (e.g. 200).
        text: the raw 8-character reply.
    """

    controller: int
    version: int
    text: str


def firmware_request() -> MailboxRequest:
    """TMCL 136 type 0: the firmware version as text."""
    return MailboxRequest(TmclCommand.FIRMWARE_VERSION, 0, 0, 0)


def decode_firmware(data: bytes) -> FirmwareVersion:
    """Parse the ASCII firmware reply, e.g. ``b"1610V200"``; FrameError when malformed."""
    text = data[:TMCL_SIZE].split(b"\0", 1)[0].decode("ascii", errors="replace")
    match = _FIRMWARE.match(text)
    if match is None:
        raise FrameError(f"firmware reply {data[:TMCL_SIZE]!r} is not NNNNVnnn")
    return FirmwareVersion(controller=int(match[1]), version=int(match[2]), text=text)


def status_name(status: int) -> str:
    """The TMCL status by name, or its number."""
    try:
        return TmclStatus(status).name
    except ValueError:
        return str(status)


# --- raw mailbox exchange ------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MailboxLayout:
    """Where a slave's two mailboxes live in its ESC memory (from its SM0/SM1 registers)."""

    write_address: int
    write_size: int
    read_address: int
    read_size: int


def read_layout(slave: SlaveLike) -> MailboxLayout:
    """Read SM0/SM1 start and length; MailboxError when the slave has no mailbox."""
    try:
        w_addr, w_len = _SM.unpack(slave._fprd(REG_SM0, _SM.size))
        r_addr, r_len = _SM.unpack(slave._fprd(REG_SM1, _SM.size))
    except Exception as exc:  # pysoem raises WkcError (not ours) when the slave is silent
        raise MailboxError(f"slave {slave.name!r}: cannot read its mailbox setup: {exc!r}") from exc
    if w_len < TMCL_SIZE or r_len < TMCL_SIZE:
        raise MailboxError(
            f"slave {slave.name!r}: mailboxes of {w_len}/{r_len} bytes, need {TMCL_SIZE}"
        )
    return MailboxLayout(w_addr, w_len, r_addr, r_len)


def _full(slave: SlaveLike, sm: int) -> bool:
    status = slave._fprd(sm + SM_STATUS_OFFSET, 1)
    return bool(status[0] & SM_MAILBOX_FULL)


def drain(slave: SlaveLike, layout: MailboxLayout) -> bool:
    """Read and drop a stale reply if one waits in SM1; True when one was dropped."""
    if _full(slave, REG_SM1):
        slave._fprd(layout.read_address, layout.read_size)
        return True
    return False


def exchange(
    slave: SlaveLike,
    layout: MailboxLayout,
    message: bytes,
    timeout: float,
    lock: AbstractContextManager[Any] | None = None,
    poll: float = 0.0005,
) -> bytes:
    """Write ``message`` into the slave's mailbox and return the raw reply.

    Args:
        slave: the pysoem slave (or stand-in).
        layout: its mailbox addresses (:func:`read_layout`).
        message: the 8 TMCL bytes; padded with zeros to the mailbox size.
        timeout: how long to wait for SM0 to empty and for the reply [s].
        lock: a ``threading.Lock``-like context manager held around each ESC access.
        poll: pause between status polls [s].

    Raises:
        MailboxError: the slave did not take the request or did not answer in time, or an
            ESC access failed (lost slave).
    """
    guard: AbstractContextManager[Any] = lock if lock is not None else nullcontext()
    deadline = time.monotonic() + timeout
    padded = message.ljust(layout.write_size, b"\0")
    try:
        _wait(slave, REG_SM0, False, deadline, guard, poll)
        _retry(lambda: drain(slave, layout), deadline, guard, poll)
        with guard:  # not repeated: a lost answer can hide a write that arrived, and a
            slave._fpwr(layout.write_address, padded)  # request must not go twice
        _wait(slave, REG_SM1, True, deadline, guard, poll)
        return _read(slave, layout, deadline, guard, poll)
    except MailboxError:
        raise
    except Exception as exc:  # WkcError and friends from pysoem
        raise MailboxError(f"slave {slave.name!r}: mailbox access failed: {exc!r}") from exc


def _lost(exc: BaseException) -> bool:
    """True for pysoem's ``WkcError``: a datagram came back unanswered (a frame lost or
    late, or the slave gone); this module does not import pysoem, so it goes by the name."""
    return type(exc).__name__ == "WkcError"


def _retry(fn: Callable[[], T], deadline: float, guard: AbstractContextManager[Any],
           poll: float) -> T:  # fmt: skip
    """``fn()`` under ``guard``, again after a lost datagram until ``deadline`` [s], as
    SOEM's own mailbox functions repeat theirs; only for reads of ESC registers, which
    change nothing (the request's write is never repeated)."""
    while True:
        try:
            with guard:
                return fn()
        except Exception as exc:
            if not _lost(exc) or time.monotonic() >= deadline:
                raise
        time.sleep(poll)


def _read(slave: SlaveLike, layout: MailboxLayout, deadline: float,
          guard: AbstractContextManager[Any], poll: float) -> bytes:  # fmt: skip
    """The reply from SM1; read again after a lost datagram while SM1 still holds it (once
    it is empty the slave handed the reply out and the answer was lost: an error)."""
    while True:
        try:
            with guard:
                return bytes(slave._fprd(layout.read_address, layout.read_size))
        except Exception as exc:
            if not _lost(exc) or time.monotonic() >= deadline:
                raise
        if not _retry(lambda: _full(slave, REG_SM1), deadline, guard, poll):
            raise MailboxError(f"slave {slave.name!r}: the reply was lost on its way back")
        time.sleep(poll)


def _wait(slave: SlaveLike, sm: int, full: bool, deadline: float,
          guard: AbstractContextManager[Any], poll: float) -> None:  # fmt: skip
    while True:
        if _retry(lambda: _full(slave, sm), deadline, guard, poll) == full:
            return
        if time.monotonic() >= deadline:
            what = "reply" if full else "empty request mailbox"
            raise MailboxError(f"slave {slave.name!r}: no {what} in time")
        time.sleep(poll)
