"""Grasp calibration: the tool -> object transform (an agent's ``tool_offset``) from MoCap.

With the object held, MoCap tracks the robot's base rigid body and the object's rigid body.
For each sample i the arm's forward kinematics (YoubotModel with no tool offset: the
``tool_link`` frame) at the arm angles q_i and the MoCap base pose (x, y, yaw)_i give the
world placement of the tool, W_T_i; the object's world placement is W_O_i; so

    X_i = W_T_i^-1 * W_O_i

is the offset seen by sample i. The estimate is their mean: the mean translation and the
chordal mean rotation (the sign-aligned quaternions' sum, normalised: the rotation nearest
to the mean of the rotation matrices). The spread is the largest distance [m] and angle
[rad] of any X_i from the mean. The calibration is refused when the spread exceeds
:data:`MAX_SPREAD_M` / :data:`MAX_SPREAD_RAD` (noise, a slipping grasp, a wrong rigid body)
or when the robot moved during the samples (base by more than :data:`MAX_BASE_MOTION_M` /
:data:`MAX_BASE_MOTION_RAD`, a joint by more than :data:`MAX_JOINT_MOTION_RAD`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from youbot_hil.common.errors import YoubotHilError
from youbot_hil.control.model.youbot import YoubotModel

FloatArray = NDArray[np.float64]

MAX_SPREAD_M = 0.005  # largest accepted distance of a sample's offset from the mean [m]
MAX_SPREAD_RAD = 0.03  # largest accepted angle of a sample's offset from the mean [rad]
MAX_BASE_MOTION_M = 0.005  # the base must stay within this of its mean position [m]
MAX_BASE_MOTION_RAD = 0.01  # ... and within this of its mean heading [rad]
MAX_JOINT_MOTION_RAD = 0.002  # each arm joint within this of its mean angle [rad]
MIN_SAMPLES = 1


class CalibrationError(YoubotHilError):
    """The samples do not give a trustworthy offset (the message says which bound failed)."""


@dataclass(frozen=True)
class GraspSample:
    """One simultaneous observation.

    Attributes:
        arm: the 5 arm joint angles [rad] (driver convention, as YoubotModel's q).
        base: the base pose from MoCap, (x [m], y [m], yaw [rad]) in the world.
        object_pose: the object's world placement from MoCap.
    """

    arm: tuple[float, ...]
    base: tuple[float, float, float]
    object_pose: pin.SE3


@dataclass(frozen=True)
class GraspCalibration:
    """The result.

    Attributes:
        offset: the object frame relative to the tool frame (``tool_offset``).
        samples: how many were averaged.
        spread_m / spread_rad: the largest deviation of a sample from the mean [m] / [rad].
        base_motion_m / base_motion_rad / joint_motion_rad: how far the robot moved [m, rad].
    """

    offset: pin.SE3
    samples: int
    spread_m: float
    spread_rad: float
    base_motion_m: float
    base_motion_rad: float
    joint_motion_rad: float

    def tool_offset(self) -> list[float]:
        """The offset as the config's ``tool_offset`` (x, y, z [m], qx, qy, qz, qw), qw >= 0."""
        v = [float(x) for x in pin.SE3ToXYZQUAT(self.offset)]
        if v[6] < 0.0:
            v[3:] = [-x for x in v[3:]]
        return v


def sample_offset(model: YoubotModel, sample: GraspSample) -> pin.SE3:
    """X = W_T^-1 * W_O for one sample (``model``'s tool offset is set to identity)."""
    model.set_tool_offset(pin.SE3.Identity())
    q = np.array([*sample.arm, *sample.base], dtype=float)
    model.update(q)
    return model.tool_placement().inverse() * sample.object_pose


def mean_placement(placements: Sequence[pin.SE3]) -> pin.SE3:
    """Mean translation and chordal mean rotation of ``placements`` (at least one)."""
    if not placements:
        raise CalibrationError("no samples to average")
    t = np.mean([p.translation for p in placements], axis=0)
    quats = np.array([pin.Quaternion(p.rotation).coeffs() for p in placements])  # x y z w
    ref = quats[0]
    aligned = np.where((quats @ ref)[:, None] < 0.0, -quats, quats)
    q = aligned.sum(axis=0)
    q /= np.linalg.norm(q)
    rot = pin.Quaternion(float(q[3]), float(q[0]), float(q[1]), float(q[2])).toRotationMatrix()
    return pin.SE3(rot, t)


def _angle(a: FloatArray, b: FloatArray) -> float:
    """The rotation angle between two rotation matrices [rad]."""
    c = (float(np.trace(a.T @ b)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def calibrate_grasp(
    samples: Sequence[GraspSample], model: YoubotModel | None = None, check: bool = True
) -> GraspCalibration:
    """The tool -> object offset from ``samples`` (see the module docstring).

    Args:
        samples: simultaneous arm angles, MoCap base pose and MoCap object pose.
        model: the kinematics (default: the packaged youBot model); its tool offset is reset.
        check: refuse (CalibrationError) when a documented bound is exceeded.
    """
    if len(samples) < MIN_SAMPLES:
        raise CalibrationError(f"grasp calibration needs at least {MIN_SAMPLES} sample")
    for s in samples:
        values = [*s.arm, *s.base, *pin.SE3ToXYZQUAT(s.object_pose)]
        if len(s.arm) != 5 or not all(math.isfinite(float(v)) for v in values):
            raise CalibrationError(f"a sample is not 5 arm angles and finite poses: {s}")
    model = model or YoubotModel()
    offsets = [sample_offset(model, s) for s in samples]
    mean = mean_placement(offsets)
    spread_m = max(float(np.linalg.norm(x.translation - mean.translation)) for x in offsets)
    spread_rad = max(_angle(x.rotation, mean.rotation) for x in offsets)
    arms = np.array([s.arm for s in samples], dtype=float)
    joint_motion = float(np.max(np.abs(arms - arms.mean(axis=0))))
    xy = np.array([s.base[:2] for s in samples], dtype=float)
    base_m = float(np.max(np.linalg.norm(xy - xy.mean(axis=0), axis=1)))
    yaw0 = samples[0].base[2]
    dyaw = np.array([_wrap(s.base[2] - yaw0) for s in samples])
    base_rad = float(np.max(np.abs(dyaw - dyaw.mean())))
    result = GraspCalibration(mean, len(samples), spread_m, spread_rad, base_m, base_rad,
                              joint_motion)  # fmt: skip
    if check:
        check_bounds(result)
    return result


def check_bounds(c: GraspCalibration) -> None:
    """Raise CalibrationError naming every documented bound that ``c`` exceeds."""
    bad = []
    if c.joint_motion_rad > MAX_JOINT_MOTION_RAD:
        bad.append(f"an arm joint moved {c.joint_motion_rad:.4f} rad "
                   f"(bound {MAX_JOINT_MOTION_RAD} rad)")  # fmt: skip
    if c.base_motion_m > MAX_BASE_MOTION_M or c.base_motion_rad > MAX_BASE_MOTION_RAD:
        bad.append(
            f"the base moved {c.base_motion_m * 1e3:.1f} mm / {c.base_motion_rad:.4f} rad "
            f"(bounds {MAX_BASE_MOTION_M * 1e3:.0f} mm / {MAX_BASE_MOTION_RAD} rad)"
        )
    if c.spread_m > MAX_SPREAD_M or c.spread_rad > MAX_SPREAD_RAD:
        bad.append(f"the samples' offsets spread {c.spread_m * 1e3:.1f} mm / "
                   f"{c.spread_rad:.4f} rad (bounds {MAX_SPREAD_M * 1e3:.0f} mm / "
                   f"{MAX_SPREAD_RAD} rad)")  # fmt: skip
    if bad:
        raise CalibrationError(
            "grasp calibration refused: "
            + "; ".join(bad)
            + " - hold the robot still, check the grasp and the rigid bodies"
        )
