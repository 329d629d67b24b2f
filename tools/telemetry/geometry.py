"""The youBot drawn from its URDF: forward kinematics through ``control.model``.

The base is a box (URDF ``base_link`` collision box), the arm a chain of capsules between
the joint frames (the segments ``control.model`` uses for obstacle clearance), the gripper
a palm and two finger boxes on the ``tool_link`` frame. Everything in world coordinates [m].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from control.levels import FloatArray
from control.model import BASE_LENGTH, BASE_WIDTH, YoubotModel
from youbot_common.errors import ModelError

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


def z_to(direction: FloatArray) -> FloatArray:
    """Quaternion xyzw of the shortest rotation taking +z onto ``direction`` (any length)."""
    norm = float(np.linalg.norm(direction))
    if norm < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    d = direction / norm
    axis = np.array([-d[1], d[0], 0.0])  # z x d
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0]) if d[2] > 0 else np.array([1.0, 0.0, 0.0, 0.0])
    angle = float(np.arctan2(s, d[2]))
    return np.concatenate([axis / s * np.sin(angle / 2), [np.cos(angle / 2)]])


class RobotDrawer:
    """Computes a :class:`RobotShape` from base pose, arm angles and gripper spacing.

    Not thread-safe: one drawer per thread (the telemetry consumer owns one).
    """

    def __init__(self, model: YoubotModel | None = None) -> None:
        self.model = model if model is not None else YoubotModel()

    def shape(
        self,
        base_pose: tuple[float, ...],
        q_arm: tuple[float, ...],
        gripper_spacing: float,
    ) -> RobotShape:
        """Forward kinematics and shapes; raises ModelError on a bad configuration."""
        if len(q_arm) != 5 or len(base_pose) != 3:
            raise ModelError(f"robot: need 5 arm angles and (x, y, yaw), got {q_arm} {base_pose}")
        self.model.update(np.array([*q_arm, *base_pose], dtype=float))
        return RobotShape(
            self._base(),
            self._links(),
            self.model.joint_positions(),
            self._gripper(gripper_spacing),
        )

    def _base(self) -> Boxes:
        placement = self.model.frame_placement("base_link")
        return Boxes(
            placement.translation.reshape(1, 3).copy(),
            np.array([[BASE_LENGTH / 2, BASE_WIDTH / 2, BASE_HEIGHT / 2]]),
            quat_xyzw(placement.rotation).reshape(1, 4),
        )

    def _links(self) -> Capsules:
        mount = self.model.frame_placement("arm_link_0").translation
        joints = self.model.joint_positions()
        tool = self.model.frame_placement("tool_link").translation
        points = np.vstack([mount, joints, tool])
        starts, deltas = points[:-1], np.diff(points, axis=0)
        return Capsules(
            starts.copy(),
            np.linalg.norm(deltas, axis=1),
            np.array(LINK_RADII),
            np.array([z_to(d) for d in deltas]),
        )

    def _gripper(self, spacing: float) -> Boxes:
        tool = self.model.frame_placement("tool_link")
        rot, origin = tool.rotation, tool.translation
        y_off = max(float(spacing), 0.0) / 2 + FINGER_HALF_WIDTH
        local = np.array([[0.0, 0.0, PALM_OFFSET_Z], [0.0, y_off, 0.0], [0.0, -y_off, 0.0]])
        q = quat_xyzw(rot)
        return Boxes(
            origin + local @ rot.T,
            np.array([PALM_HALF, FINGER_HALF, FINGER_HALF]),
            np.tile(q, (3, 1)),
        )
