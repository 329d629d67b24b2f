"""The hardware seam: one small interface that exchanges process images with controllers.

A :class:`Transport` carries :class:`JointCommand` out and :class:`JointStatus` in, plus
TMCL mailbox requests. ``CanTransport`` (python-can) and the EtherCAT transport (pysoem)
implement it; the Arm and Base devices take one and never know which.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, fields

from youbot_hil.common.errors import MailboxError
from youbot_hil.driver.process_image import JointCommand, JointStatus
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest, TmclStatus


@dataclass
class TransportStats:
    """Counters of one transport since it was opened.

    ``bits_*`` are worst-case bit lengths (CAN: with stuffing and interframe space), for bus
    load figures computed from the frames actually sent.
    """

    frames_sent: int = 0
    frames_received: int = 0
    bits_sent: int = 0
    bits_received: int = 0
    decode_errors: int = 0
    send_errors: int = 0
    bus_errors: int = 0
    foreign_frames: int = 0
    mailbox_timeouts: int = 0
    rx_unparsed: int = 0
    rx_over_budget: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


@dataclass(slots=True)
class ReceiveReport:
    """What one ``receive()`` saw beyond the statuses it returned (bus plausibility).

    Attributes:
        answers: node -> distinct STATUS answers that arrived for it (CAN: more than one
            means a second controller with the node's number, or a second master whose
            commands it answers; an identical repeat of a frame is not counted again).
            Empty when the transport cannot tell (EtherCAT addresses a slave by its
            position in the frame: one answer per slave by construction).
        flags_fresh: nodes whose error/status flags came with this receive (CAN sends
            FLAGS on change and every ``FLAGS_EVERY`` commands; EtherCAT every cycle).
        parsed: frames of the expected nodes decoded.
        unparsed: frames of the expected nodes drained but not decoded (over ``budget``).
        over_budget: the receive hit its budget (frames unparsed, or frames left queued).
    """

    answers: dict[int, int] = field(default_factory=dict)
    flags_fresh: set[int] = field(default_factory=set)
    parsed: int = 0
    unparsed: int = 0
    over_budget: bool = False

    def clear(self) -> None:
        """Reset for the next receive (keeps the containers: no allocation)."""
        self.answers.clear()
        self.flags_fresh.clear()
        self.parsed = self.unparsed = 0
        self.over_budget = False


def check_reply(node: int, request: MailboxRequest, reply: MailboxReply) -> MailboxReply:
    """``reply`` if its TMCL status is OK; else MailboxError naming the node, the command and
    the status (the same message on every transport)."""
    if reply.ok:
        return reply
    try:
        status = TmclStatus(reply.status).name
    except ValueError:
        status = str(reply.status)
    raise MailboxError(
        f"node {node}: TMCL command {request.command} type {request.type} "
        f"refused with status {status}"
    )


class Transport(ABC):
    """Exchange process images with a set of motor controllers (nodes).

    Attributes:
        stats: counters since the transport was opened.
        report: what the last ``receive()`` saw (see :class:`ReceiveReport`).
    """

    def __init__(self) -> None:
        self.stats = TransportStats()
        self.report = ReceiveReport()

    @abstractmethod
    def send_commands(self, commands: Mapping[int, JointCommand]) -> None:
        """Send one output image per node (node number -> command).

        Raises:
            BusError: the bus refused the frames.
        """

    @abstractmethod
    def receive(
        self, expect: Collection[int] = (), timeout: float = 0.0, budget: int = 0
    ) -> dict[int, JointStatus]:
        """Status updates completed since the last call, latest per node.

        Waits up to ``timeout`` [s] until every node in ``expect`` has reported; returns
        what it has then (a missing node is simply absent). Never raises on bad frames:
        they are counted in ``stats.decode_errors``. ``budget`` > 0 bounds the work: at
        most that many frames of the ``expect`` nodes are decoded per call, the rest are
        drained and counted (``report.unparsed``); 0 means unbounded. :attr:`report` then
        says what this receive saw.
        """

    @abstractmethod
    def mailbox(self, node: int, request: MailboxRequest, timeout: float = 0.1) -> MailboxReply:
        """Send a TMCL request and wait up to ``timeout`` [s] for its reply.

        Raises:
            MailboxError: no reply in time, or the controller answered an error status.
        """

    def link_problem(self) -> str | None:
        """What is wrong with the link itself right now (e.g. an EtherCAT chain whose frames
        stopped coming back), or None when the transport cannot tell or sees nothing wrong.
        A device names it when its nodes fall silent, so that the fault says "link lost"
        rather than only "no status"."""
        return None

    @abstractmethod
    def close(self) -> None:
        """Release the bus. Never raises."""
