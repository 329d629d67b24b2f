"""Statistics of the cyclic EtherCAT exchange: period, jitter, working-counter failures."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass
class CycleStats:
    """Counters and timing of the cyclic exchange since the transport opened.

    Attributes:
        nominal_period: the cycle period asked for [s].
        cycles: process-data exchanges done.
        wkc_failures: cycles whose working counter was below the expected one (or no frame).
        no_frame: cycles where no frame came back at all.
        consecutive_failures: failed cycles in a row right now.
        max_consecutive_failures: the longest such run.
        connection_losses: times the link was declared lost.
        recoveries: times it came back (every slave OP, full working counter).
        recovery_attempts: state-check/recovery passes run while lost.
        overruns: cycles that started more than one period late (deadline skipped).
        last_wkc, expected_wkc: the last working counter and the one expected.
        period_mean, period_min, period_max: measured start-to-start period [s].
        jitter_max: largest |period - nominal| [s].
        jitter_rms: RMS of (period - nominal) [s].
    """

    nominal_period: float = 0.001
    cycles: int = 0
    wkc_failures: int = 0
    no_frame: int = 0
    consecutive_failures: int = 0
    max_consecutive_failures: int = 0
    connection_losses: int = 0
    recoveries: int = 0
    recovery_attempts: int = 0
    overruns: int = 0
    last_wkc: int = 0
    expected_wkc: int = 0
    period_mean: float = math.nan
    period_min: float = math.nan
    period_max: float = math.nan
    jitter_max: float = math.nan
    jitter_rms: float = math.nan
    _n: int = 0
    _sum: float = 0.0
    _sum_dev2: float = 0.0
    _last_start: float | None = None

    def record_start(self, t: float) -> None:
        """Note the start time [s] of a cycle (monotonic clock)."""
        if self._last_start is not None:
            self._period(t - self._last_start)
        self._last_start = t

    def restart_timing(self) -> None:
        """Forget the last start (after a deliberate pause such as a recovery pass)."""
        self._last_start = None

    def _period(self, period: float) -> None:
        dev = period - self.nominal_period
        self._n += 1
        self._sum += period
        self._sum_dev2 += dev * dev
        self.period_mean = self._sum / self._n
        self.period_min = period if self._n == 1 else min(self.period_min, period)
        self.period_max = period if self._n == 1 else max(self.period_max, period)
        self.jitter_max = abs(dev) if self._n == 1 else max(self.jitter_max, abs(dev))
        self.jitter_rms = math.sqrt(self._sum_dev2 / self._n)

    def record_wkc(self, wkc: int, expected: int, no_frame: bool) -> bool:
        """Count one exchange; True when its working counter was complete."""
        self.cycles += 1
        self.last_wkc, self.expected_wkc = wkc, expected
        ok = not no_frame and wkc >= expected
        if ok:
            self.consecutive_failures = 0
            return True
        self.wkc_failures += 1
        self.no_frame += int(no_frame)
        self.consecutive_failures += 1
        self.max_consecutive_failures = max(
            self.max_consecutive_failures, self.consecutive_failures
        )
        return False

    def as_dict(self) -> dict[str, float]:
        """The public figures by name (periods in seconds)."""
        return {
            f.name: float(getattr(self, f.name)) for f in fields(self) if not f.name.startswith("_")
        }
