"""Serve an emulated chain on a network interface through an AF_PACKET raw socket.

The socket is bound to ethertype 0x88A4 on one interface (in tests: one end of a veth pair
inside a private network namespace). Each received frame is served in place and sent back
at once; the slaves' firmware runs after the reply is out, so the reply latency is only the
datagram work. Latency per frame (receive -> send) is measured and kept in a histogram.

Needs CAP_NET_RAW. Commands for the running server (faults, power cycle) are queued with
:meth:`EthercatServer.call` and run between two frames, by the serving thread.
"""

from __future__ import annotations

import collections
import contextlib
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from youbot_hil.common.errors import BusError
from youbot_hil.common.threads import prompt_lock_handoff, set_thread_fifo
from youbot_hil.sim_backend.ethercat.chain import EmulatedChain
from youbot_hil.sim_backend.ethercat.frame import ETHERTYPE_ECAT

MAX_FRAME = 1536
IDLE = 0.002  # [s] the firmware runs at least this often without frames
_BUCKET_US = 10
_N_BUCKETS = 500


@dataclass
class LatencyStats:
    """Receive -> send time per answered frame.

    Attributes:
        count: frames measured.
        total_ns: sum [ns].
        max_ns: largest [ns].
        histogram: counts per 10 us bucket (the last bucket holds everything above 5 ms).
    """

    count: int = 0
    total_ns: int = 0
    max_ns: int = 0
    histogram: list[int] = field(default_factory=lambda: [0] * _N_BUCKETS)

    def record(self, ns: int) -> None:
        """Count one frame that took ``ns`` [ns]."""
        self.count += 1
        self.total_ns += ns
        self.max_ns = max(self.max_ns, ns)
        self.histogram[min(ns // (_BUCKET_US * 1000), _N_BUCKETS - 1)] += 1

    @property
    def mean_us(self) -> float:
        """Mean latency [us]."""
        return self.total_ns / self.count / 1000.0 if self.count else 0.0

    def percentile_us(self, q: float) -> float:
        """Upper edge of the bucket holding quantile ``q`` (0..1) [us]."""
        if not self.count:
            return 0.0
        rank, seen = q * self.count, 0
        for i, c in enumerate(self.histogram):
            seen += c
            if seen >= rank:
                return float((i + 1) * _BUCKET_US)
        return float(_N_BUCKETS * _BUCKET_US)

    def describe(self) -> str:
        """E.g. ``"latency mean 42.0 us p99 80 us max 310 us (n=1000)"``."""
        return (f"latency mean {self.mean_us:.1f} us p99 {self.percentile_us(0.99):.0f} us "
                f"max {self.max_ns / 1000:.0f} us (n={self.count})")  # fmt: skip


class EthercatServer:
    """The chain behind a raw socket on ``interface``.

    Args:
        interface: network interface name (e.g. ``veth1``).
        chain: the emulated slaves.
        clock: monotonic time source [s].
        rt_priority: SCHED_FIFO priority of the serving thread (0: leave the scheduler);
            it answers each frame within the master's receive timeout (KUKA's: 0.5 ms).
        after_service: called with the time [s] after the firmware ran (after each frame,
            and at least every IDLE when none arrives), in the serving thread: the owner's
            own periodic work (a simulated robot's world) runs there without a second
            thread to share the interpreter lock with. It must be short: the next frame
            waits for it. What it raises ends the serving, as a socket error does.

    Raises:
        BusError: the socket cannot be opened or bound (no such interface, no CAP_NET_RAW).
    """

    def __init__(
        self,
        interface: str,
        chain: EmulatedChain,
        clock: Callable[[], float] = time.monotonic,
        rt_priority: int = 0,
        after_service: Callable[[float], None] | None = None,
    ) -> None:
        self.interface = interface
        self.after_service = after_service
        self.rt_priority = rt_priority
        self.chain = chain
        self.latency = LatencyStats()
        self.firmware_ns = 0  # time spent in the slaves' firmware after the replies [ns]
        self.error: BaseException | None = None
        self._clock = clock
        self._calls: collections.deque[Callable[[], None]] = collections.deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        try:
            self._sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW,
                                       socket.htons(ETHERTYPE_ECAT))  # fmt: skip
        except OSError as exc:
            raise BusError(f"EtherCAT emulator: cannot open a raw socket ({exc}); needs "
                           "CAP_NET_RAW") from exc  # fmt: skip
        try:
            self._sock.bind((interface, ETHERTYPE_ECAT))
        except OSError as exc:
            self._sock.close()
            raise BusError(f"EtherCAT emulator: cannot bind to {interface!r}: {exc}") from exc
        self._sock.settimeout(IDLE)

    def call(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the serving thread between two frames (or now, when not serving)."""
        if self._thread is None:
            fn()
        else:
            self._calls.append(fn)

    def serve(self) -> None:
        """Serve frames until :meth:`stop` (call it from another thread or a signal)."""
        buf = bytearray(MAX_FRAME)
        view = memoryview(buf)
        sock, chain, clock = self._sock, self.chain, self._clock
        perf = time.perf_counter_ns
        hook = self.after_service
        while not self._stop.is_set():
            while self._calls:
                self._calls.popleft()()
            try:
                size = sock.recv_into(buf)
            except TimeoutError:
                now = clock()
                chain.service(now)
                if hook is not None:
                    hook(now)
                continue
            except OSError as exc:
                if self._stop.is_set():
                    return
                raise BusError(f"EtherCAT emulator on {self.interface}: {exc}") from exc
            t0 = perf()
            now = clock()
            if chain.process(buf, size, now):
                sock.send(view[:size])
                self.latency.record(perf() - t0)
            t1 = perf()
            chain.service(now)
            self.firmware_ns += perf() - t1
            if hook is not None:
                hook(now)

    def start(self) -> None:
        """Serve in a daemon thread (at ``rt_priority``; the process's other threads give
        it the interpreter lock promptly, :func:`prompt_lock_handoff`)."""
        self._stop.clear()
        prompt_lock_handoff()
        self._thread = threading.Thread(target=self._run, name=f"ecat-emu-{self.interface}",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def _run(self) -> None:
        set_thread_fifo(self.rt_priority, f"EtherCAT emulator on {self.interface}")
        try:
            self.serve()
        except BaseException as exc:  # recorded for the owner; the thread must not vanish silently
            self.error = exc

    def stop(self, timeout: float = 1.0) -> None:
        """Stop serving and close the socket. Never raises."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        with contextlib.suppress(OSError):
            self._sock.close()

    def __enter__(self) -> EthercatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
