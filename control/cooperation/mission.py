"""The group mission of the coordinator: object goal, desired object velocity, goal test.

The desired object velocity x_dot_d is a saturated proportional law on the object's pose
error, all in the world frame: linear part ``k_lin (p_goal - p)``, angular part
``k_ang log3(R_goal R^T)`` (Pinocchio), each saturated in norm so its direction is kept.
Quaternions are ``(x, y, z, w)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from youbot_hil.common.errors import CommandError, ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MissionConfig:
    """The object's goal and the law that drives it there.

    Attributes:
        goal_position: object frame origin at the goal, world [m].
        goal_quaternion: object orientation at the goal, (x, y, z, w).
        gain_linear: proportional gain on position error [1/s].
        gain_angular: proportional gain on orientation error [1/s].
        max_linear_speed: saturation of the linear velocity norm [m/s].
        max_angular_speed: saturation of the angular velocity norm [rad/s].
        position_tolerance_m: the goal is reached within this distance [m] ...
        orientation_tolerance_rad: ... and this angle [rad].
    """

    goal_position: tuple[float, float, float]
    goal_quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    gain_linear: float = 0.5
    gain_angular: float = 0.5
    max_linear_speed: float = 0.1
    max_angular_speed: float = 0.2
    position_tolerance_m: float = 0.01
    orientation_tolerance_rad: float = 0.02

    def __post_init__(self) -> None:
        values = [*self.goal_position, *self.goal_quaternion]
        if len(self.goal_position) != 3 or len(self.goal_quaternion) != 4:
            raise ConfigError("goal needs a position (3) and a quaternion (x, y, z, w)")
        if not np.all(np.isfinite(values)):
            raise ConfigError(f"goal must be finite, got {values}")
        if not np.linalg.norm(self.goal_quaternion) > 0.5:
            raise ConfigError(f"goal quaternion {self.goal_quaternion} is not a unit quaternion")
        for name in (
            "gain_linear",
            "gain_angular",
            "max_linear_speed",
            "max_angular_speed",
            "position_tolerance_m",
            "orientation_tolerance_rad",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"mission {name} must be a positive number, got {value}")


def rotation(quaternion: ArrayLike) -> FloatArray:
    """The rotation matrix of a quaternion (x, y, z, w); CommandError when not finite/zero."""
    q = np.asarray(quaternion, dtype=np.float64)
    norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
    if not (np.isfinite(norm) and norm > 1e-6):
        raise CommandError(f"quaternion {q.tolist()} is not a finite non-zero (x, y, z, w)")
    xyzquat = np.concatenate([np.zeros(3), q / norm])
    out: FloatArray = np.array(pin.XYZQUATToSE3(xyzquat).rotation)
    return out


def pose_error(
    position: ArrayLike, quaternion: ArrayLike, mission: MissionConfig
) -> tuple[FloatArray, FloatArray]:
    """(goal - position [m], log3(R_goal R^T) [rad]), both in the world frame."""
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise CommandError(f"object position {p.tolist()} is not a finite 3-vector")
    e_pos = np.asarray(mission.goal_position, dtype=np.float64) - p
    r_err = rotation(mission.goal_quaternion) @ rotation(quaternion).T
    e_rot: FloatArray = np.array(pin.log3(r_err))
    return e_pos, e_rot


def _saturate(v: FloatArray, limit: float) -> FloatArray:
    norm = float(np.linalg.norm(v))
    return v if norm <= limit else v * (limit / norm)


def desired_velocity(
    position: ArrayLike, quaternion: ArrayLike, mission: MissionConfig
) -> FloatArray:
    """x_dot_d (6,) [m/s, rad/s] toward the goal, saturated in linear and angular norm."""
    e_pos, e_rot = pose_error(position, quaternion, mission)
    linear = _saturate(mission.gain_linear * e_pos, mission.max_linear_speed)
    angular = _saturate(mission.gain_angular * e_rot, mission.max_angular_speed)
    return np.concatenate([linear, angular])


def goal_reached(position: ArrayLike, quaternion: ArrayLike, mission: MissionConfig) -> bool:
    """True when within both tolerances of the goal."""
    e_pos, e_rot = pose_error(position, quaternion, mission)
    return bool(
        np.linalg.norm(e_pos) <= mission.position_tolerance_m
        and np.linalg.norm(e_rot) <= mission.orientation_tolerance_rad
    )


def mean_pose(
    positions: Sequence[ArrayLike], quaternions: Sequence[ArrayLike]
) -> tuple[FloatArray, FloatArray, float]:
    """The agents' object pose estimates fused: (mean position, mean quaternion, spread [m]).

    The quaternions are sign-aligned to the first before averaging (fine for estimates of
    one rigid object, which agree to a few degrees). ``spread`` is the largest distance of
    an estimate from the mean position.
    """
    ps = np.array([np.asarray(p, dtype=np.float64) for p in positions])
    qs = np.array([np.asarray(q, dtype=np.float64) for q in quaternions])
    if ps.ndim != 2 or ps.shape[1] != 3 or qs.shape != (len(ps), 4) or len(ps) == 0:
        raise CommandError(f"pose estimates of shapes {ps.shape}, {qs.shape}")
    if not (np.all(np.isfinite(ps)) and np.all(np.isfinite(qs))):
        raise CommandError("NaN or inf in the object pose estimates")
    signs = np.where(qs @ qs[0] < 0, -1.0, 1.0)
    q = np.sum(qs * signs[:, None], axis=0)
    norm = float(np.linalg.norm(q))
    if norm < 1e-6:
        raise CommandError("object orientation estimates cancel out")
    p = np.mean(ps, axis=0)
    spread = float(np.max(np.linalg.norm(ps - p, axis=1)))
    return p, q / norm, spread


def pose_disagreement(
    positions: Sequence[ArrayLike], quaternions: Sequence[ArrayLike]
) -> tuple[float, float]:
    """The largest pairwise disagreement of the agents' object pose estimates: distance
    between two position estimates [m] and rotation angle between two orientation
    estimates [rad] (sign of each quaternion ignored)."""
    ps = np.array([np.asarray(p, dtype=np.float64) for p in positions])
    qs = np.array([np.asarray(q, dtype=np.float64) for q in quaternions])
    if ps.ndim != 2 or ps.shape[1] != 3 or qs.shape != (len(ps), 4) or len(ps) == 0:
        raise CommandError(f"pose estimates of shapes {ps.shape}, {qs.shape}")
    if not (np.all(np.isfinite(ps)) and np.all(np.isfinite(qs))):
        raise CommandError("NaN or inf in the object pose estimates")
    norms = np.linalg.norm(qs, axis=1)
    if np.any(norms < 1e-6):
        raise CommandError("an object orientation estimate is not a rotation")
    qs = qs / norms[:, None]
    distance = float(np.max(np.linalg.norm(ps[:, None, :] - ps[None, :, :], axis=2)))
    dots = np.clip(np.abs(qs @ qs.T), 0.0, 1.0)
    angle = float(2.0 * np.arccos(np.min(dots)))
    return distance, angle
