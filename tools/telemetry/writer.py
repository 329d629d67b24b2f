"""Writes telemetry records into one Rerun RecordingStream (consumer thread only).

Series are buffered per entity path and sent as columns (``send_columns``) every
``batch_rows`` samples and on :meth:`RerunWriter.flush`: one Rerun call per batch instead of
one per sample. 3D shapes and text are logged at once on the ``sim_time`` timeline.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import rerun as rr

from tools.telemetry import paths
from tools.telemetry.geometry import RobotDrawer
from tools.telemetry.records import Goal, ObjectPose, ObstacleSet, RobotState, TextEvent

PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
)
OBJECT_COLOR = (230, 200, 40)
OBSTACLE_COLOR = (200, 60, 60)
GOAL_COLOR = (40, 200, 90)


class _Column:
    __slots__ = ("times", "values", "width")

    def __init__(self, width: int) -> None:
        self.width = width
        self.times: list[float] = []
        self.values: list[tuple[float, ...]] = []


class RerunWriter:
    """Logs records into ``rec``; ``on_new_agent`` is told each new agent name (blueprint).

    Args:
        rec: the sink's own recording stream (already connected to its outputs).
        batch_rows: samples buffered per series before a ``send_columns``.
        on_new_agent: called with the agent list when an agent appears for the first time.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        batch_rows: int = 512,
        on_new_agent: Callable[[tuple[str, ...]], None] | None = None,
    ) -> None:
        self.rec = rec
        self.batch_rows = max(1, batch_rows)
        self._columns: dict[str, _Column] = {}
        self._agents: list[str] = []
        self._on_new_agent = on_new_agent
        self._drawer: RobotDrawer | None = None
        rec.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # --- series --------------------------------------------------------------------------
    def series(
        self, path: str, t: float, values: tuple[float, ...], labels: tuple[str, ...]
    ) -> None:
        """Buffer one sample of the series at ``path`` (names logged once, statically)."""
        col = self._columns.get(path)
        if col is None or col.width != len(values):
            if col is not None:
                self._send(path, col)
            col = self._columns[path] = _Column(len(values))
            self.rec.log(path, rr.SeriesLines(names=list(labels)), static=True)
        col.times.append(t)
        col.values.append(values)
        if len(col.times) >= self.batch_rows:
            self._send(path, col)

    def _send(self, path: str, col: _Column) -> None:
        if not col.times:
            return
        times = np.array(col.times, dtype=float)
        vals = np.array(col.values, dtype=float).reshape(len(col.times), col.width)
        col.times, col.values = [], []
        self.rec.send_columns(
            path,
            indexes=[rr.TimeColumn(paths.TIMELINE, duration=times)],
            columns=rr.Scalars.columns(scalars=vals).partition([col.width] * len(times)),
        )

    def flush(self) -> None:
        """Send every buffered series sample."""
        for path, col in self._columns.items():
            self._send(path, col)

    # --- agents ----------------------------------------------------------------------------
    def agent(self, name: str) -> int:
        """Index of agent ``name`` (its colour); tells ``on_new_agent`` about new ones."""
        if name not in self._agents:
            self._agents.append(name)
            if self._on_new_agent is not None:
                self._on_new_agent(tuple(self._agents))
        return self._agents.index(name)

    # --- 3D --------------------------------------------------------------------------------
    def robot(self, s: RobotState) -> None:
        """Draw one robot: base box, link capsules, joint points, gripper boxes."""
        if self._drawer is None:
            self._drawer = RobotDrawer()
        shape = self._drawer.shape(s.base_pose, s.q_arm, s.gripper_spacing)
        color = PALETTE[self.agent(s.agent) % len(PALETTE)]
        self.rec.set_time(paths.TIMELINE, duration=s.t)
        b, lk, g = shape.base, shape.links, shape.gripper
        self.rec.log(
            paths.robot_path(s.agent, "base"),
            rr.Boxes3D(
                centers=b.centers,
                half_sizes=b.half_sizes,
                quaternions=b.quaternions,
                colors=[color],
                fill_mode="solid",
                labels=[s.agent],
            ),
        )
        self.rec.log(
            paths.robot_path(s.agent, "links"),
            rr.Capsules3D(
                lengths=lk.lengths,
                radii=lk.radii,
                translations=lk.translations,
                quaternions=lk.quaternions,
                colors=[(255, 140, 0)],
            ),
        )
        self.rec.log(paths.robot_path(s.agent, "joints"), rr.Points3D(shape.joints, radii=0.02))
        self.rec.log(
            paths.robot_path(s.agent, "gripper"),
            rr.Boxes3D(
                centers=g.centers,
                half_sizes=g.half_sizes,
                quaternions=g.quaternions,
                colors=[(90, 90, 90)],
                fill_mode="solid",
            ),
        )

    def object_pose(self, o: ObjectPose) -> None:
        """Draw the object box."""
        self.rec.set_time(paths.TIMELINE, duration=o.t)
        self.rec.log(
            paths.OBJECT,
            rr.Boxes3D(
                centers=[o.position],
                half_sizes=[o.half_sizes],
                quaternions=[o.quaternion_xyzw],
                colors=[OBJECT_COLOR],
                fill_mode="solid",
            ),
        )

    def obstacles(self, o: ObstacleSet) -> None:
        """Draw the obstacles (static): spheres; hemispheres are spheres centred on the floor."""
        self.rec.log(
            paths.OBSTACLES,
            rr.Ellipsoids3D(
                centers=[ob.center for ob in o.obstacles],
                radii=[ob.radius for ob in o.obstacles],
                colors=[OBSTACLE_COLOR],
                fill_mode="solid",
                labels=["hemisphere" if ob.hemisphere else "sphere" for ob in o.obstacles],
            ),
            static=True,
        )

    def goal(self, g: Goal) -> None:
        """Draw the goal point (static when ``g.t`` is None)."""
        if g.t is not None:
            self.rec.set_time(paths.TIMELINE, duration=g.t)
        archetype = rr.Points3D([g.position], radii=0.04, colors=[GOAL_COLOR], labels=["goal"])
        self.rec.log(paths.GOAL, archetype, static=g.t is None)

    def text(self, e: TextEvent) -> None:
        """Log a text event."""
        self.rec.set_time(paths.TIMELINE, duration=e.t)
        self.rec.log(paths.EVENTS, rr.TextLog(e.message, level=e.level))
