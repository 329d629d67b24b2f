"""Datagram transports for agent/coordinator packets: real UDP and an in-memory loopback.

Both move the same signed bytes (youbot_hil.control.link.wire); neither looks inside. One small
interface: ``send(data, addr)`` and ``recv() -> [(data, addr), ...]`` (non-blocking: whatever has
arrived). ``send`` never raises on a network error (a control tick must not die of ICMP
"port unreachable"); failures are counted in :class:`TransportStats`.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from youbot_hil.common.errors import ConfigError

log = logging.getLogger(__name__)

Address = tuple[str, int]
MAX_DATAGRAM = 65535
DEFAULT_BATCH = 256
#: Receive buffer asked for with SO_RCVBUF [bytes] (docs/link-protocol.md, "Floods"): one
#: base tick (20 ms) of 30,000 junk datagrams/s is 600 datagrams, ~0.6 MB of kernel
#: memory at ~1 KB of accounting each; 4 MiB holds several ticks. Linux grants at most
#: net.core.rmem_max (set it to >= 4194304 on the hosts); ``rcvbuf_bytes`` reports it.
RECV_BUFFER_BYTES = 4 * 1024 * 1024
#: Most datagrams one UDP drain takes (a bound; the socket is normally emptied first).
MAX_DRAIN = 100_000
#: Most CPU time one UDP drain spends receiving [s]; the rest waits for the next tick.
DRAIN_BUDGET_S = 0.004


@dataclass
class TransportStats:
    """Counters of one transport end."""

    sent: int = 0
    received: int = 0
    send_errors: int = 0
    recv_errors: int = 0
    undeliverable: int = 0  # loopback: no endpoint at the destination address
    overflow: int = 0  # loopback: the destination queue was full
    drains: int = 0  # recv() calls
    drain_max: int = 0  # most datagrams one recv() took
    budget_cuts: int = 0  # recv() calls stopped by the time budget (socket not empty)
    rcvbuf_bytes: int = 0  # SO_RCVBUF the kernel granted (UDP)


class Transport(Protocol):
    """A datagram end: the address it is bound to, send, non-blocking receive."""

    @property
    def address(self) -> Address:
        """The local (host, port) this end receives on."""
        ...

    stats: TransportStats

    def send(self, data: bytes, addr: Address) -> None:
        """Send one datagram to ``addr``; errors are counted, not raised."""
        ...

    def recv(self) -> list[tuple[bytes, Address]]:
        """Every datagram that has arrived (up to a batch), oldest first; never blocks."""
        ...

    def close(self) -> None:
        """Release the end."""
        ...


def parse_address(text: str, default_host: str = "127.0.0.1") -> Address:
    """``"host:port"`` or ``"port"`` -> (host, port); ConfigError when malformed."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else default_host
    try:
        number = int(port)
    except ValueError as exc:
        raise ConfigError(f"address {text!r}: port is not a number") from exc
    if not 0 <= number <= 0xFFFF or not host:
        raise ConfigError(f"address {text!r}: need host:port with port 0..65535")
    return host, number


class UdpTransport:
    """A non-blocking UDP socket bound to ``bind`` (default 127.0.0.1, ephemeral port).

    Args:
        bind: local (host, port).
        max_batch: most datagrams one :meth:`recv` returns.
        rcvbuf_bytes: SO_RCVBUF asked for [bytes] (the kernel may grant less).
        budget_s: most time one :meth:`recv` spends [s].
    """

    def __init__(
        self,
        bind: Address = ("127.0.0.1", 0),
        max_batch: int = MAX_DRAIN,
        rcvbuf_bytes: int = RECV_BUFFER_BYTES,
        budget_s: float = DRAIN_BUDGET_S,
    ) -> None:
        family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            self._sock.bind(bind)
        except OSError as exc:
            self._sock.close()
            raise ConfigError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror}") from exc
        self._sock.setblocking(False)
        self._max_batch = max_batch
        self._budget_s = budget_s
        self.stats = TransportStats()
        # Linux reports twice the value it books (its own overhead included)
        self.stats.rcvbuf_bytes = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if self.stats.rcvbuf_bytes < rcvbuf_bytes:
            log.warning("UDP %s: receive buffer %d bytes, asked %d (raise net.core.rmem_max)",
                        bind, self.stats.rcvbuf_bytes, rcvbuf_bytes)  # fmt: skip

    @property
    def address(self) -> Address:
        """The bound (host, port)."""
        name = self._sock.getsockname()
        return str(name[0]), int(name[1])

    def send(self, data: bytes, addr: Address) -> None:
        """Send one datagram; OSError counted in ``stats.send_errors``."""
        try:
            self._sock.sendto(data, addr)
            self.stats.sent += 1
        except OSError as exc:
            self.stats.send_errors += 1
            log.debug("send to %s failed: %s", addr, exc)

    def recv(self) -> list[tuple[bytes, Address]]:
        """Drain the socket: until it is empty, ``max_batch`` datagrams or the time budget."""
        out: list[tuple[bytes, Address]] = []
        end = time.thread_time() + self._budget_s  # CPU time: preemption is not spent
        while len(out) < self._max_batch:
            if len(out) % 64 == 63 and time.thread_time() >= end:
                self.stats.budget_cuts += 1
                break
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP "port unreachable" of an earlier send
                self.stats.send_errors += 1
                continue
            except OSError as exc:
                self.stats.recv_errors += 1
                log.debug("recv failed: %s", exc)
                break
            out.append((data, (str(addr[0]), int(addr[1]))))
        self.stats.received += len(out)
        self.stats.drains += 1
        self.stats.drain_max = max(self.stats.drain_max, len(out))
        return out

    def wait(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` [s] for a datagram; True when one is ready."""
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        return bool(ready)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class LoopbackNetwork:
    """An in-memory datagram network for lockstep runs: delivery in send order, no loss.

    Args:
        queue_limit: datagrams an endpoint holds before further ones are dropped (counted).
    """

    def __init__(self, queue_limit: int = 1024) -> None:
        self._queues: dict[Address, deque[tuple[bytes, Address]]] = {}
        self._ends: dict[Address, LoopbackTransport] = {}
        self._queue_limit = queue_limit

    def endpoint(self, addr: Address) -> LoopbackTransport:
        """A new end at ``addr``; ConfigError when the address is taken."""
        if addr in self._queues:
            raise ConfigError(f"loopback address {addr} already in use")
        self._queues[addr] = deque()
        end = LoopbackTransport(self, addr)
        self._ends[addr] = end
        return end

    def deliver(self, data: bytes, src: Address, dst: Address) -> None:
        """Queue ``data`` for ``dst`` (used by the ends)."""
        queue = self._queues.get(dst)
        sender = self._ends[src]
        if queue is None:
            sender.stats.undeliverable += 1
        elif len(queue) >= self._queue_limit:
            sender.stats.overflow += 1
        else:
            queue.append((bytes(data), src))
            sender.stats.sent += 1

    def take(self, addr: Address, limit: int) -> list[tuple[bytes, Address]]:
        """Remove and return up to ``limit`` datagrams queued for ``addr``."""
        queue = self._queues.get(addr)
        if queue is None:
            return []
        return [queue.popleft() for _ in range(min(limit, len(queue)))]

    def release(self, addr: Address) -> None:
        """Forget the end at ``addr``; datagrams to it become undeliverable."""
        self._queues.pop(addr, None)


class LoopbackTransport:
    """One end of a :class:`LoopbackNetwork`."""

    def __init__(self, network: LoopbackNetwork, addr: Address) -> None:
        self._network = network
        self._addr = addr
        self.stats = TransportStats()

    @property
    def address(self) -> Address:
        """This end's address."""
        return self._addr

    def send(self, data: bytes, addr: Address) -> None:
        """Queue one datagram for ``addr``."""
        self._network.deliver(data, self._addr, addr)

    def recv(self) -> list[tuple[bytes, Address]]:
        """Everything queued for this end (up to a batch)."""
        out = self._network.take(self._addr, DEFAULT_BATCH)
        self.stats.received += len(out)
        return out

    def close(self) -> None:
        """Leave the network."""
        self._network.release(self._addr)
