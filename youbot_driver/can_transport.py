"""The youBot process image over a python-can bus (``can_layout`` mapping).

Status frames of a node are merged into its last :class:`JointStatus`: FLAGS, TARGETS and
RAMP update their fields, and STATUS completes the update (the controller sends it last).
Frames that are not ours, or do not decode, are counted and ignored.

Bounded receive (bus plausibility, docs/bus-plausibility.md): with a ``budget`` of K, one
``receive()`` decodes at most K frames of the expected nodes and drains (counts, does not
decode) the ones beyond; it takes at most ``RX_DRAIN_FACTOR * K`` frames off the bus in
all and leaves the rest queued. Its cost is bounded whatever arrives; a flood shows up in
``report.over_budget`` and the device decides. A STATUS that differs from one already
taken for the same node in the same receive is a second answer (``report.answers``); an
identical repeat of the frame is not, nor is the late STATUS of an earlier COMMAND: each
COMMAND sent opens one expected answer (at most ``MAX_OUTSTANDING`` per node, so lost
frames cannot hide a twin for long), and only a STATUS that no COMMAND is waiting for
counts as a second answer.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Collection, Mapping

import can

from youbot_hil.common.errors import BusError, FrameError, MailboxTimeout
from youbot_hil.driver.can_codec import decode_fields, encode_command, encode_mailbox_request
from youbot_hil.driver.can_layout import MessageKind, frame_bits
from youbot_hil.driver.process_image import JointCommand, JointStatus
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest
from youbot_hil.driver.transport import ReceiveReport, Transport, check_reply

_NODE_MASK = 0x7F
_STATUS, _FLAGS, _TARGETS, _RAMP, _MBX_REPLY = (
    MessageKind.STATUS, MessageKind.FLAGS, MessageKind.TARGETS, MessageKind.RAMP,
    MessageKind.MBX_REPLY,
)  # fmt: skip
# Where each field of a node's image sits: the order of the JointStatus fields.
_POSITION_AT, _CURRENT_AT, _VELOCITY_AT, _FLAGS_AT = 0, 1, 2, 3
_TARGET_POSITION_AT, _TARGET_CURRENT_AT, _TARGET_VELOCITY_AT, _RAMP_VELOCITY_AT = 4, 5, 6, 7
_IMAGE_FIELDS = 8
_FRAME_BITS = tuple(frame_bits(dlc) for dlc in range(9))


def _frame_bits(dlc: int) -> int:
    """``can_layout.frame_bits``, looked up for a classic frame (0-8 bytes)."""
    return _FRAME_BITS[dlc] if 0 <= dlc <= 8 else frame_bits(dlc)


#: One receive takes at most this many times its budget of frames off the bus in all
#: (frames of other nodes on a shared bus included); the rest stay queued.
RX_DRAIN_FACTOR = 4
#: Unanswered COMMANDs per node that a STATUS may still answer (one late cycle, and one now).
MAX_OUTSTANDING = 2


class CanTransport(Transport):
    """A :class:`Transport` over one python-can bus.

    Args:
        bus: an open python-can bus (see ``youbot_hil.driver.bus.open_bus``).
        owns_bus: shut the bus down on :meth:`close`.
        send_timeout: how long ``bus.send`` may block [s].
    """

    def __init__(self, bus: can.BusABC, owns_bus: bool = True, send_timeout: float = 0.01) -> None:
        super().__init__()
        self.bus = bus
        self._owns_bus = owns_bus
        self._send_timeout = send_timeout
        self._fields: dict[int, list[int]] = {}  # node -> its last image, field by field
        self._latest: dict[int, JointStatus | None] = {}  # ... as a JointStatus, None: stale
        self._fresh: dict[int, JointStatus] = {}
        self._fresh_values: dict[int, tuple[int, ...]] = {}  # the fields of each fresh one
        self._replies: dict[int, MailboxReply] = {}
        self._pending = ReceiveReport()  # filled by the frames until receive() hands it over
        self._outstanding: dict[int, int] = {}  # COMMANDs per node not answered yet (capped)
        self._expect: Collection[int] = ()
        self._budget = 0
        self._taken = 0

    # --- output ------------------------------------------------------------------
    def _send(self, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=self._send_timeout)
        except (can.CanError, OSError) as exc:
            self.stats.send_errors += 1
            raise BusError(f"send 0x{arbitration_id:03x} failed: {exc}") from exc
        self.stats.frames_sent += 1
        self.stats.bits_sent += _frame_bits(len(data))

    def send_commands(self, commands: Mapping[int, JointCommand]) -> None:
        """Send one COMMAND frame per node."""
        outstanding = self._outstanding
        for node, command in commands.items():
            self._send(*encode_command(node, command))
            waiting = outstanding.get(node, 0) + 1
            outstanding[node] = waiting if waiting < MAX_OUTSTANDING else MAX_OUTSTANDING

    # --- input -------------------------------------------------------------------
    def _handle(self, msg: can.Message) -> None:
        stats = self.stats
        if msg.is_error_frame:
            stats.bus_errors += 1
            return
        stats.frames_received += 1
        stats.bits_received += _frame_bits(msg.dlc)
        if msg.is_extended_id or msg.is_remote_frame:
            stats.foreign_frames += 1
            return
        try:
            kind, node, fields = decode_fields(msg.arbitration_id, msg.data)
        except FrameError:
            stats.decode_errors += 1
            return
        if kind is _STATUS:
            self._take_status(node, fields)
            return
        if kind is _MBX_REPLY:
            self._replies[node] = MailboxReply(*fields)
            return
        # FLAGS, TARGETS and RAMP merge into the node's last image (STATUS completes it)
        if kind is _FLAGS:
            self._image(node)[_FLAGS_AT] = fields[0]
            self._pending.flags_fresh.add(node)
        elif kind is _TARGETS:
            image = self._image(node)
            image[_TARGET_POSITION_AT], image[_TARGET_VELOCITY_AT] = fields
        elif kind is _RAMP:
            image = self._image(node)
            image[_TARGET_CURRENT_AT], image[_RAMP_VELOCITY_AT] = fields
        else:  # commands and requests of another master on the bus
            return
        self._latest[node] = None  # its JointStatus is built again when asked for

    def _image(self, node: int) -> list[int]:
        """The node's last input image as a mutable list of the :class:`JointStatus`
        fields, in their order (all 0 before the node's first status frame)."""
        image = self._fields.get(node)
        if image is None:
            image = self._fields[node] = [0] * _IMAGE_FIELDS
        return image

    def _take_status(self, node: int, fields: tuple[int, ...]) -> None:
        image = self._image(node)
        image[_POSITION_AT], image[_VELOCITY_AT], image[_CURRENT_AT] = fields
        values = tuple(image)
        previous = self._fresh_values.get(node)
        if previous != values:  # an identical repeat of the frame is no answer
            answers = self._pending.answers
            waiting = self._outstanding.get(node, 0)
            if waiting > 0:  # the answer to a COMMAND of ours (maybe a late one)
                self._outstanding[node] = waiting - 1
                answers.setdefault(node, 1)
            else:  # an answer nobody asked for: a twin controller, another master
                answers[node] = answers.get(node, 1) + 1
        status = JointStatus(*values)
        self._fresh[node] = self._latest[node] = status
        self._fresh_values[node] = values

    def _recv_one(self, timeout: float) -> bool:
        try:
            msg = self.bus.recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            self.stats.bus_errors += 1
            raise BusError(f"receive failed: {exc}") from exc
        if msg is None:
            return False
        self._handle(msg)
        return True

    def _take_one(self, timeout: float) -> bool:
        """One frame within the receive budget; False when none came or the budget is spent."""
        budget = self._budget
        if not budget:
            return self._recv_one(timeout)
        pending = self._pending
        if self._taken >= budget * RX_DRAIN_FACTOR:
            pending.over_budget = True
            return False
        try:
            msg = self.bus.recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            self.stats.bus_errors += 1
            raise BusError(f"receive failed: {exc}") from exc
        if msg is None:
            return False
        self._taken += 1
        if (msg.arbitration_id & _NODE_MASK) in self._expect:
            if pending.parsed >= budget:  # drained, counted, not decoded
                pending.unparsed += 1
                pending.over_budget = True
                self.stats.rx_unparsed += 1
                self.stats.frames_received += 1
                return True
            pending.parsed += 1
        self._handle(msg)
        return True

    def receive(
        self, expect: Collection[int] = (), timeout: float = 0.0, budget: int = 0
    ) -> dict[int, JointStatus]:
        """Drain the bus (within ``budget``, see the module docstring); wait up to
        ``timeout`` [s] for every node in ``expect``."""
        deadline = time.monotonic() + timeout
        self._expect, self._budget, self._taken = expect, max(0, budget), 0
        try:
            while self._take_one(0.0):
                pass
            while not all(n in self._fresh for n in expect):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._take_one(remaining):
                    break
        finally:
            self._budget = 0
        if self._pending.over_budget:
            self.stats.rx_over_budget += 1
        fresh, self._fresh = self._fresh, {}
        self._fresh_values.clear()
        self.report, self._pending = self._pending, self.report
        self._pending.clear()
        return fresh

    def latest(self, node: int) -> JointStatus | None:
        """The last status of ``node`` seen so far (fresh or not)."""
        if node not in self._latest:
            return None
        status = self._latest[node]
        if status is None:  # a FLAGS, TARGETS or RAMP frame came after its last STATUS
            status = self._latest[node] = JointStatus(*self._fields[node])
        return status

    # --- mailbox -------------------------------------------------------------------
    def mailbox(self, node: int, request: MailboxRequest, timeout: float = 0.1) -> MailboxReply:
        """Send a TMCL request over MBX_REQ and wait for the MBX_REPLY of ``node``."""
        self._replies.pop(node, None)
        self._send(*encode_mailbox_request(node, request))
        deadline = time.monotonic() + timeout
        while node not in self._replies:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._recv_one(remaining):
                if node in self._replies:
                    break
                self.stats.mailbox_timeouts += 1
                raise MailboxTimeout(
                    f"node {node}: no reply to TMCL command {request.command} type "
                    f"{request.type} within {timeout * 1000:.0f} ms"
                )
        return check_reply(node, request, self._replies.pop(node))

    def close(self) -> None:
        """Shut the bus down (if owned); never raises."""
        if not self._owns_bus:
            return
        with contextlib.suppress(Exception):  # the stop path must not raise
            self.bus.shutdown()
