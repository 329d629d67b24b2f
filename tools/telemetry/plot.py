"""The Fig. 7 panels as a PNG (matplotlib's Agg canvas, no pyplot: thread-safe, no display),
from the sink's in-memory series."""

from __future__ import annotations

import math
from pathlib import Path

from youbot_hil.tools.telemetry import paths
from youbot_hil.tools.telemetry.series import SeriesStore

COLUMNS = 3


def agents_in(store: SeriesStore) -> tuple[str, ...]:
    """Agents that have a non-cooperative velocity series, in first-seen order."""
    prefix = paths.NONCOOP_VELOCITY + "/"
    return tuple(p[len(prefix) :] for p in store.series if p.startswith(prefix))


def write_plot(store: SeriesStore, path: Path, title: str = "youbot-hil telemetry") -> Path:
    """Write the panels of :func:`youbot_hil.tools.telemetry.paths.panels` to ``path`` (PNG).

    Panels without data are drawn empty with "no data", so the layout is always the same
    for a given set of agents. Returns ``path``.
    """
    from matplotlib.figure import Figure  # no pyplot: Agg canvas, no global backend change

    panels = paths.panels(agents_in(store))
    rows = math.ceil(len(panels) / COLUMNS)
    fig = Figure(figsize=(5.0 * COLUMNS, 2.8 * rows), dpi=100, layout="constrained")
    axes = fig.subplots(rows, COLUMNS, squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= len(panels):
            ax.set_visible(False)
            continue
        panel = panels[i]
        drawn = 0
        for name in store.paths():
            if not panel.matches(name):
                continue
            times, values = store.series[name].arrays()
            suffix = name[len(panel.prefix) + 1 :] if name != panel.prefix else ""
            for k, label in enumerate(store.series[name].labels):
                ax.plot(times, values[:, k], linewidth=1.0, label=_label(suffix, label))
                drawn += 1
        ax.set_title(panel.title, fontsize=10)
        ax.set_xlabel(f"{paths.TIMELINE} [s]", fontsize=8)
        ax.set_ylabel(panel.unit, fontsize=8)
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(fontsize=7, loc="best")
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def _label(suffix: str, label: str) -> str:
    if not suffix:
        return label
    return suffix if label in ("", "value", suffix.rsplit("/", 1)[-1]) else f"{suffix} {label}"
