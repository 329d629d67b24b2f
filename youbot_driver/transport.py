"""The hardware seam: one small interface that exchanges process images with controllers.

A :class:`Transport` carries :class:`JointCommand` out and :class:`JointStatus` in, plus
TMCL mailbox requests. ``CanTransport`` (python-can) and the EtherCAT transport (pysoem)
implement it; the Arm and Base devices take one and never know which.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Collection, Mapping
from dataclasses import dataclass, fields

from youbot_hil.driver.process_image import JointCommand, JointStatus
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest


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

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


class Transport(ABC):
    """Exchange process images with a set of motor controllers (nodes)."""

    def __init__(self) -> None:
        self.stats = TransportStats()

    @abstractmethod
    def send_commands(self, commands: Mapping[int, JointCommand]) -> None:
        """Send one output image per node (node number -> command).

        Raises:
            BusError: the bus refused the frames.
        """

    @abstractmethod
    def receive(self, expect: Collection[int] = (), timeout: float = 0.0) -> dict[int, JointStatus]:
        """Status updates completed since the last call, latest per node.

        Waits up to ``timeout`` [s] until every node in ``expect`` has reported; returns
        what it has then (a missing node is simply absent). Never raises on bad frames:
        they are counted in ``stats.decode_errors``.
        """

    @abstractmethod
    def mailbox(self, node: int, request: MailboxRequest, timeout: float = 0.1) -> MailboxReply:
        """Send a TMCL request and wait up to ``timeout`` [s] for its reply.

        Raises:
            MailboxError: no reply in time, or the controller answered an error status.
        """

    @abstractmethod
    def close(self) -> None:
        """Release the bus. Never raises."""
