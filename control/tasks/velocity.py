"""Velocity-level tasks: vehicle velocity constraint, cooperative tool velocity, base
velocity limits and the final damping level."""

from __future__ import annotations

import math

import numpy as np

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.model.activation import bell_into
from youbot_hil.control.model.levels import BASE_DOF, BASE_SLICE, N_DOF, FloatArray
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.base import Task


def _finite(name: str, v: FloatArray, size: int) -> FloatArray:
    arr = np.asarray(v, dtype=float)
    # one dot product tests finiteness; an overflow to inf falls back to the exact test
    if arr.shape != (size,) or (
        not math.isfinite(float(arr.dot(arr))) and not np.all(np.isfinite(arr))
    ):
        raise CommandError(f"task {name!r}: need {size} finite values, got {v!r}")
    return arr


class VehicleVelocityTask(Task):
    """Non-reactive, top of TPIK2: base twist = the measured one. J = [0 I3].

    Call :meth:`set_measured` with the measured base twist [vx m/s, vy m/s, wz rad/s]
    (base frame) before each TPIK2 solve.
    """

    reactive = False

    def __init__(self, name: str = "vehicle_velocity") -> None:
        super().__init__(name, BASE_DOF)
        self.J[:, BASE_SLICE] = np.eye(BASE_DOF)

    def set_measured(self, twist: FloatArray) -> None:
        """Measured base twist [m/s, m/s, rad/s] in the base frame."""
        self.xdot[:] = _finite(self.name, twist, BASE_DOF)

    def update(self, model: YoubotModel) -> None:
        return


class CooperativeVelocityTask(Task):
    """Non-reactive, top of the cooperative action A_c: J = J_tool, reference x_tilde.

    x_tilde [m/s; rad/s] is the feasible cooperative tool velocity (LOCAL_WORLD_ALIGNED,
    world axes, like :meth:`YoubotModel.tool_jacobian`) from the coordinator.
    """

    reactive = False

    def __init__(self, name: str = "cooperative_velocity") -> None:
        super().__init__(name, 6)

    def set_velocity(self, x_tilde: FloatArray) -> None:
        """The cooperative tool velocity [m/s (3); rad/s (3)], world axes."""
        self.xdot[:] = _finite(self.name, x_tilde, 6)

    def update(self, model: YoubotModel) -> None:
        model.tool_jacobian_into(self.J)


class BaseVelocityLimitTask(Task):
    """|v_j| < v_max_j for the base twist components (inequality, velocity level).

    x is the last base twist command (fed by :meth:`observe`). A row activates as |v_j|
    rises from v_max_j - band_j to v_max_j and then asks v_j = sign(v_j) (v_max_j - band_j):
    it caps the base twist smoothly. Defaults: 0.5 m/s, 0.5 m/s, 1.0 rad/s (the youBot
    reaches ~0.8 m/s), bands 0.1 m/s, 0.1 m/s, 0.2 rad/s.
    """

    def __init__(
        self,
        name: str = "base_velocity_limit",
        v_max: FloatArray | None = None,
        band: FloatArray | None = None,
    ) -> None:
        super().__init__(name, BASE_DOF)
        self.v_max = np.array([0.5, 0.5, 1.0]) if v_max is None else np.asarray(v_max, float)
        self.band = np.array([0.1, 0.1, 0.2]) if band is None else np.asarray(band, float)
        if np.any(self.band <= 0.0) or np.any(self.band >= self.v_max):
            raise ConfigError(
                f"task {name!r}: need 0 < band < v_max, got {self.band}, {self.v_max}"
            )
        self.J[:, BASE_SLICE] = np.eye(BASE_DOF)
        self._v = np.zeros(BASE_DOF)
        self._start = self.v_max - self.band
        self._inv = 1.0 / self.band
        self._abs = np.zeros(BASE_DOF)
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernel (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""

    def observe(self, twist: FloatArray) -> None:
        """The last commanded (or measured) base twist [m/s, m/s, rad/s]."""
        self._v[:] = _finite(self.name, twist, BASE_DOF)

    def update(self, model: YoubotModel) -> None:
        if self.jit:
            kernels.base_limit_rows_c(
                self._v, self._start, self._inv, self.x, self.xdot, self.a_int
            )
            return
        self.x[:] = self._v
        np.abs(self._v, out=self._abs)
        bell_into(self._abs, self._start, self._inv, self.a_int)
        np.multiply(np.sign(self._v), self._start, out=self.xdot)


class DampingTask(Task):
    """Final level: J = I, x_dot = 0 -> the minimal-norm solution of what is left.

    Args:
        weights: activation per y_dot component in [0, 1] (default all 1).
    """

    reactive = False

    def __init__(self, name: str = "damping", weights: FloatArray | None = None) -> None:
        super().__init__(name, N_DOF)
        self.J[:] = np.eye(N_DOF)
        if weights is not None:
            self.a_int[:] = np.clip(np.asarray(weights, float), 0.0, 1.0)

    def update(self, model: YoubotModel) -> None:
        return
