"""Typed samples that travel through the telemetry queue (producer -> consumer thread).

NamedTuples: cheap to build on the producer side (a control tick), immutable once queued.
All times are the simulation (or wall-clock loop) time [s] on the ``sim_time`` timeline.
"""

from __future__ import annotations

from typing import NamedTuple


class ScalarRows(NamedTuple):
    """Several named scalar series sampled at one time.

    Attributes:
        t: sample time [s].
        rows: (entity path, value) pairs, value in the unit of that series.
    """

    t: float
    rows: tuple[tuple[str, float], ...]


class VectorRow(NamedTuple):
    """One vector sample drawn as len(values) series under one entity path.

    Attributes:
        t: sample time [s].
        path: entity path.
        values: the components, e.g. a twist [m/s, m/s, m/s, rad/s, rad/s, rad/s].
        labels: one name per component, or None for ``0, 1, ...``.
    """

    t: float
    path: str
    values: tuple[float, ...]
    labels: tuple[str, ...] | None


class RobotState(NamedTuple):
    """The state a youBot is drawn from.

    Attributes:
        t: sample time [s].
        agent: agent name (entity path part).
        base_pose: base x [m], y [m], yaw [rad] in the world frame.
        q_arm: the 5 arm joint angles [rad], driver convention (as youbot_hil.control.model.youbot).
        gripper_spacing: distance between the fingers [m], 0 .. 0.023.
    """

    t: float
    agent: str
    base_pose: tuple[float, ...]
    q_arm: tuple[float, ...]
    gripper_spacing: float


class ObjectPose(NamedTuple):
    """Pose of the carried object (a box).

    Attributes:
        t: sample time [s].
        position: box centre in the world frame [m].
        quaternion_xyzw: orientation, unit quaternion (x, y, z, w).
        half_sizes: box half extents along its own axes [m].
    """

    t: float
    position: tuple[float, ...]
    quaternion_xyzw: tuple[float, ...]
    half_sizes: tuple[float, ...]


class Obstacle(NamedTuple):
    """A spherical obstacle, or a hemisphere resting on the floor (z = centre z).

    Attributes:
        center: centre in the world frame [m].
        radius: radius [m], > 0.
        hemisphere: True to draw only the upper half (the seed's obstacle).
    """

    center: tuple[float, float, float]
    radius: float
    hemisphere: bool = True


class ObstacleSet(NamedTuple):
    """All obstacles of the scene (static: logged once)."""

    obstacles: tuple[Obstacle, ...]


class Goal(NamedTuple):
    """The object's goal position [m]; ``t`` None for a static goal."""

    position: tuple[float, float, float]
    t: float | None


class TextEvent(NamedTuple):
    """A fault, a record or a mode change.

    Attributes:
        t: event time [s].
        level: ``TRACE``, ``DEBUG``, ``INFO``, ``WARN``, ``ERROR`` or ``CRITICAL``.
        message: free text.
    """

    t: float
    level: str
    message: str


Record = ScalarRows | VectorRow | RobotState | ObjectPose | ObstacleSet | Goal | TextEvent
