"""Obstacle avoidance against hemispheres (the seed's section 4, eqs. 13-14, and beyond).

An obstacle is a hemisphere standing on the floor: centre c [m] (world), radius r [m].
For a robot point p: d = p - c, x = ||d||, inequality x > r + margin, active (a -> 1) as x
falls from r + margin + delta to r + margin, reference gain * ((r + margin + delta) - x),
Jacobian n^T J_pos(p) with n = d / ||d|| (a velocity away from the obstacle).

With ``margin = 0`` and only the joint points this is exactly eqs. 13-14 of the seed
(Delta_ja = delta); the default margin leaves room for the link thickness (the arm links
are ~0.04 m in radius), since the points lie on the link axes.

:class:`ObstacleTask` stacks, per obstacle (obstacle-major rows):

* ``joints``: the seed's 5 arm joint frames (rows 0..4),
* ``links``: the closest point of each of the 5 link segments J1-J2, J2-J3, J3-J4, J4-J5,
  J5-tool (rows 5..9),
* ``base``: the closest point of the base footprint rectangle (0.58 x 0.376 m, at the box
  bottom 0.014 m above the floor) (row 10),

each family optional. Jacobians of inactive rows are not computed (their rows are zero, a = 0);
a broad phase skips everything while every obstacle is out of the robot's reach.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.activation import bell_into
from youbot_hil.control.model.levels import ARM_DOF, FloatArray
from youbot_hil.control.model.youbot import BASE_BOTTOM_Z, BASE_LENGTH, BASE_WIDTH, YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.base import Task, check_positive

ROBOT_REACH = 1.0  # [m] every robot point lies within this planar distance of the base centre
# (arm base 0.143 m ahead + stretched arm ~0.66 m; base half-diagonal 0.34 m)
_HALF = np.array([BASE_LENGTH / 2, BASE_WIDTH / 2])


class Hemisphere(NamedTuple):
    """A hemisphere obstacle: centre [m] (world, on the floor) and radius [m]."""

    center: tuple[float, float, float]
    radius: float


def closest_on_segment(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """The point of segment [a, b] closest to c."""
    ab = b - a
    den = float(ab @ ab)
    s = 0.0 if den <= 0.0 else min(max(float((c - a) @ ab) / den, 0.0), 1.0)
    out: FloatArray = a + s * ab
    return out


def normal_rows_into(
    model: YoubotModel,
    bodies: NDArray[np.int64],
    points: FloatArray,
    d: FloatArray,
    dist: FloatArray,
    a_int: FloatArray,
    J: FloatArray,
) -> None:
    """Rows n^T J_pos(p) (n = d / dist) of the active rows (``a_int`` > 0) into ``J``, for
    points attached to ``bodies`` (arm joint 0..4, -1 base), in one compiled call
    (``kernels.obstacle_jacobian``)."""
    kernels.obstacle_jacobian_c(
        bodies, points, d, dist, a_int,
        model.spatial_jacobian(), model.body_columns, model.base_map(), J,
    )  # fmt: skip


class ObstacleTask(Task):
    """Keep the joint frames, link segments and base footprint out of hemispheres.

    Args:
        obstacles: one or more hemispheres (the count is fixed; positions may change).
        joints, links, base: which point families to include (see module docstring).
        margin [m] (>= 0), delta [m] (> 0): inequality x > r + margin, band delta.
        gain [1/s], max_rate [m/s].
    """

    def __init__(
        self,
        obstacles: Sequence[Hemisphere],
        name: str = "obstacles",
        joints: bool = True,
        links: bool = True,
        base: bool = True,
        margin: float = 0.06,
        delta: float = 0.15,
        gain: float = 1.0,
        max_rate: float = 0.3,
    ) -> None:
        bodies = [*(range(ARM_DOF) if joints else ()), *(range(ARM_DOF) if links else ())]
        bodies += [-1] if base else []
        if not obstacles or not bodies:
            raise ConfigError(f"task {name!r}: needs obstacles and at least one point family")
        self.per = len(bodies)
        super().__init__(name, len(obstacles) * self.per, gain, max_rate)
        check_positive(name, delta=delta)
        if margin < 0.0:
            raise ConfigError(f"task {name!r}: margin must be >= 0, got {margin}")
        self.margin, self.delta = float(margin), float(delta)
        self.families = (joints, links, base)
        self.bodies = np.tile(bodies, len(obstacles))  # body of each row (-1: base)
        self.points = np.zeros((self.dim, 3))
        self._idle = False
        self._families = np.array([joints, links, base], dtype=np.int64)
        self._d = np.zeros((self.dim, 3))
        self._base = np.zeros(7)
        self._base[4:] = (*_HALF, BASE_BOTTOM_Z)
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernels (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: Sequence[Hemisphere]) -> None:
        """Replace the obstacles (same count as at construction)."""
        if len(obstacles) * self.per != self.dim:
            raise ConfigError(f"task {self.name!r}: obstacle count cannot change")
        for ob in obstacles:
            check_positive(self.name, radius=ob.radius)
        self.centers = np.array([ob.center for ob in obstacles], dtype=float).reshape(-1, 3)
        self.radii = np.array([ob.radius for ob in obstacles], dtype=float)
        self._hi = np.repeat(self.radii + self.margin + self.delta, self.per)
        self._inv = np.full(self.dim, -1.0 / self.delta)
        self._c_rep = np.repeat(self.centers, self.per, axis=0)
        self._far2 = (ROBOT_REACH + self.radii + self.margin + self.delta) ** 2
        self._par = np.array([self.gain, self.max_rate, -1.0 / self.delta])
        self._idle = False

    def update(self, model: YoubotModel) -> None:
        if self._far(model):
            return
        if self.jit:
            self._update_compiled(model)
            return
        self._fill_points(model)
        d = self.points - self._c_rep
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        self.x[:] = dist
        np.subtract(self._hi, dist, out=self.xdot)
        self.J[:] = 0.0
        if (self.xdot <= 0.0).all():  # every point beyond its band: inactive
            self.a_int[:] = 0.0
            return
        bell_into(dist, self._hi, self._inv, self.a_int)  # decreasing on [hi - delta, hi]
        self.xdot *= self.gain
        np.minimum(self.xdot, self.max_rate, out=self.xdot)
        np.maximum(self.xdot, -self.max_rate, out=self.xdot)
        rows = np.flatnonzero(self.a_int > 0.0)
        n = d[rows] / np.maximum(dist[rows], 1e-9)[:, None]
        self.J[rows] = model.points_normal_jacobian(self.bodies[rows], self.points[rows], n)

    def _update_compiled(self, model: YoubotModel) -> None:
        """The narrow phase of :meth:`update` in two compiled calls (same results)."""
        q = model.q_view
        rot = model.base_rotation2()
        base = self._base
        base[0], base[1], base[2], base[3] = q[ARM_DOF], q[ARM_DOF + 1], rot[0, 0], rot[1, 0]
        active = kernels.obstacle_rows_c(
            model.chain_points(), self.centers, self._families, base, self._hi, self._par,
            self.points, self._d, self.x, self.xdot, self.a_int, self.J,
        )  # fmt: skip
        if active:
            normal_rows_into(model, self.bodies, self.points, self._d, self.x, self.a_int, self.J)

    def detour(
        self, direction: FloatArray, toward: FloatArray, speed: float, cone: float = 0.35
    ) -> FloatArray:
        """A sideways velocity [m/s] (world x, y) that takes the base around an obstacle
        straight ahead of it, from the rows of the last :meth:`update`.

        A footprint row only pushes the base back along the obstacle's normal; with the
        obstacle dead ahead of the motion ``direction`` (world x, y, any length) nothing
        lower in the hierarchy asks for a sideways step, so the robot stops in front of it.
        For each active base row whose normal opposes ``direction`` within ``cone`` (the
        normal's sideways share, default 0.35 ~ 20 degrees), this returns ``speed`` times
        the row's activation, the head-on share (1 at dead ahead, 0 at the cone's edge) and
        how much the normal opposes the motion, along the horizontal perpendicular to
        ``direction`` on the side of ``toward`` (world x, y from the base centre, e.g. to
        the carried object: the obstacle is then passed on the outside of the group). An
        obstacle off to one side gets no detour: its normal already steps the base aside.
        Zero when no row qualifies.
        """
        out = np.zeros(2)
        d = np.asarray(direction, dtype=float)[:2]
        norm = math.hypot(float(d[0]), float(d[1]))
        if self._idle or norm < 1e-9 or not self.families[2]:
            return out
        d = d / norm
        side = np.array([-d[1], d[0]])  # left of the motion
        if float(side @ np.asarray(toward, dtype=float)[:2]) < 0.0:
            side = -side
        best = 0.0
        for row in np.flatnonzero((self.bodies == -1) & (self.a_int > 0.0)):
            n = self.points[row, :2] - self._c_rep[row, :2]
            n_len = math.hypot(float(n[0]), float(n[1]))
            if n_len < 1e-9:
                continue
            n = n / n_len
            against = -float(n @ d)  # 1: the obstacle is dead ahead
            lateral = abs(float(n @ side))
            if against <= 0.0 or lateral >= cone:
                continue
            best = max(best, float(self.a_int[row]) * against * (1.0 - lateral / cone))
        out[:] = speed * best * side
        return out

    def _far(self, model: YoubotModel) -> bool:
        """Broad phase: all obstacles farther (in the plane) from the base centre than the
        robot's reach plus their activation distance -> all rows inactive, True."""
        q = model.q_view
        if self.jit:
            far = kernels.all_far_c(self.centers, q, ARM_DOF, self._far2)
        else:
            dx = self.centers[:, 0] - q[ARM_DOF]
            dy = self.centers[:, 1] - q[ARM_DOF + 1]
            far = bool(np.all(dx * dx + dy * dy > self._far2))
        if not far:
            self._idle = False
            return False
        if not self._idle:
            self.a_int[:] = 0.0
            self.J[:] = 0.0
            self.xdot[:] = 0.0
            self._idle = True
        return True

    def _fill_points(self, model: YoubotModel) -> None:
        joints, links, base = self.families
        chain = model.chain_points()
        for k, c in enumerate(self.centers):
            r = k * self.per
            if joints:
                self.points[r : r + ARM_DOF] = chain[:ARM_DOF]
                r += ARM_DOF
            if links:
                a, ab = chain[:ARM_DOF], chain[1:] - chain[:ARM_DOF]
                den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
                s = np.einsum("ij,ij->i", c - a, ab) / den
                np.minimum(s, 1.0, out=s)
                np.maximum(s, 0.0, out=s)
                self.points[r : r + ARM_DOF] = a + s[:, None] * ab
                r += ARM_DOF
            if base:
                self._footprint_closest(model, c, self.points[r])

    @staticmethod
    def _footprint_closest(model: YoubotModel, c: FloatArray, out: FloatArray) -> None:
        """Closest point of the base footprint rectangle (at the box bottom) to c -> out."""
        q = model.q_view
        rot = model.base_rotation2()
        x, y = q[ARM_DOF], q[ARM_DOF + 1]
        cs, sn = rot[0, 0], rot[1, 0]
        dx, dy = c[0] - x, c[1] - y
        lx = min(max(cs * dx + sn * dy, -_HALF[0]), _HALF[0])  # base-frame coordinates
        ly = min(max(-sn * dx + cs * dy, -_HALF[1]), _HALF[1])
        out[0] = x + cs * lx - sn * ly
        out[1] = y + sn * lx + cs * ly
        out[2] = BASE_BOTTOM_Z
