"""Clocks: every loop takes one, so the same code runs on the wall clock or in lockstep.

Times are seconds [s] on a monotonic time base whose origin is arbitrary.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic time source that loops sleep on with absolute deadlines."""

    def now(self) -> float:
        """Current time [s]."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Block until ``now() >= deadline`` [s]; return at once if it has passed."""
        ...


class WallClock:
    """The machine's monotonic clock (``time.monotonic``), for real hardware."""

    def now(self) -> float:
        """Current monotonic time [s]."""
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        """Sleep until the absolute ``deadline`` [s]."""
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)


class VirtualClock:
    """A clock that only moves when told: lockstep simulation, deterministic runs.

    ``sleep_until`` jumps straight to the deadline, so a single-threaded scheduler
    runs as fast as the CPU allows.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        """Current virtual time [s]."""
        return self._now

    def advance(self, dt: float) -> None:
        """Move time forward by ``dt`` [s] (negative steps are ignored)."""
        if dt > 0:
            self._now += dt

    def sleep_until(self, deadline: float) -> None:
        """Jump to ``deadline`` [s] if it lies ahead."""
        self._now = max(self._now, deadline)


class OffsetClock:
    """Another computer's monotonic clock, seen from ``base``: ``offset + rate * base.now()``.

    For tests of the link between hosts whose clocks count from different boots (``offset``
    [s], any amount) and run at slightly different rates (``rate``, e.g. 1 + 100e-6).
    """

    def __init__(self, base: Clock, offset: float = 0.0, rate: float = 1.0) -> None:
        if not rate > 0:
            raise ValueError(f"clock rate must be > 0, got {rate}")
        self._base = base
        self.offset = float(offset)
        self.rate = float(rate)

    def now(self) -> float:
        """This clock's time [s]."""
        return self.offset + self.rate * self._base.now()

    def sleep_until(self, deadline: float) -> None:
        """Sleep (on the base clock) until this clock reads ``deadline`` [s]."""
        self._base.sleep_until((deadline - self.offset) / self.rate)
