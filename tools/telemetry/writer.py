"""Writes telemetry records into one Rerun RecordingStream (consumer thread only).

Series and moving shapes are buffered per entity path and sent as columns
(``send_columns``) every ``batch_rows`` samples and on :meth:`RerunWriter.flush`: one Rerun
call per batch instead of one per sample. The constant parts of a shape (sizes, radii,
colours) are logged once, statically. Text and static scene items are logged at once.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from youbot_hil.control.model.levels import FloatArray
from youbot_hil.tools.telemetry import paths
from youbot_hil.tools.telemetry.geometry import RobotDrawer, RobotShape
from youbot_hil.tools.telemetry.records import Goal, ObjectPose, ObstacleSet, RobotState, TextEvent

PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
)
OBJECT_COLOR = (230, 200, 40)
LINK_COLOR = (255, 140, 0)
GRIPPER_COLOR = (90, 90, 90)
OBSTACLE_COLOR = (200, 60, 60)
GOAL_COLOR = (40, 200, 90)


class _Column:
    __slots__ = ("times", "values", "width")

    def __init__(self, width: int) -> None:
        self.width = width
        self.times: list[float] = []
        self.values: list[tuple[float, ...]] = []


class _Shapes:
    """Buffered samples of one shape entity: ``instances`` shapes per sample, each field an
    array of ``instances`` rows per sample, sent with ``send_columns``."""

    __slots__ = ("archetype", "fields", "instances", "times")

    def __init__(self, archetype: Any, instances: int) -> None:
        self.archetype = archetype
        self.instances = instances
        self.times: list[float] = []
        self.fields: dict[str, list[FloatArray]] = {}

    def add(self, t: float, **fields: FloatArray) -> None:
        self.times.append(t)
        for name, value in fields.items():
            self.fields.setdefault(name, []).append(value)

    def send(self, rec: rr.RecordingStream, path: str) -> None:
        if not self.times:
            return
        n = len(self.times)
        columns = self.archetype.columns(
            **{k: np.concatenate(v) for k, v in self.fields.items()}
        ).partition([self.instances] * n)
        times = np.array(self.times, dtype=float)
        self.times, self.fields = [], {}
        rec.send_columns(
            path, indexes=[rr.TimeColumn(paths.TIMELINE, duration=times)], columns=columns
        )


class RerunWriter:
    """Logs records into ``rec``.

    Args:
        rec: the sink's own recording stream (already connected to its outputs).
        batch_rows: samples buffered per series before a ``send_columns`` (shapes: 1/8).
    """

    def __init__(self, rec: rr.RecordingStream, batch_rows: int = 512) -> None:
        self.rec = rec
        self.batch_rows = max(1, batch_rows)
        self.shape_rows = max(1, batch_rows // 8)
        self._columns: dict[str, _Column] = {}
        self._shape_buffers: dict[str, _Shapes] = {}
        self._agents: list[str] = []
        self._object_static = False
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
        """Send every buffered sample (series and shapes)."""
        for path, col in self._columns.items():
            self._send(path, col)
        for path, buf in self._shape_buffers.items():
            buf.send(self.rec, path)

    # --- 3D --------------------------------------------------------------------------------
    def _shapes(self, path: str, archetype: Any, instances: int) -> _Shapes:
        buf = self._shape_buffers.get(path)
        if buf is None or buf.instances != instances:
            if buf is not None:
                buf.send(self.rec, path)
            buf = self._shape_buffers[path] = _Shapes(archetype, instances)
        return buf

    def _shape_added(self, path: str, buf: _Shapes) -> None:
        if len(buf.times) >= self.shape_rows:
            buf.send(self.rec, path)

    def robot(self, s: RobotState) -> None:
        """Draw one robot: base box, link capsules, joint points, gripper boxes.

        Constant parts (sizes, radii, colours) are logged once, statically; each sample
        adds only poses, sent in batches."""
        if self._drawer is None:
            self._drawer = RobotDrawer()
        shape = self._drawer.shape(s.base_pose, s.q_arm, s.gripper_spacing)
        if s.agent not in self._agents:
            self._robot_static(s.agent, shape)
        b, lk, g = shape.base, shape.links, shape.gripper
        parts: tuple[tuple[str, Any, int, dict[str, FloatArray]], ...] = (
            ("base", rr.Boxes3D, 1, {"centers": b.centers, "quaternions": b.quaternions}),
            (
                "links",
                rr.Capsules3D,
                len(lk.lengths),
                {"translations": lk.translations, "quaternions": lk.quaternions},
            ),
            ("joints", rr.Points3D, len(shape.joints), {"positions": shape.joints}),
            ("gripper", rr.Boxes3D, 3, {"centers": g.centers, "quaternions": g.quaternions}),
        )
        for part, archetype, count, fields in parts:
            path = paths.robot_path(s.agent, part)
            buf = self._shapes(path, archetype, count)
            buf.add(s.t, **fields)
            self._shape_added(path, buf)

    def _robot_static(self, agent: str, shape: RobotShape) -> None:
        self._agents.append(agent)
        color = PALETTE[(len(self._agents) - 1) % len(PALETTE)]
        log = self.rec.log
        log(
            paths.robot_path(agent, "base"),
            rr.Boxes3D.from_fields(
                half_sizes=shape.base.half_sizes, colors=[color], fill_mode="solid", labels=[agent]
            ),
            static=True,
        )
        log(
            paths.robot_path(agent, "links"),
            rr.Capsules3D.from_fields(
                lengths=shape.links.lengths, radii=shape.links.radii, colors=[LINK_COLOR]
            ),
            static=True,
        )
        log(paths.robot_path(agent, "joints"), rr.Points3D.from_fields(radii=0.02), static=True)
        log(
            paths.robot_path(agent, "gripper"),
            rr.Boxes3D.from_fields(
                half_sizes=shape.gripper.half_sizes, colors=[GRIPPER_COLOR], fill_mode="solid"
            ),
            static=True,
        )

    def object_pose(self, o: ObjectPose) -> None:
        """Draw the object box (batched like the robots)."""
        if not self._object_static:
            self.rec.log(
                paths.OBJECT,
                rr.Boxes3D.from_fields(colors=[OBJECT_COLOR], fill_mode="solid"),
                static=True,
            )
            self._object_static = True
        fields = {
            "centers": np.array([o.position], dtype=float).reshape(1, 3),
            "quaternions": np.array([o.quaternion_xyzw], dtype=float).reshape(1, 4),
            "half_sizes": np.array([o.half_sizes], dtype=float).reshape(1, 3),
        }
        buf = self._shapes(paths.OBJECT, rr.Boxes3D, 1)
        buf.add(o.t, **fields)
        self._shape_added(paths.OBJECT, buf)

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
