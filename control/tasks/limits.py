"""Arm joint limits (inequality per joint) and arm preferred shape (equality)."""

from __future__ import annotations

import numpy as np

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.activation import bell_into
from youbot_hil.control.model.levels import ARM_DOF, FloatArray
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.base import Task, check_positive


class JointLimitsTask(Task):
    """q_j > lower_j + margin and q_j < upper_j - margin for the 5 arm joints.

    Each row is active (a -> 1) as q_j enters the band of width ``band`` next to its
    margin-shrunk limit; its reference drives q_j back to the inner edge of the band.

    Args:
        lower, upper: real joint limits [rad], shape (5,) (e.g. YoubotModel.arm_lower).
        margin: kept inside the real limits [rad]. band: activation band [rad].
        gain: [1/s]. max_rate: [rad/s] per joint.
    """

    def __init__(
        self,
        lower: FloatArray,
        upper: FloatArray,
        name: str = "joint_limits",
        margin: float = 0.05,
        band: float = 0.15,
        gain: float = 2.0,
        max_rate: float = 0.5,
    ) -> None:
        super().__init__(name, ARM_DOF, gain, max_rate)
        check_positive(name, margin=margin, band=band)
        self.lo = np.asarray(lower, dtype=float) + margin
        self.hi = np.asarray(upper, dtype=float) - margin
        if np.any(self.hi - self.lo <= 2.0 * band):
            raise ConfigError(
                f"task {name!r}: margin/band leave no free range: {self.lo}..{self.hi}"
            )
        self.band = float(band)
        self.J[:, :ARM_DOF] = np.eye(ARM_DOF)
        self._inv = np.full(ARM_DOF, 1.0 / band)
        self._lo_in = self.lo + band  # inner edges of the bands: the targets
        self._hi_in = self.hi - band
        self._a_hi = np.zeros(ARM_DOF)
        self._par = np.array([self.gain, self.max_rate])
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernel (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""

    def update(self, model: YoubotModel) -> None:
        q = model.q_view[:ARM_DOF]
        if self.jit:
            kernels.joint_limit_rows_c(
                q, self._lo_in, self._hi_in, self._inv, self._par, self.x, self.xdot, self.a_int
            )
            return
        self.x[:] = q
        if (q >= self._lo_in).all() and (q <= self._hi_in).all():  # all outside the bands
            self.a_int[:] = 0.0
            self.xdot[:] = 0.0
            return
        bell_into(q, self._lo_in, -self._inv, self.a_int)  # decreasing on [lo, lo + band]
        bell_into(q, self._hi_in, self._inv, self._a_hi)  # increasing on [hi - band, hi]
        near_lo = self.a_int > 0.0
        self.a_int += self._a_hi
        np.subtract(np.where(near_lo, self._lo_in, self._hi_in), q, out=self.xdot)
        _scale_clip(self.xdot, self.gain, self.max_rate)


class ArmShapeTask(Task):
    """Arm preferred shape: q_arm -> q_pref (equality, low priority).

    Args:
        preferred: preferred arm angles [rad], shape (5,). gain [1/s]. max_rate [rad/s].
        weights: per joint activation in [0, 1] (0 leaves a joint free), default all 1.
    """

    def __init__(
        self,
        preferred: FloatArray,
        name: str = "arm_shape",
        gain: float = 0.5,
        max_rate: float = 0.3,
        weights: FloatArray | None = None,
    ) -> None:
        super().__init__(name, ARM_DOF, gain, max_rate)
        self.preferred = np.asarray(preferred, dtype=float).copy()
        if self.preferred.shape != (ARM_DOF,):
            raise ConfigError(f"task {name!r}: preferred shape needs 5 angles")
        if weights is not None:
            self.a_int[:] = np.clip(weights, 0.0, 1.0)
        self.J[:, :ARM_DOF] = np.eye(ARM_DOF)
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernel (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""

    def update(self, model: YoubotModel) -> None:
        if self.jit:
            q = model.q_view[:ARM_DOF]
            kernels.rate_rows_c(q, self.preferred, self.gain, self.max_rate, self.x, self.xdot)
            return
        self.x[:] = model.q_view[:ARM_DOF]
        np.subtract(self.preferred, self.x, out=self.xdot)
        _scale_clip(self.xdot, self.gain, self.max_rate)


def _scale_clip(v: FloatArray, gain: float, limit: float) -> None:
    """v = clip(gain v, -limit, limit) in place."""
    v *= gain
    np.minimum(v, limit, out=v)
    np.maximum(v, -limit, out=v)
