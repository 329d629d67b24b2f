"""Quaternion helpers and the MoCap -> world transform.

Motive streams y-up unless told otherwise; docs/bring-up.md tells the user to set its
streaming "Up Axis" to Z, and ``up = "z"`` is the default here (``[mocap.transform] up``,
the one place the up axis is configured). The robots live in a z-up world. The transform
maps a rigid body pose streamed in the MoCap frame to the robot base pose in the
world frame:

    p_world = R_world_mocap * (scale * p_mocap) + t
    q_world = q_world_mocap * q_mocap * q_body

``q_body`` re-expresses the rigid body's own axes (Motive aligns a new rigid body
with the MoCap axes) as the robot's base axes. For the y-up default it is the
inverse of ``q_world_mocap``, so a body created while the robot sat at yaw 0
reads yaw 0 in the world.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import Key, Problems, Section

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_conjugate(q: Quat) -> Quat:
    """The inverse of a unit quaternion."""
    return (-q[0], -q[1], -q[2], q[3])


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate vector ``v`` by unit quaternion ``q``."""
    x, y, z, _ = quat_multiply(quat_multiply(q, (v[0], v[1], v[2], 0.0)), quat_conjugate(q))
    return (x, y, z)


def quat_norm(q: Quat) -> float:
    """Euclidean norm of a quaternion."""
    return math.sqrt(sum(c * c for c in q))


def quat_normalize(q: Quat) -> Quat:
    """``q`` scaled to unit norm; raises ValueError-derived ConfigError on a zero quaternion."""
    n = quat_norm(q)
    if not n > 1e-12 or not math.isfinite(n):
        raise ConfigError(f"quaternion {q} has no direction")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_from_axis_angle(axis: Vec3, angle: float) -> Quat:
    """Rotation by ``angle`` [rad] about unit ``axis``."""
    s = math.sin(angle / 2.0)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2.0))


def quat_from_yaw(yaw: float) -> Quat:
    """Rotation by ``yaw`` [rad] about z."""
    return quat_from_axis_angle((0.0, 0.0, 1.0), yaw)


def yaw_of(q: Quat) -> float:
    """Heading [rad] of the rotated x axis in the xy plane (z-up world)."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_angle(angle: float) -> float:
    """``angle`` [rad] wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


Y_UP_TO_Z_UP: Quat = quat_from_axis_angle((1.0, 0.0, 0.0), math.pi / 2.0)
UP_AXES = ("z", "y")

TRANSFORM = Section(
    "mocap.transform",
    (
        Key("up", "choice", "z", choices=UP_AXES,
            doc="Motive's streaming Up Axis (docs/bring-up.md sets Z)"),
        Key("rotation", "floats", None, "", -1.0, 1.0, length=4,
            doc="q_world_mocap (x, y, z, w); overrides the up preset"),
        Key("translation", "floats", [0.0, 0.0, 0.0], "m", -100.0, 100.0, length=3,
            doc="world position of the MoCap origin"),
        Key("body_rotation", "floats", None, "", -1.0, 1.0, length=4,
            doc="q_body: rigid body axes -> base axes; overrides the up preset"),
        Key("scale", "float", 1.0, "m/unit", 0.0001, 10.0, doc="MoCap length unit in metres"),
    ),
    doc="MoCap frame -> world frame",
)  # fmt: skip
"""The ``[mocap.transform]`` table."""


@dataclass(frozen=True)
class MocapTransform:
    """World <- MoCap transform (see the module docstring).

    Attributes:
        rotation: q_world_mocap, unit quaternion (x, y, z, w).
        translation: world position of the MoCap origin [m].
        body_rotation: q_body applied on the right of every streamed orientation.
        scale: MoCap length unit in metres (1.0 for metres, 0.001 if Motive streams mm).
    """

    rotation: Quat = IDENTITY
    translation: Vec3 = (0.0, 0.0, 0.0)
    body_rotation: Quat = IDENTITY
    scale: float = 1.0

    @classmethod
    def y_up(cls, translation: Vec3 = (0.0, 0.0, 0.0)) -> MocapTransform:
        """Motive's default y-up frame into a z-up world: x stays, MoCap y becomes world z."""
        return cls(Y_UP_TO_Z_UP, translation, quat_conjugate(Y_UP_TO_Z_UP))

    @classmethod
    def z_up(cls, translation: Vec3 = (0.0, 0.0, 0.0)) -> MocapTransform:
        """Motive set to stream z-up: only a translation."""
        return cls(IDENTITY, translation)

    @classmethod
    def from_mapping(cls, table: Mapping[str, object]) -> MocapTransform:
        """From a config table (:data:`TRANSFORM`): ``up = "z" | "y"``, optional
        ``rotation``, ``translation``, ``body_rotation`` (lists) and ``scale``; explicit
        values override the ``up`` preset. ConfigError listing every problem."""
        problems = Problems("mocap transform")
        out = cls.checked(table, problems)
        problems.raise_if_any()
        if out is None:  # pragma: no cover - a problem was recorded
            raise ConfigError("mocap transform: invalid")
        return out

    @classmethod
    def checked(cls, table: object, problems: Problems) -> MocapTransform | None:
        """The transform of ``table``, or None with every problem recorded in ``problems``."""
        values = TRANSFORM.check(table, problems)
        if values is None:
            return None
        base = cls.z_up() if values.get("up", "z") == "z" else cls.y_up()
        quats: dict[str, Quat] = {}
        for name, default in (("rotation", base.rotation), ("body_rotation", base.body_rotation)):
            q = values.get(name, default)
            try:
                quats[name] = quat_normalize((q[0], q[1], q[2], q[3]))
            except ConfigError as exc:
                problems.add(f"[mocap.transform] {name} = {list(q)}: {exc}")
        if len(quats) < 2 or problems:
            return None
        t = values.get("translation", base.translation)
        scale = values.get("scale", 1.0)
        return cls(quats["rotation"], (t[0], t[1], t[2]), quats["body_rotation"], scale)

    def apply(self, position: Vec3, orientation: Quat) -> tuple[Vec3, Quat]:
        """World position [m] and orientation of a pose streamed in the MoCap frame."""
        scaled = (position[0] * self.scale, position[1] * self.scale, position[2] * self.scale)
        x, y, z = quat_rotate(self.rotation, scaled)
        t = self.translation
        q = quat_multiply(quat_multiply(self.rotation, orientation), self.body_rotation)
        return (x + t[0], y + t[1], z + t[2]), q

    def inverse_apply(self, position: Vec3, orientation: Quat) -> tuple[Vec3, Quat]:
        """The MoCap-frame pose that :meth:`apply` maps to this world pose."""
        t = self.translation
        inv = quat_conjugate(self.rotation)
        p = quat_rotate(inv, (position[0] - t[0], position[1] - t[1], position[2] - t[2]))
        q = quat_multiply(quat_multiply(inv, orientation), quat_conjugate(self.body_rotation))
        return (p[0] / self.scale, p[1] / self.scale, p[2] / self.scale), q
