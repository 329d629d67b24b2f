"""The agent's end of the coordinator link: signed reports out, verified commands in.

Every datagram from the transport goes through a :class:`~youbot_hil.control.link.wire.Verifier`:
forged, replayed, reordered, truncated, oversized and malformed packets are dropped and counted
(``stats``), never acted on. Only a :class:`~youbot_hil.control.link.wire.CoordinatorCommand` from
the configured coordinator id is taken; anything else that authenticates is counted as
``unexpected``. The newest command (by its signed timestamp) wins.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from youbot_hil.common.clock import Clock
from youbot_hil.control.link.keys import Key
from youbot_hil.control.link.udp import Address, Transport
from youbot_hil.control.link.wire import (
    AgentReport,
    CoordinatorCommand,
    Heartbeat,
    PacketError,
    Register,
    Signer,
    Verifier,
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
        key: this agent's signing key; ``keys`` the accepted keys (default ``{key}``).
        agent_id: the sender id of this agent's packets.
        coordinator: the coordinator's address.
        clock: the shared time base (timestamps and replay windows).
        coordinator_id: the sender id the commands must carry.
        replay_window_s / future_window_s: the Verifier's timestamp windows [s].
    """

    def __init__(
        self,
        transport: Transport,
        key: Key,
        agent_id: int,
        coordinator: Address,
        clock: Clock,
        keys: Mapping[int, Key] | None = None,
        coordinator_id: int = 0,
        replay_window_s: float = 1.0,
        future_window_s: float = 0.5,
    ) -> None:
        self.transport = transport
        self.coordinator = coordinator
        self.coordinator_id = coordinator_id
        self.clock = clock
        self._signer = Signer(key, agent_id, clock)
        accepted = keys if keys is not None else {key.key_id: key}
        self._verifier = Verifier(accepted, clock, replay_window_s, future_window_s)
        self.counters = LinkCounters()
        self.latest: CoordinatorCommand | None = None
        self.latest_stamp_s = float("-inf")
        self.last_heard_s: float | None = None

    @property
    def stats(self) -> WireStats:
        """Drops per reason and accepted packets (receive side)."""
        return self._verifier.stats

    def _send(self, msg: Register | AgentReport | Heartbeat) -> None:
        data = self._signer.sign(msg)
        self.transport.send(data, self.coordinator)
        self.counters.sent += 1

    def register(self, name: str, base_rate_hz: float) -> None:
        """Announce this agent."""
        self._send(Register(name, base_rate_hz))

    def report(self, report: AgentReport) -> None:
        """Send one slow-tick report."""
        self._send(report)

    def poll(self, now: float) -> CoordinatorCommand | None:
        """Take in every verified datagram; returns a command newer than the last one
        returned, or None. ``now`` [s] stamps ``last_heard_s``."""
        fresh: CoordinatorCommand | None = None
        for data, _addr in self.transport.recv():
            try:
                packet = self._verifier.check(data)
            except PacketError:
                continue
            msg = packet.message
            if packet.sender_id != self.coordinator_id or not isinstance(msg, CoordinatorCommand):
                self.counters.unexpected += 1
                continue
            stamp = packet.header.timestamp_us / 1e6
            if stamp < self.latest_stamp_s:
                continue
            self.counters.commands += 1
            self.latest, self.latest_stamp_s, self.last_heard_s = msg, stamp, now
            fresh = msg
        return fresh

    def command_age(self, now: float) -> float | None:
        """Time since the last accepted command [s], None before the first."""
        return None if self.last_heard_s is None else now - self.last_heard_s

    def close(self) -> None:
        """Close the transport."""
        self.transport.close()
