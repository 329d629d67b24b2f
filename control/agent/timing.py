"""Timing statistics of a periodic loop on absolute deadlines: step time, jitter, misses.

A loop tick is released at its deadline ``d_k = t0 + k * period`` on the loop's clock. For
each tick :class:`LoopTimer` records:

* the step time [s]: CPU work of the tick, measured with ``time.perf_counter`` (so it is
  meaningful on a virtual clock too);
* the jitter [s]: how late the tick started after its deadline, on the loop's clock
  (always 0 in lockstep);
* a deadline miss: the tick finished (on the loop's clock) after the next release
  ``d_k + period``, or ticks were skipped because the loop fell behind (each skipped
  release counts as one miss).

``consecutive_misses`` counts misses in a row; the agent faults when it exceeds its budget.
``overruns`` counts steps whose step time (perf_counter) exceeded the period;
``cpu_overruns`` and the ``cpu_step_*`` figures use the CPU time the tick's thread really
consumed (``time.thread_time``: preemption by other processes is not counted). In lockstep the
virtual clock never lets a deadline pass, so ``misses`` is 0 by construction there and these
two are the honest figures to hold against the period.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

from youbot_hil.common.errors import ConfigError

WINDOW = 4096  # step times kept for percentiles


@dataclass(frozen=True)
class LoopStats:
    """A summary of one loop (times in seconds)."""

    name: str
    period_s: float
    ticks: int
    misses: int
    skipped: int
    overruns: int
    max_consecutive_misses: int
    step_mean_s: float
    step_p99_s: float
    step_max_s: float
    jitter_mean_s: float
    jitter_max_s: float
    cpu_overruns: int = 0
    cpu_step_mean_s: float = 0.0
    cpu_step_p99_s: float = 0.0
    cpu_step_max_s: float = 0.0

    @property
    def miss_ratio(self) -> float:
        """Misses per release (ticks run + releases skipped), in [0, 1]; 0 before any."""
        releases = self.ticks + self.skipped
        return self.misses / releases if releases else 0.0

    def as_dict(self) -> dict[str, float | int | str]:
        """JSON-ready fields, times in microseconds."""
        return {
            "name": self.name,
            "period_us": 1e6 * self.period_s,
            "ticks": self.ticks,
            "misses": self.misses,
            "skipped": self.skipped,
            "overruns": self.overruns,
            "miss_ratio": self.miss_ratio,
            "max_consecutive_misses": self.max_consecutive_misses,
            "step_mean_us": 1e6 * self.step_mean_s,
            "step_p99_us": 1e6 * self.step_p99_s,
            "step_max_us": 1e6 * self.step_max_s,
            "jitter_mean_us": 1e6 * self.jitter_mean_s,
            "jitter_max_us": 1e6 * self.jitter_max_s,
            "cpu_overruns": self.cpu_overruns,
            "cpu_step_mean_us": 1e6 * self.cpu_step_mean_s,
            "cpu_step_p99_us": 1e6 * self.cpu_step_p99_s,
            "cpu_step_max_us": 1e6 * self.cpu_step_max_s,
        }


class LoopTimer:
    """Collects the timing of one periodic loop (see the module docstring).

    Args:
        name: label for telemetry and tables.
        period_s: the loop period [s].
    """

    def __init__(self, name: str, period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ConfigError(f"loop {name!r}: period must be > 0 s, got {period_s}")
        self.name = name
        self.period_s = float(period_s)
        self.ticks = 0
        self.misses = 0
        self.skipped = 0
        self.overruns = 0
        self.consecutive_misses = 0
        self.max_consecutive_misses = 0
        self.last_step_s = 0.0
        self._steps: deque[float] = deque(maxlen=WINDOW)
        self._step_sum = 0.0
        self._step_max = 0.0
        self._jitter_sum = 0.0
        self._jitter_max = 0.0
        self._deadline = 0.0
        self._t0 = 0.0
        self._c0 = 0.0
        self._held = (0.0, 0.0)  # step and CPU time of a suspended tick's parts so far [s]
        self.cpu_overruns = 0
        self._cpu: deque[float] = deque(maxlen=WINDOW)
        self._cpu_sum = 0.0
        self._cpu_max = 0.0

    def begin(self, deadline: float, now: float) -> None:
        """A tick released at ``deadline`` [s] starts at ``now`` [s] (loop clock)."""
        self._deadline = deadline
        late = max(0.0, now - deadline)
        self._jitter_sum += late
        self._jitter_max = max(self._jitter_max, late)
        self._t0 = time.perf_counter()
        self._c0 = time.thread_time()

    def suspend(self) -> None:
        """The tick pauses (another loop's tick runs before its next part): the time so far
        is kept; :meth:`resume` continues it, :meth:`end` ends it."""
        step, cpu = self._held
        self._held = (step + time.perf_counter() - self._t0, cpu + time.thread_time() - self._c0)

    def resume(self) -> None:
        """The suspended tick continues (its step and CPU time count again)."""
        self._t0 = time.perf_counter()
        self._c0 = time.thread_time()

    def end(self, now: float) -> bool:
        """The tick ends at ``now`` [s] (loop clock); returns True when it missed. The step
        and CPU time are those of its parts (without what ran while it was suspended)."""
        held_step, held_cpu = self._held
        self._held = (0.0, 0.0)
        step = held_step + time.perf_counter() - self._t0
        cpu = held_cpu + time.thread_time() - self._c0
        self._cpu.append(cpu)
        self._cpu_sum += cpu
        self._cpu_max = max(self._cpu_max, cpu)
        self.cpu_overruns += int(cpu > self.period_s)
        self.last_step_s = step
        self.ticks += 1
        self._steps.append(step)
        self._step_sum += step
        self._step_max = max(self._step_max, step)
        self.overruns += int(step > self.period_s)
        missed = now > self._deadline + self.period_s
        self._count(missed)
        return missed

    def skip(self, releases: int) -> None:
        """``releases`` deadlines passed without a tick (the loop fell behind)."""
        if releases > 0:
            self.skipped += releases
            self._miss(releases)

    def _count(self, missed: bool) -> None:
        if missed:
            self._miss(1)
        else:
            self.consecutive_misses = 0

    def _miss(self, n: int) -> None:
        self.misses += n
        self.consecutive_misses += n
        self.max_consecutive_misses = max(self.max_consecutive_misses, self.consecutive_misses)

    def stats(self) -> LoopStats:
        """The summary so far."""
        n = max(self.ticks, 1)
        return LoopStats(
            self.name,
            self.period_s,
            self.ticks,
            self.misses,
            self.skipped,
            self.overruns,
            self.max_consecutive_misses,
            self._step_sum / n,
            _p99(self._steps),
            self._step_max,
            self._jitter_sum / n,
            self._jitter_max,
            self.cpu_overruns,
            self._cpu_sum / n,
            _p99(self._cpu),
            self._cpu_max,
        )


def _p99(values: deque[float]) -> float:
    steps = sorted(values)
    return steps[min(len(steps) - 1, int(0.99 * len(steps)))] if steps else 0.0
