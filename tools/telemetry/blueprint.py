"""The Rerun blueprint the viewer opens on: the seed's Fig. 7 panels next to the 3D scene."""

from __future__ import annotations

import rerun.blueprint as rrb

from youbot_hil.tools.telemetry import paths


def build_blueprint(agents: tuple[str, ...]) -> rrb.Blueprint:
    """3D view of the world (robots, object, obstacles, goal) and the event log on the left,
    a grid of time-series panels on the right (one non-cooperative panel per agent)."""
    series = [rrb.TimeSeriesView(origin="/" + p.prefix, name=p.title) for p in paths.panels(agents)]
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="/" + paths.WORLD, name="3D: robots, object, obstacle"),
        rrb.TextLogView(origin="/" + paths.EVENTS, name="events"),
        row_shares=[3, 1],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Grid(*series, grid_columns=3), column_shares=[2, 3]),
        rrb.TimePanel(timeline=paths.TIMELINE),
        collapse_panels=True,
    )
