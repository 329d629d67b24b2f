"""The youBot drawn from its URDF: forward kinematics through ``youbot_hil.control.model.youbot``.

The base is a box (URDF ``base_link`` collision box), the arm a chain of capsules between
the joint frames (the segments ``youbot_hil.control.model.youbot`` uses for obstacle clearance),
the gripper a palm and two finger boxes on the ``tool_link`` frame. Everything in world coordinates
[m].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from youbot_hil.common.errors import ModelError
from youbot_hil.control.model.levels import FloatArray
from youbot_hil.control.model.youbot import ARM_JOINTS, BASE_LENGTH, BASE_WIDTH, YoubotModel

BASE_HEIGHT = 0.14  # [m] URDF base_link box
# Capsule radii [m]: arm_link_0 -> J1 (mount), then J1-J2 .. J5-tool (URDF cylinder radii).
LINK_RADII: tuple[float, ...] = (0.06, 0.05, 0.04, 0.035, 0.035, 0.03)
PALM_HALF = (0.02, 0.05, 0.025)  # [m] URDF gripper_palm_link box
PALM_OFFSET_Z = -0.041  # [m] palm centre below tool_link, along tool z
FINGER_HALF = (0.01, 0.005, 0.02)  # [m] URDF finger boxes
FINGER_HALF_WIDTH = 0.005  # [m] half the finger thickness along tool y


class Boxes(NamedTuple):
    """Oriented boxes: centres (n, 3) [m], half sizes (n, 3) [m], quaternions xyzw (n, 4)."""

    centers: FloatArray
    half_sizes: FloatArray
    quaternions: FloatArray


class Capsules(NamedTuple):
    """Capsules along +z of their pose: start points (n, 3) [m], lengths (n,) [m],
    radii (n,) [m], quaternions xyzw (n, 4) turning +z onto each segment."""

    translations: FloatArray
    lengths: FloatArray
    radii: FloatArray
    quaternions: FloatArray


class RobotShape(NamedTuple):
    """Everything drawn for one robot at one instant."""

    base: Boxes
    links: Capsules
    joints: FloatArray  # (5, 3) [m] arm joint frame origins
    gripper: Boxes  # palm, left finger, right finger


def quat_xyzw(rotation: FloatArray) -> FloatArray:
    """Rotation matrix (3, 3) -> unit quaternion (x, y, z, w)."""
    out: FloatArray = np.asarray(pin.Quaternion(np.asarray(rotation)).coeffs(), dtype=float)
    return out


def z_to(directions: FloatArray) -> FloatArray:
    """Quaternions xyzw of the shortest rotations taking +z onto each direction (any length).

    ``directions`` (3,) or (n, 3) -> (4,) or (n, 4); a zero direction gives the identity.
    """
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    norm = np.linalg.norm(d, axis=1)
    safe = np.where(norm > 1e-12, norm, 1.0)
    u = d / safe[:, None]
    axis = np.stack([-u[:, 1], u[:, 0], np.zeros(len(u))], axis=1)  # z x u
    s = np.linalg.norm(axis, axis=1)
    half = np.arctan2(s, u[:, 2]) / 2
    unit_axis = np.where(s[:, None] > 1e-12, axis / np.where(s > 1e-12, s, 1.0)[:, None], [1, 0, 0])
    q = np.concatenate([unit_axis * np.sin(half)[:, None], np.cos(half)[:, None]], axis=1)
    q[norm <= 1e-12] = [0.0, 0.0, 0.0, 1.0]
    out: FloatArray = q[0] if np.ndim(directions) == 1 else q
    return out


class RobotDrawer:
    """Computes a :class:`RobotShape` from base pose, arm angles and gripper spacing.

    Runs Pinocchio's frame forward kinematics on ``model`` (a :class:`YoubotModel`, its
    packaged URDF) with a private ``Data``: no Jacobians, a few microseconds. Not
    thread-safe: one drawer per thread (the telemetry consumer owns one).
    """

    def __init__(self, model: YoubotModel | None = None) -> None:
        self.model = model if model is not None else YoubotModel()
        pm = self.model.model
        self._data = pm.createData()
        self._base = pm.getFrameId("base_link")
        self._mount = pm.getFrameId("arm_link_0")
        self._tool = pm.getFrameId("tool_link")
        self._joints = [pm.getJointId(n) for n in ARM_JOINTS]

    def shape(
        self,
        base_pose: tuple[float, ...],
        q_arm: tuple[float, ...],
        gripper_spacing: float,
    ) -> RobotShape:
        """Forward kinematics and shapes; raises ModelError on a bad configuration."""
        q = np.array([*q_arm, *base_pose], dtype=float)
        if len(q_arm) != 5 or len(base_pose) != 3 or not np.all(np.isfinite(q)):
            raise ModelError(
                f"robot: need 5 arm angles and (x, y, yaw), finite: {q_arm} {base_pose}"
            )
        pin.framesForwardKinematics(self.model.model, self._data, self.model.to_pinocchio(q))
        joints = np.array([self._data.oMi[j].translation for j in self._joints])
        return RobotShape(
            self._base_box(), self._links(joints), joints, self._gripper(gripper_spacing)
        )

    def _base_box(self) -> Boxes:
        placement = self._data.oMf[self._base]
        return Boxes(
            placement.translation.reshape(1, 3).copy(),
            np.array([[BASE_LENGTH / 2, BASE_WIDTH / 2, BASE_HEIGHT / 2]]),
            quat_xyzw(placement.rotation).reshape(1, 4),
        )

    def _links(self, joints: FloatArray) -> Capsules:
        mount = self._data.oMf[self._mount].translation
        tool = self._data.oMf[self._tool].translation
        points = np.vstack([mount, joints, tool])
        starts, deltas = points[:-1], np.diff(points, axis=0)
        return Capsules(starts, np.linalg.norm(deltas, axis=1), np.array(LINK_RADII), z_to(deltas))

    def _gripper(self, spacing: float) -> Boxes:
        tool = self._data.oMf[self._tool]
        rot, origin = tool.rotation, tool.translation
        y_off = max(float(spacing), 0.0) / 2 + FINGER_HALF_WIDTH
        local = np.array([[0.0, 0.0, PALM_OFFSET_Z], [0.0, y_off, 0.0], [0.0, -y_off, 0.0]])
        q = quat_xyzw(rot)
        return Boxes(
            origin + local @ rot.T,
            np.array([PALM_HALF, FINGER_HALF, FINGER_HALF]),
            np.tile(q, (3, 1)),
        )
