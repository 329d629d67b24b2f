"""Bounded in-memory time series for the PNG plot: at most N samples per series.

When a series fills up, every other sample is discarded and from then on only every
``stride``-th new sample is kept (the stride doubles each time): memory stays bounded and
the kept samples stay evenly spread over the whole run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.levels import FloatArray


@dataclass
class Series:
    """One decimated series (one entity path, ``width`` components).

    Attributes:
        labels: component names, one per column.
        times: kept sample times [s].
        values: kept samples, one tuple of ``width`` floats each.
        stride: keep one new sample out of ``stride``.
        seen: samples offered so far (sample n is kept iff n % stride == 0).
    """

    labels: tuple[str, ...]
    times: list[float] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)
    stride: int = 1
    seen: int = 0

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        """(times (n,), values (n, width)) as arrays."""
        width = len(self.labels)
        vals = np.array(self.values, dtype=float).reshape(len(self.values), width)
        return np.array(self.times, dtype=float), vals


class SeriesStore:
    """Decimating store of every series the sink has seen (consumer thread only).

    Args:
        max_samples: the most samples kept per series (>= 2).
    """

    def __init__(self, max_samples: int = 4000) -> None:
        if max_samples < 2:
            raise ConfigError(f"max_samples must be >= 2, got {max_samples}")
        self.max_samples = max_samples
        self.series: dict[str, Series] = {}

    def add(self, path: str, t: float, values: tuple[float, ...], labels: tuple[str, ...]) -> None:
        """Offer one sample; a change of width restarts the series with the new labels."""
        s = self.series.get(path)
        if s is None or len(s.labels) != len(values):
            s = self.series[path] = Series(labels)
        n = s.seen
        s.seen += 1
        if n % s.stride:
            return
        s.times.append(t)
        s.values.append(values)
        if len(s.times) >= self.max_samples:
            del s.times[1::2], s.values[1::2]
            s.stride *= 2  # kept samples are exactly those with index % stride == 0

    def paths(self) -> list[str]:
        """All series paths, sorted."""
        return sorted(self.series)
