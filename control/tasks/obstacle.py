"""Obstacle avoidance against hemispheres (the seed's section 4, eqs. 13-14, and beyond).

An obstacle is a hemisphere standing on the floor: centre c [m] (world), radius r [m].
For a robot point p: d = p - c, x = ||d||, inequality x > r + margin, active (a -> 1) as x
falls from r + margin + delta to r + margin, reference gain * ((r + margin + delta) - x),
Jacobian n^T J_pos(p) with n = d / ||d|| (a velocity away from the obstacle).

With ``margin = 0`` this is exactly eqs. 13-14 of the seed (Delta_ja = delta); the default
margin leaves room for the link thickness (the arm links are ~0.04 m in radius), since
the points are on the link axes.

Three tasks share this: :class:`JointObstacleTask` (the seed's 5 arm joint frames),
:class:`LinkObstacleTask` (the closest point of each of the 5 link segments between joint
frames, J1-J2 .. J5-tool) and :class:`BaseObstacleTask` (the closest point of the base
footprint rectangle). Rows are obstacle-major: row = obstacle * points + point.
Jacobians of inactive rows are not computed (their rows are zero and their a is 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from control.activation import bell_into
from control.levels import ARM_DOF, FloatArray
from control.model import BASE_BOTTOM_Z, BASE_LENGTH, BASE_WIDTH, YoubotModel
from control.tasks.base import Task, check_positive
from youbot_common.errors import ConfigError


class Hemisphere(NamedTuple):
    """A hemisphere obstacle: centre [m] (world, on the floor) and radius [m]."""

    center: tuple[float, float, float]
    radius: float


class _ObstacleTask(Task):
    points_per_obstacle = 1

    def __init__(
        self,
        obstacles: Sequence[Hemisphere],
        name: str,
        margin: float = 0.06,
        delta: float = 0.15,
        gain: float = 1.0,
        max_rate: float = 0.3,
    ) -> None:
        if not obstacles:
            raise ConfigError(f"task {name!r}: needs at least one obstacle")
        super().__init__(name, len(obstacles) * self.points_per_obstacle, gain, max_rate)
        check_positive(name, delta=delta)
        if margin < 0.0:
            raise ConfigError(f"task {name!r}: margin must be >= 0, got {margin}")
        self.margin = float(margin)
        self.delta = float(delta)
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: Sequence[Hemisphere]) -> None:
        """Replace the obstacles (same count as at construction)."""
        if len(obstacles) * self.points_per_obstacle != self.dim:
            raise ConfigError(f"task {self.name!r}: obstacle count cannot change")
        for ob in obstacles:
            check_positive(self.name, radius=ob.radius)
        self.centers = np.array([ob.center for ob in obstacles], dtype=float)
        self.radii = np.array([ob.radius for ob in obstacles], dtype=float)
        self._lo = np.repeat(self.radii + self.margin, self.points_per_obstacle)
        self._hi = self._lo + self.delta
        self._inv = np.full(self.dim, -1.0 / self.delta)
        self._centers_rep = np.repeat(self.centers, self.points_per_obstacle, axis=0)

    def _points(self, model: YoubotModel) -> FloatArray:
        """The robot points, shape (points_per_obstacle * obstacles, 3), obstacle-major."""
        raise NotImplementedError

    def _point_jacobian(self, model: YoubotModel, row: int, point: FloatArray) -> FloatArray:
        raise NotImplementedError

    def update(self, model: YoubotModel) -> None:
        pts = self._points(model)
        d = pts - self._centers_rep
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        self.x[:] = dist
        a = self.a_int
        bell_into(dist, self._hi, self._inv, a)  # decreasing on [lo, lo + delta]
        np.subtract(self._hi, dist, out=self.xdot)
        self.xdot *= self.gain
        np.minimum(self.xdot, self.max_rate, out=self.xdot)
        np.maximum(self.xdot, -self.max_rate, out=self.xdot)
        self.J[:] = 0.0
        for row in np.flatnonzero(a > 0.0):
            n = d[row] / max(dist[row], 1e-9)
            self.J[row] = n @ self._point_jacobian(model, int(row), pts[row])


class JointObstacleTask(_ObstacleTask):
    """The seed's task (eqs. 13-14): the 5 arm joint frames against each obstacle."""

    points_per_obstacle = ARM_DOF

    def __init__(
        self, obstacles: Sequence[Hemisphere], name: str = "obstacle_joints", **kw: float
    ) -> None:
        super().__init__(obstacles, name, **kw)

    def _points(self, model: YoubotModel) -> FloatArray:
        return np.tile(model.joint_positions(), (len(self.radii), 1))

    def _point_jacobian(self, model: YoubotModel, row: int, point: FloatArray) -> FloatArray:
        return model.joint_jacobian(row % ARM_DOF)[:3]


def closest_on_segment(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """The point of segment [a, b] closest to c."""
    ab = b - a
    den = float(ab @ ab)
    s = 0.0 if den < 1e-12 else min(max(float((c - a) @ ab) / den, 0.0), 1.0)
    out: FloatArray = a + s * ab
    return out


class LinkObstacleTask(_ObstacleTask):
    """Closest points of the 5 link segments (J1-J2, .., J5-tool) against each obstacle."""

    points_per_obstacle = ARM_DOF

    def __init__(
        self, obstacles: Sequence[Hemisphere], name: str = "obstacle_links", **kw: float
    ) -> None:
        super().__init__(obstacles, name, **kw)

    def _points(self, model: YoubotModel) -> FloatArray:
        segs = model.link_segments()
        out = np.empty((self.dim, 3))
        for k, c in enumerate(self.centers):
            for i, seg in enumerate(segs):
                out[k * ARM_DOF + i] = closest_on_segment(seg.start, seg.end, c)
        return out

    def _point_jacobian(self, model: YoubotModel, row: int, point: FloatArray) -> FloatArray:
        return model.point_jacobian(row % ARM_DOF, point)


class BaseObstacleTask(_ObstacleTask):
    """The closest point of the base footprint (rectangle 0.58 x 0.376 m at the box
    bottom, 0.014 m above the floor) against each obstacle."""

    def __init__(
        self, obstacles: Sequence[Hemisphere], name: str = "obstacle_base", **kw: float
    ) -> None:
        super().__init__(obstacles, name, **kw)

    def _points(self, model: YoubotModel) -> FloatArray:
        q = model.q_view
        c, s = np.cos(q[7]), np.sin(q[7])
        rot = np.array([[c, -s], [s, c]])
        rel = (self.centers[:, :2] - q[ARM_DOF : ARM_DOF + 2]) @ rot  # base frame
        half = np.array([BASE_LENGTH / 2, BASE_WIDTH / 2])
        local = np.clip(rel, -half, half)
        out = np.empty((self.dim, 3))
        out[:, :2] = q[ARM_DOF : ARM_DOF + 2] + local @ rot.T
        out[:, 2] = BASE_BOTTOM_Z
        return out

    def _point_jacobian(self, model: YoubotModel, row: int, point: FloatArray) -> FloatArray:
        j = model.point_jacobian(-1, point)
        j[:, :ARM_DOF] = 0.0
        return j


__all__ = [
    "BaseObstacleTask",
    "Hemisphere",
    "JointObstacleTask",
    "LinkObstacleTask",
    "closest_on_segment",
]
