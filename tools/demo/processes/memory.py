"""Resident memory of the process demo's children, sampled while they run (the soak).

Each sample reads ``VmRSS`` of a child from ``/proc/<pid>/status`` (Linux; elsewhere there
is nothing to read and the summary is empty). A restarted agent is a new process: its
samples start a new series and the summary describes the last one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

SAMPLE_PERIOD_S = 5.0
"""Time between two samples of every child [s]."""
SETTLE_S = 60.0
"""Growth is measured from the first sample this long after the start (start-up, the
compile cache and the first buffers are allowed to grow first) [s]."""


class _Proc(Protocol):
    @property
    def pid(self) -> int: ...


class _Child(Protocol):
    @property
    def proc(self) -> _Proc: ...


def rss_kb(pid: int) -> int | None:
    """Resident set size of ``pid`` [kB], or None (gone, or no /proc)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            parts = line.split()
            return int(parts[1]) if len(parts) >= 2 and parts[1].isdigit() else None
    return None


@dataclass
class MemoryWatch:
    """Samples every child's resident memory every ``period_s`` [s]."""

    period_s: float = SAMPLE_PERIOD_S
    series: dict[str, list[tuple[float, int]]] = field(default_factory=dict)
    """name -> [(time [s] on the caller's clock, RSS [kB])] of its current process."""
    _pids: dict[str, int] = field(default_factory=dict)
    _next: float = -1.0

    def maybe_sample(self, now: float, children: Mapping[str, _Child]) -> None:
        """Take one sample of every child if ``period_s`` has passed since the last one."""
        if now < self._next:
            return
        self._next = now + self.period_s
        for name, child in children.items():
            pid = child.proc.pid
            kb = rss_kb(pid)
            if kb is None:
                continue
            if self._pids.get(name) != pid:  # first sample, or a restarted process
                self._pids[name] = pid
                self.series[name] = []
            self.series[name].append((now, kb))

    def summary(self, t0: float | None, settle_s: float = SETTLE_S) -> dict[str, Any]:
        """Per child: samples, RSS at ``settle_s`` after ``t0`` (the first sample from then),
        at the end and at most [kB], and the growth since ``settle_s`` (end / then - 1;
        None when the run was shorter)."""
        out: dict[str, Any] = {}
        start = (t0 if t0 is not None else 0.0) + settle_s
        for name, points in self.series.items():
            if not points:
                continue
            after = [kb for t, kb in points if t >= start]
            first = after[0] if after else None
            last = points[-1][1]
            out[name] = {
                "samples": len(points),
                "rss_settled_kb": first,
                "rss_end_kb": last,
                "rss_max_kb": max(kb for _, kb in points),
                "growth_after_settle": (last / first - 1.0) if first else None,
            }
        return out
