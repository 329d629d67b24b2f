"""The agent's end of the coordinator link: signed reports out, verified commands in.

Every datagram from the transport goes through this agent's
:class:`~youbot_hil.control.link.session.Session`: forged, misdirected, forbidden, unproven
(handshake), stale, old-session, replayed, reordered, truncated, oversized and malformed packets
are dropped and counted (``stats``), never acted on. The agent's key file holds one peer, the
coordinator, so only it can be heard, and only its commands count. Accepted commands arrive in
counter order (the session refuses older ones), so the last accepted one is the newest.
"""

from __future__ import annotations

from dataclasses import dataclass

from youbot_hil.common.clock import Clock
from youbot_hil.control.link.keys import NodeKeys
from youbot_hil.control.link.session import DEFAULT_FRESHNESS_S, Session
from youbot_hil.control.link.udp import Address, Transport
from youbot_hil.control.link.wire import (
    AgentReport,
    CoordinatorCommand,
    Heartbeat,
    PacketError,
    Register,
    WireStats,
)


@dataclass
class LinkCounters:
    """Send/receive counters of the link (besides the verifier's drop counters)."""

    sent: int = 0
    commands: int = 0
    unexpected: int = 0
    send_refused: int = 0


class CoordinatorLink:
    """Signed agent <-> coordinator messaging over any datagram transport.

    Args:
        transport: UDP (``youbot_hil.control.link.udp.UdpTransport``) or in-memory loopback.
        keys: this agent's key file (its id and its pair key with the coordinator).
        coordinator: the coordinator's address.
        clock: this agent's own clock (watchdog ages and the freshness window).
        key_id: which key of the pair signs (None: the file's first).
        freshness_window_s: the largest accepted age of a command, on this clock [s].
        session_id: fixed session id (tests); default random.
    """

    def __init__(
        self,
        transport: Transport,
        keys: NodeKeys,
        coordinator: Address,
        clock: Clock,
        key_id: int | None = None,
        freshness_window_s: float = DEFAULT_FRESHNESS_S,
        session_id: int | None = None,
    ) -> None:
        self.transport = transport
        self.coordinator = coordinator
        self.coordinator_id = keys.coordinator.node_id
        self.agent_id = keys.node_id
        self.clock = clock
        self.session = Session(keys, clock, freshness_window_s, key_id, session_id)
        self.counters = LinkCounters()
        self.latest: CoordinatorCommand | None = None
        self.last_heard_s: float | None = None

    @property
    def stats(self) -> WireStats:
        """Drops per reason and accepted packets (receive side)."""
        return self.session.stats

    def _send(self, msg: Register | AgentReport | Heartbeat) -> None:
        data = self.session.seal(msg, self.coordinator_id)
        self.transport.send(data, self.coordinator)
        self.counters.sent += 1

    def register(self, name: str, base_rate_hz: float) -> None:
        """Announce this agent."""
        self._send(Register(name, base_rate_hz))

    def report(self, report: AgentReport) -> None:
        """Send one slow-tick report."""
        self._send(report)

    def poll(self, now: float) -> CoordinatorCommand | None:
        """Take in every verified datagram; returns the newest command accepted now, or
        None. ``now`` [s] stamps ``last_heard_s``."""
        fresh: CoordinatorCommand | None = None
        for data, _addr in self.transport.recv():
            try:
                packet = self.session.open(data)
            except PacketError:
                continue
            msg = packet.message
            if not isinstance(msg, CoordinatorCommand):
                self.counters.unexpected += 1  # a coordinator heartbeat: not a command
                continue
            self.counters.commands += 1
            self.latest, self.last_heard_s = msg, now
            fresh = msg
        return fresh

    def command_age(self, now: float) -> float | None:
        """Time since the last accepted command [s], None before the first."""
        return None if self.last_heard_s is None else now - self.last_heard_s

    def close(self) -> None:
        """Close the transport."""
        self.transport.close()
