"""The carried object as a body: its shape, its distance to hemispheres, its avoidance rows.

Design (docs/object-avoidance.md): the object is rigid and every agent's tool frame IS the
object frame (seed 3.3.1), so each agent knows the whole object's placement from its own
configuration, and a point of the object moves with the agent's last arm link. Every agent
therefore carries avoidance rows for the WHOLE object in its own TPIK (one row per
obstacle, at the object's point closest to it), in the obstacle level. In the
non-cooperative run (no x_tilde) those rows bend each agent's tool velocity x_dot_t,i away
from the obstacle the same way (the row is the same object-frame row for every agent, up
to estimation noise), so the coordinator's compromise x_hat (eq. 9), and therefore x_tilde,
carries the object around or over the obstacle. In the cooperative run the object rows sit
below the cooperative task, which takes all six tool directions: the object is protected
through the cooperative velocity, never by one agent pulling the grasp apart.

Shapes, in the object frame:

* :class:`ObjectBox`: a box centred on the object frame with half extents ``half_sizes``;
* :class:`ObjectCapsule`: a segment ``a``-``b`` (e.g. between the grasp points) swept by a
  sphere of ``radius``.

Distances are to a hemisphere standing on the floor (centre c on the floor, radius r): for a
body above the floor, ``clearance = ||p - c|| - r`` with p the body's point closest to c.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.activation import bell_into
from youbot_hil.control.model.levels import ARM_DOF, FloatArray
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.base import Task, check_positive
from youbot_hil.control.tasks.obstacle import Hemisphere, closest_on_segment, normal_rows_into

TOOL_BODY = ARM_DOF - 1  # the tool (object) frame rides on the child link of arm joint 5


@dataclass(frozen=True)
class ObjectBox:
    """A box centred on the object frame: half extents [m] along its x, y, z axes."""

    half_sizes: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not all(np.isfinite(h) and h > 0.0 for h in self.half_sizes):
            raise ConfigError(f"object box half sizes must be > 0 m: {self.half_sizes}")

    def closest(self, placement: pin.SE3, c: FloatArray) -> tuple[FloatArray, float]:
        """The box point closest to the world point ``c`` and the surface offset 0 [m]."""
        local = placement.rotation.T @ (np.asarray(c, dtype=float) - placement.translation)
        h = np.asarray(self.half_sizes)
        p = placement.rotation @ np.clip(local, -h, h) + placement.translation
        return p, 0.0


@dataclass(frozen=True)
class ObjectCapsule:
    """A capsule: segment ``a``-``b`` [m] (object frame) swept by a sphere of ``radius`` [m]."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0.0):
            raise ConfigError(f"object capsule radius must be > 0 m: {self.radius}")

    def closest(self, placement: pin.SE3, c: FloatArray) -> tuple[FloatArray, float]:
        """The axis point closest to the world point ``c`` and the radius [m] to subtract."""
        a = placement.act(np.asarray(self.a, dtype=float))
        b = placement.act(np.asarray(self.b, dtype=float))
        return closest_on_segment(a, b, np.asarray(c, dtype=float)), self.radius


ObjectShape = ObjectBox | ObjectCapsule


def object_clearance(
    shape: ObjectShape, placement: pin.SE3, obstacles: Sequence[tuple[FloatArray, float]]
) -> float:
    """Smallest distance [m] of the object surface (at ``placement``) to any hemisphere's
    surface (``(centre, radius)`` pairs); inf without obstacles."""
    best = np.inf
    for c, r in obstacles:
        p, off = shape.closest(placement, c)
        best = min(best, float(np.linalg.norm(p - np.asarray(c))) - off - r)
    return float(best)


class ObjectAvoidanceTask(Task):
    """Keep the carried object out of hemispheres: one row per obstacle.

    Row k: p the object point closest to obstacle k (on the axis of a capsule), d = p - c,
    x = ||d|| - offset (offset: the capsule radius, 0 for a box), inequality x > r + margin,
    active as x falls from r + margin + delta to r + margin, reference
    gain ((r + margin + delta) - x) saturated at max_rate, J = n^T J_pos(p) with n = d/||d||
    and p attached to the tool body (Pinocchio's joint Jacobian of arm joint 5).

    Args:
        shape: the object's shape in the object frame (= the model's tool frame).
        obstacles: hemispheres (count fixed).
        margin [m] (>= 0), delta [m] (> 0), gain [1/s], max_rate [m/s].
    """

    def __init__(
        self,
        shape: ObjectShape,
        obstacles: Sequence[Hemisphere],
        name: str = "object_obstacles",
        margin: float = 0.04,
        delta: float = 0.12,
        gain: float = 1.0,
        max_rate: float = 0.2,
    ) -> None:
        if not obstacles:
            raise ConfigError(f"task {name!r}: needs obstacles")
        super().__init__(name, len(obstacles), gain, max_rate)
        check_positive(name, delta=delta)
        if margin < 0.0:
            raise ConfigError(f"task {name!r}: margin must be >= 0, got {margin}")
        self.shape = shape
        self.margin, self.delta = float(margin), float(delta)
        self.centers = np.array([o.center for o in obstacles], dtype=float).reshape(-1, 3)
        self.radii = np.array([o.radius for o in obstacles], dtype=float)
        self._hi = self.radii + self.margin + self.delta
        self._inv = np.full(self.dim, -1.0 / self.delta)
        self.points = np.zeros((self.dim, 3))
        self.a_int[:] = 0.0
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernels (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""
        self._capsule = isinstance(shape, ObjectCapsule)
        self._geom = (
            np.array([*shape.a, *shape.b, shape.radius], dtype=float)
            if isinstance(shape, ObjectCapsule)
            else np.array([*shape.half_sizes, 0.0, 0.0, 0.0, 0.0], dtype=float)
        )
        self._par = np.array([self.gain, self.max_rate, -1.0 / self.delta])
        self._d = np.zeros((self.dim, 3))
        self._dist = np.zeros(self.dim)
        self._bodies = np.full(self.dim, TOOL_BODY, dtype=np.int64)

    def update(self, model: YoubotModel) -> None:
        if self.jit:
            self._update_compiled(model)
            return
        placement = model.tool_placement()
        for k, c in enumerate(self.centers):
            p, off = self.shape.closest(placement, c)
            self.points[k] = p
            self.x[k] = float(np.linalg.norm(p - c)) - off
        bell_into(self.x, self._hi, self._inv, self.a_int)  # decreasing on [hi - delta, hi]
        np.subtract(self._hi, self.x, out=self.xdot)
        self.xdot *= self.gain
        np.clip(self.xdot, -self.max_rate, self.max_rate, out=self.xdot)
        self.J[:] = 0.0
        for row in np.flatnonzero(self.a_int > 0.0).tolist():
            d = self.points[row] - self.centers[row]
            n = d / max(float(np.linalg.norm(d)), 1e-9)
            self.J[row] = model.point_normal_jacobian(TOOL_BODY, self.points[row], n)

    def _update_compiled(self, model: YoubotModel) -> None:
        """:meth:`update` in one compiled call, two with active rows (same results)."""
        tool = model.data.oMf[model.tool_frame_id]
        active = kernels.object_rows_c(
            tool.rotation, tool.translation, self._capsule, self._geom, self.centers,
            self._hi, self._par, self.points, self._d, self._dist, self.x, self.xdot,
            self.a_int, self.J,
        )  # fmt: skip
        if active:
            normal_rows_into(
                model, self._bodies, self.points, self._d, self._dist, self.a_int, self.J
            )
