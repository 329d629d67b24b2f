"""The youBot kinematic model: a thin wrapper over Pinocchio on the packaged URDF.

Conventions (used by every task and solver in ``control/``):

* Configuration ``q = [q_arm (5) [rad]; base x [m], base y [m], base yaw [rad]]`` in R^8:
  arm joint angles in the KUKA driver convention (0 at the mechanical stop, limits of the
  driver, see ``youbot.urdf``), then the base pose in the world (MoCap) frame.
* System velocity ``y_dot = [q_dot (5) [rad/s]; vx [m/s], vy [m/s], wz [rad/s]]`` with the
  base twist expressed in the BASE frame (x forward, y left), as the mecanum kinematics
  produce it (see ``youbot_hil.control.model.levels``).
* Pinocchio's own order is ``q_pin = v_pin = [x, y, yaw, q_arm]`` with the base velocity in
  WORLD axes; this module maps between the two. Base columns of every Jacobian are
  ``J_pin[:, :3] @ blkdiag(R(yaw), 1)``, so ``J @ y_dot`` is the true world velocity.
* Every Jacobian is LOCAL_WORLD_ALIGNED: rows ``[v (3) [m/s]; omega (3) [rad/s]]`` = the
  velocity of the frame's origin and its angular velocity, both in world axes.

Call :meth:`YoubotModel.update` once per control step (one ``computeJointJacobians`` and
one ``updateFramePlacements``); every query after it reads the cached kinematics.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from youbot_hil.common.errors import ModelError
from youbot_hil.control.model.levels import ARM_DOF, N_DOF, FloatArray

ARM_JOINTS: tuple[str, ...] = tuple(f"arm_joint_{i}" for i in range(1, 6))
BASE_JOINTS: tuple[str, ...] = ("base_x", "base_y", "base_yaw")
FINGER_JOINTS: tuple[str, ...] = ("gripper_finger_joint_l", "gripper_finger_joint_r")
FINGER_TRAVEL = 0.0115  # [m] per finger
TOOL_LINK = "tool_link"
TOOL_FRAME = "tool"
BASE_LENGTH = 0.58  # [m] along x (user manual)
BASE_WIDTH = 0.376  # [m] along y
BASE_BOTTOM_Z = 0.014  # [m] height of the base box bottom above the floor

READY_POSE = (2.95, 1.5, -0.55, 0.54, 2.92)  # [rad] elbow bent ~115 deg, tool ahead

# q (ours) -> q_pin: q_pin = q[_PIN_FROM_OURS]
_PIN_FROM_OURS = np.array([5, 6, 7, 0, 1, 2, 3, 4])


class Segment(NamedTuple):
    """A link segment between two frame origins, rigidly attached to one body.

    Attributes:
        start: start point in world [m], shape (3,).
        end: end point in world [m], shape (3,).
        joint: index of the arm joint (0..4) whose child body carries the segment.
    """

    start: FloatArray
    end: FloatArray
    joint: int


def default_urdf_path() -> Path:
    """Path of the packaged ``control/model/youbot.urdf``."""
    return Path(str(resources.files("youbot_hil.control.model").joinpath("youbot.urdf")))


class YoubotModel:
    """Pinocchio youBot model with a configurable tool frame.

    Args:
        urdf_path: URDF file; default the packaged one.
        tool_offset: placement of the ``tool`` frame relative to ``tool_link`` (the grasp
            point between the finger pads); e.g. the object frame when grasping.
        gripper_opening: finger position [m] each, 0 .. 0.0115, locked in the model.
    """

    def __init__(
        self,
        urdf_path: str | Path | None = None,
        tool_offset: pin.SE3 | None = None,
        gripper_opening: float = 0.0,
    ) -> None:
        if not 0.0 <= gripper_opening <= FINGER_TRAVEL:
            raise ModelError(f"gripper opening {gripper_opening} m outside 0..{FINGER_TRAVEL}")
        path = Path(urdf_path) if urdf_path is not None else default_urdf_path()
        if not path.is_file():
            raise ModelError(f"URDF not found: {path}")
        self.model: pin.Model = self._build(path, gripper_opening)
        names = [str(n) for n in self.model.names]
        for name in (*BASE_JOINTS, *ARM_JOINTS):
            if name not in names:
                raise ModelError(f"URDF {path} lacks joint {name!r}; joints: {names}")
        self._arm_jids = [self.model.getJointId(n) for n in ARM_JOINTS]
        self._yaw_jid = self.model.getJointId("base_yaw")
        self.body_columns: NDArray[np.int64] = np.array(
            [self._support_columns(j) for j in (*self._arm_jids, self._yaw_jid)], dtype=np.int64
        )
        """Per body (arm joints 0..4, base 5): how many leading Pinocchio velocity columns
        move it (the chain is serial: base x, y, yaw, then arm joints 1..5)."""
        self.arm_lower_view: FloatArray = np.array(self.model.lowerPositionLimit[3:], dtype=float)
        self.arm_upper_view: FloatArray = np.array(self.model.upperPositionLimit[3:], dtype=float)
        self.arm_lower_view.flags.writeable = False
        self.arm_upper_view.flags.writeable = False
        parent = self.model.frames[self.model.getFrameId(TOOL_LINK)]
        placement = parent.placement * (
            tool_offset if tool_offset is not None else pin.SE3.Identity()
        )
        self.tool_frame_id: int = self.model.addFrame(
            pin.Frame(TOOL_FRAME, parent.parentJoint, placement, pin.FrameType.OP_FRAME)
        )
        self._tool_link_placement = parent.placement.copy()
        self.data: pin.Data = self.model.createData()
        self._scratch: pin.Data = self.model.createData()
        self._q = np.zeros(N_DOF)
        self._q_view = self._q.view()
        self._q_view.flags.writeable = False
        self._q_pin = np.zeros(N_DOF)
        self._base_map = np.eye(3)
        self._joint_pos = np.zeros((ARM_DOF + 1, 3))  # 5 arm joint frames + tool origin
        self._body_jac = np.zeros(
            (ARM_DOF + 1, 6, N_DOF)
        )  # arm joints 1..5, base (Pinocchio order)
        self._body_org = np.zeros((ARM_DOF + 1, 3))
        self._body_valid = False
        self._joint_pos_valid = False
        self._tool_valid = False
        self._tool_jac = np.zeros((6, N_DOF))
        self._q_key = b""  # the bytes of the last updated q
        self.update(self.neutral())

    def _support_columns(self, jid: int) -> int:
        cols = sorted(self.model.joints[j].idx_v for j in self.model.supports[jid] if j > 0)
        if cols != list(range(len(cols))):
            raise ModelError(f"joint {jid}: support columns {cols} are not a leading block")
        return len(cols)

    @staticmethod
    def _build(path: Path, opening: float) -> pin.Model:
        full = pin.buildModelFromUrdf(str(path))
        lock = [full.getJointId(n) for n in FINGER_JOINTS if full.existJointName(n)]
        if not lock:
            return full
        q_ref = pin.neutral(full)
        for jid in lock:
            q_ref[full.joints[jid].idx_q] = opening
        return pin.buildReducedModel(full, lock, q_ref)

    # --- limits ------------------------------------------------------------------------
    @property
    def arm_lower(self) -> FloatArray:
        """Arm joint lower position limits [rad], shape (5,) (a copy)."""
        return self.arm_lower_view.copy()

    @property
    def arm_upper(self) -> FloatArray:
        """Arm joint upper position limits [rad], shape (5,) (a copy)."""
        return self.arm_upper_view.copy()

    @property
    def velocity_limit(self) -> FloatArray:
        """Velocity limits from the URDF in y_dot order, shape (8,) [rad/s, m/s, rad/s]."""
        v = np.asarray(self.model.velocityLimit, dtype=float)
        return np.concatenate([v[3:], v[:3]])

    def neutral(self) -> FloatArray:
        """The ready pose (READY_POSE, well inside the limits, far from singularities) with
        the base at the world origin: q, shape (8,)."""
        q = np.zeros(N_DOF)
        q[:ARM_DOF] = READY_POSE
        return q

    # --- tool frame ----------------------------------------------------------------------
    def set_tool_offset(self, offset: pin.SE3) -> None:
        """Move the ``tool`` frame to ``offset`` relative to ``tool_link`` (takes effect now)."""
        self.model.frames[self.tool_frame_id].placement = self._tool_link_placement * offset
        pin.updateFramePlacement(self.model, self.data, self.tool_frame_id)
        self._joint_pos_valid = False
        self._body_valid = False
        self._tool_valid = False

    # --- configuration ---------------------------------------------------------------------
    @property
    def q(self) -> FloatArray:
        """Configuration of the last :meth:`update` (a copy), shape (8,)."""
        return self._q.copy()

    @property
    def q_view(self) -> FloatArray:
        """Read-only view of the configuration of the last :meth:`update` (no copy)."""
        return self._q_view

    def to_pinocchio(self, q: FloatArray) -> FloatArray:
        """Our q = [arm; x, y, yaw] -> Pinocchio's q = [x, y, yaw; arm]."""
        out: FloatArray = np.asarray(q, dtype=float)[_PIN_FROM_OURS]
        return out

    def update(self, q: FloatArray) -> None:
        """Run the kinematics at configuration ``q`` (shape (8,)); all queries then read it.

        A ``q`` bit-identical to the last one's changes nothing and costs no kinematics
        (a base tick asks for the same configuration up to three times: the cooperation
        report, its TPIK1 and the cooperative TPIK1)."""
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        if key == self._q_key and q.shape == (N_DOF,):  # (the last q was validated)
            return
        # one dot product tests finiteness (an overflow to inf falls back to the exact test)
        if q.shape != (N_DOF,) or (
            not math.isfinite(float(q.dot(q))) and not np.all(np.isfinite(q))
        ):
            raise ModelError(f"configuration must be 8 finite values [arm 5; x, y, yaw]: {q}")
        self._q_key = b""  # set again once the kinematics below are done
        self._q[:] = q
        np.take(q, _PIN_FROM_OURS, out=self._q_pin)
        yaw = float(q[7])
        c, s = math.cos(yaw), math.sin(yaw)
        self._base_map[0, 0] = c
        self._base_map[0, 1] = -s
        self._base_map[1, 0] = s
        self._base_map[1, 1] = c
        pin.computeJointJacobians(self.model, self.data, self._q_pin)
        pin.updateFramePlacements(self.model, self.data)
        self._q_key = key
        self._joint_pos_valid = False
        self._body_valid = False
        self._tool_valid = False

    def _to_ydot(self, j_pin: FloatArray) -> FloatArray:
        out = np.empty_like(j_pin)
        out[:, :ARM_DOF] = j_pin[:, 3:]
        np.matmul(j_pin[:, :3], self._base_map, out=out[:, ARM_DOF:])
        return out

    # --- frames ------------------------------------------------------------------------------
    def frame_placement(self, name: str) -> pin.SE3:
        """World placement of a named frame (a copy)."""
        if not self.model.existFrame(name):
            valid = [f.name for f in self.model.frames]
            raise ModelError(f"unknown frame {name!r}; frames: {valid}")
        return self.data.oMf[self.model.getFrameId(name)].copy()

    def tool_placement(self) -> pin.SE3:
        """World placement of the tool frame (a copy)."""
        return self.data.oMf[self.tool_frame_id].copy()

    def tool_rotation(self) -> FloatArray:
        """World rotation of the tool frame (3, 3): a read-only view, valid until the next
        :meth:`update`."""
        rot: FloatArray = self.data.oMf[self.tool_frame_id].rotation
        return rot

    def tool_jacobian(self) -> FloatArray:
        """Tool frame Jacobian (6, 8), LOCAL_WORLD_ALIGNED, y_dot columns (a new array)."""
        return self._to_ydot(self._tool_jac_pin())

    def tool_jacobian_into(self, out: FloatArray) -> None:
        """:meth:`tool_jacobian` written into ``out`` (6, 8) (no allocation)."""
        j = self._tool_jac_pin()
        out[:, :ARM_DOF] = j[:, 3:]
        np.matmul(j[:, :3], self._base_map, out=out[:, ARM_DOF:])

    def _tool_jac_pin(self) -> FloatArray:
        """The tool frame LWA Jacobian in Pinocchio columns, cached per update (read only)."""
        if not self._tool_valid:
            self._tool_jac = pin.getFrameJacobian(
                self.model, self.data, self.tool_frame_id, pin.LOCAL_WORLD_ALIGNED
            )
            self._tool_valid = True
        return self._tool_jac

    def chain_points(self) -> FloatArray:
        """World positions [m] of the 5 arm joint frames then the tool frame origin,
        shape (6, 3): a cached read-only array, valid until the next :meth:`update`."""
        if not self._joint_pos_valid:
            pts = self._joint_pos
            pts.flags.writeable = True
            omi = self.data.oMi
            for i, jid in enumerate(self._arm_jids):
                pts[i] = omi[jid].translation
            pts[ARM_DOF] = self.data.oMf[self.tool_frame_id].translation
            pts.flags.writeable = False
            self._joint_pos_valid = True
        return self._joint_pos

    def joint_positions(self) -> FloatArray:
        """World positions of the 5 arm joint frames [m], shape (5, 3) (a copy)."""
        return self.chain_points()[:ARM_DOF].copy()

    def joint_jacobian(self, i: int) -> FloatArray:
        """Jacobian (6, 8) of arm joint frame ``i`` (0..4), LOCAL_WORLD_ALIGNED, y_dot columns."""
        j = pin.getJointJacobian(self.model, self.data, self._arm_jids[i], pin.LOCAL_WORLD_ALIGNED)
        return self._to_ydot(j)

    def point_jacobian(self, joint: int, point: FloatArray) -> FloatArray:
        """Position Jacobian (3, 8) of a world point rigidly attached to a body.

        Args:
            joint: arm joint index 0..4 (the point moves with that joint's child link),
                or -1 for the base.
            point: the point in world coordinates [m], shape (3,).
        """
        jid = self._yaw_jid if joint < 0 else self._arm_jids[joint]
        j = pin.getJointJacobian(self.model, self.data, jid, pin.LOCAL_WORLD_ALIGNED)
        r = np.asarray(point, dtype=float) - self.data.oMi[jid].translation
        lin = j[:3] - np.cross(r[:, None], j[3:], axis=0)
        return self._to_ydot(lin)

    def point_normal_jacobian(
        self, joint: int, point: FloatArray, normal: FloatArray
    ) -> FloatArray:
        """Row n^T J_pos(p) (8,) of a world point p rigidly attached to a body, along n.

        Same body convention as :meth:`point_jacobian`. Uses v_p = v_o + omega x r, so
        n . v_p = n^T J_v + (r x n)^T J_omega (r = p - o): one Pinocchio Jacobian, no cross
        product of matrices.
        """
        jid = self._yaw_jid if joint < 0 else self._arm_jids[joint]
        j = pin.getJointJacobian(self.model, self.data, jid, pin.LOCAL_WORLD_ALIGNED)
        o = self.data.oMi[jid].translation
        r0, r1, r2 = point[0] - o[0], point[1] - o[1], point[2] - o[2]
        n0, n1, n2 = normal[0], normal[1], normal[2]
        w = np.array([n0, n1, n2, r1 * n2 - r2 * n1, r2 * n0 - r0 * n2, r0 * n1 - r1 * n0])
        row_pin = w @ j
        out = np.empty(N_DOF)
        out[:ARM_DOF] = row_pin[3:]
        out[ARM_DOF:] = row_pin[:3] @ self._base_map
        return out

    def _bodies(self) -> tuple[FloatArray, FloatArray]:
        """Cached joint Jacobians (Pinocchio columns, LWA) and origins of the 5 arm joints
        and the base (index 5), computed once per update on first use."""
        if not self._body_valid:
            for k, jid in enumerate([*self._arm_jids, self._yaw_jid]):
                self._body_jac[k] = pin.getJointJacobian(
                    self.model, self.data, jid, pin.LOCAL_WORLD_ALIGNED
                )
                self._body_org[k] = self.data.oMi[jid].translation
            self._body_valid = True
        return self._body_jac, self._body_org

    def spatial_jacobian(self) -> FloatArray:
        """The WORLD-frame joint Jacobian of the last update (Pinocchio's ``data.J``, (6, 8),
        PINOCCHIO columns [x, y, yaw; arm]; a view, do not modify). For a point p of a body
        whose joints are the first ``body_columns[b]`` columns, n . v_p = [n; p x n]^T J
        over those columns (rows [v (3); omega (3)]: v is the velocity of the body point at
        the world origin)."""
        j: FloatArray = self.data.J
        return j

    def body_jacobians(self) -> tuple[FloatArray, FloatArray]:
        """LWA joint Jacobians in PINOCCHIO columns [x, y, yaw; arm] of the 5 arm joints and
        the base (index 5), shape (6, 6, 8), and their origins [m] (6, 3): cached arrays,
        valid until the next :meth:`update` (do not modify). Map base columns with
        :meth:`base_map`."""
        return self._bodies()

    def base_map(self) -> FloatArray:
        """blkdiag(R(yaw), 1) (3, 3) of the last update: base columns of a Pinocchio
        Jacobian times it give the y_dot base columns (a view, do not modify)."""
        return self._base_map

    def points_normal_jacobian(
        self, bodies: NDArray[np.int64], points: FloatArray, normals: FloatArray
    ) -> FloatArray:
        """Rows n_k^T J_pos(p_k), shape (k, 8), for many points at once (vectorized
        :meth:`point_normal_jacobian`; bodies as there: 0..4 arm, -1 base)."""
        jac, org = self._bodies()
        idx = np.where(bodies < 0, ARM_DOF, bodies)
        r = points - org[idx]
        n = normals
        w = np.empty((len(idx), 6))
        w[:, :3] = n
        w[:, 3] = r[:, 1] * n[:, 2] - r[:, 2] * n[:, 1]
        w[:, 4] = r[:, 2] * n[:, 0] - r[:, 0] * n[:, 2]
        w[:, 5] = r[:, 0] * n[:, 1] - r[:, 1] * n[:, 0]
        rows: FloatArray = np.einsum("ki,kij->kj", w, jac[idx])
        out = np.empty_like(rows)
        out[:, :ARM_DOF] = rows[:, 3:]
        np.matmul(rows[:, :3], self._base_map, out=out[:, ARM_DOF:])
        return out

    def link_segments(self) -> list[Segment]:
        """The 5 arm link segments: J1-J2, J2-J3, J3-J4, J4-J5, J5-tool (world) [m]."""
        p = self.chain_points()
        return [Segment(p[i].copy(), p[i + 1].copy(), i) for i in range(ARM_DOF)]

    def base_rotation2(self) -> FloatArray:
        """The 2x2 base-to-world rotation R(yaw) of the last update (a view, do not modify)."""
        out: FloatArray = self._base_map[:2, :2]
        return out

    def base_footprint_points(self) -> FloatArray:
        """World positions [m] of the 4 base corners at the box bottom, shape (4, 3).

        Order: front-left, front-right, back-left, back-right.
        """
        half = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * [BASE_LENGTH / 2, BASE_WIDTH / 2]
        rot = self._base_map[:2, :2]
        out = np.empty((4, 3))
        out[:, :2] = self._q[ARM_DOF : ARM_DOF + 2] + half @ rot.T
        out[:, 2] = BASE_BOTTOM_Z
        return out

    # --- manipulability ------------------------------------------------------------------------
    def manipulability(self) -> float:
        """Arm manipulability mu = sqrt(det(Jp Jp^T)) of the tool position w.r.t. the 5 arm
        joints (the base is left out: it would hide the arm's own singularities) [m^3]."""
        return _mu(self._tool_jac_pin())

    def manipulability_gradient(self, step: float = 1e-6) -> tuple[float, FloatArray]:
        """mu and d mu / d y_dot (shape (8,); the base columns are zero).

        Central differences of the Pinocchio manipulability over the 5 arm joints, on a
        scratch ``Data`` (the cached kinematics are untouched). ``step`` [rad].
        """
        scratch = self._scratch
        qp = self._q_pin.copy()
        grad = np.zeros(N_DOF)
        for k in range(ARM_DOF):
            qp[3 + k] += step
            hi = self._mu_at(scratch, qp)
            qp[3 + k] -= 2.0 * step
            lo = self._mu_at(scratch, qp)
            qp[3 + k] += step
            grad[k] = (hi - lo) / (2.0 * step)
        return self.manipulability(), grad

    def _mu_at(self, data: pin.Data, q_pin: FloatArray) -> float:
        pin.computeJointJacobians(self.model, data, q_pin)
        return _mu(
            pin.getFrameJacobian(self.model, data, self.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
        )


def _mu(j_pin: FloatArray) -> float:
    jp = j_pin[:3, 3:]
    (a, b, c), (_, e, f), (_, _, i) = (jp @ jp.T).tolist()  # symmetric 3x3 Gram matrix
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    return math.sqrt(max(det, 0.0))
