"""The task base class: value, Jacobian, saturated reference rate, internal activation.

A task fills preallocated arrays at every :meth:`Task.update` (no allocation in steady state
where numpy allows): ``x`` (its variable, reactive tasks only), ``J`` (dim, 8) in y_dot
columns (``youbot_hil.control.model.levels``), ``xdot`` the saturated reference rate and ``a_int``
the internal activation in [0, 1] (eq. 2; 1 for equality and non-reactive tasks). The action
activation a_p (eq. 3) is applied by :meth:`Task.activation`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.levels import N_DOF, FloatArray
from youbot_hil.control.model.youbot import YoubotModel


def check_positive(name: str, **values: float) -> None:
    """Raise ConfigError unless every value is finite and > 0."""
    for key, v in values.items():
        if not (np.isfinite(v) and v > 0.0):
            raise ConfigError(f"task {name!r}: {key} must be finite and > 0, got {v}")


def saturate(v: FloatArray, limit: float) -> None:
    """Scale ``v`` in place so that its norm is at most ``limit`` (keeps its direction)."""
    n = math.sqrt(float(v.dot(v)))  # = np.linalg.norm(v), without its dispatch overhead
    if n > limit:
        v *= limit / n


class Task(ABC):
    """One control task of ``dim`` scalar rows.

    Args:
        name: unique label (telemetry, errors).
        dim: number of rows.
        gain: gamma of eq. 1 [1/s].
        max_rate: saturation of the reference rate (norm over the rows) [task units/s].
    """

    reactive: bool = True

    def __init__(self, name: str, dim: int, gain: float = 1.0, max_rate: float = 1.0) -> None:
        check_positive(name, gain=gain, max_rate=max_rate)
        if dim < 1:
            raise ConfigError(f"task {name!r}: dim must be >= 1, got {dim}")
        self.name = name
        self.dim = dim
        self.gain = float(gain)
        self.max_rate = float(max_rate)
        self.x = np.zeros(dim)
        self.J: FloatArray = np.zeros((dim, N_DOF))
        self.xdot: FloatArray = np.zeros(dim)
        self.a_int: FloatArray = np.ones(dim)

    @abstractmethod
    def update(self, model: YoubotModel) -> None:
        """Refresh x, J, xdot and a_int from the model's current kinematics."""

    def activation(self, a_p: float) -> FloatArray:
        """Total activation a_int * a_p per row (eq. 3)."""
        out: FloatArray = self.a_int * a_p
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, dim={self.dim})"
