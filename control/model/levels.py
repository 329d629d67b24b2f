"""The interface between tasks and solvers: one priority level of a TPIK hierarchy.

The system velocity is ``y_dot = [q_dot (5 arm joints [rad/s]); v (base vx [m/s], vy [m/s],
wz [rad/s])]`` in R^8 for a youBot: arm block first, then the base twist expressed in the
base frame. Every task, solver and coordinator in ``control/`` uses this order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from youbot_hil.common.errors import SolverError

FloatArray = NDArray[np.float64]

ARM_DOF = 5
BASE_DOF = 3
N_DOF = ARM_DOF + BASE_DOF
ARM_SLICE = slice(0, ARM_DOF)
BASE_SLICE = slice(ARM_DOF, N_DOF)


@dataclass
class TaskLevel:
    """One priority level: the stacked rows of the tasks placed at it.

    Attributes:
        name: a label for telemetry and errors.
        J: stacked task Jacobian, shape (m, n); x_dot = J y_dot.
        xdot: stacked reference rates, shape (m,), in the tasks' units per second.
        A: diagonal of the activation matrix, shape (m,), each in [0, 1]
            (internal activation times action activation).
    """

    name: str
    J: FloatArray
    xdot: FloatArray
    A: FloatArray

    def __post_init__(self) -> None:
        m = self.xdot.shape[0] if self.xdot.ndim == 1 else -1
        if self.J.ndim != 2 or m < 0 or self.J.shape[0] != m or self.A.shape != (m,):
            raise SolverError(
                f"level {self.name!r}: shapes J {self.J.shape}, xdot {self.xdot.shape}, "
                f"A {self.A.shape} do not agree (need (m, n), (m,), (m,))"
            )
        if not (np.all(np.isfinite(self.J)) and np.all(np.isfinite(self.xdot))):
            raise SolverError(f"level {self.name!r}: non-finite Jacobian or reference rate")
        if not np.all(np.isfinite(self.A)) or np.any(self.A < 0.0) or np.any(self.A > 1.0):
            raise SolverError(f"level {self.name!r}: activations must lie in [0, 1]: {self.A}")

    @classmethod
    def trusted(cls, name: str, J: FloatArray, xdot: FloatArray, A: FloatArray) -> TaskLevel:
        """A level built without validation, for the hot path of a control tick.

        Only for arrays produced by this project's tasks (shapes fixed by construction).
        The solvers still reject a non-finite result with :class:`SolverError`, so a NaN
        that slips in here never reaches a motor.
        """
        level = cls.__new__(cls)
        level.name, level.J, level.xdot, level.A = name, J, xdot, A
        return level

    @property
    def n(self) -> int:
        """Number of columns (system degrees of freedom)."""
        return int(self.J.shape[1])


@dataclass
class VelocityBounds:
    """Hard box bounds on y_dot, lower <= y_dot <= upper, per component (SI units)."""

    lower: FloatArray
    upper: FloatArray

    def __post_init__(self) -> None:
        if self.lower.shape != self.upper.shape or self.lower.ndim != 1:
            raise SolverError("velocity bounds: lower and upper must be 1-D of equal length")
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)):
            raise SolverError("velocity bounds: NaN bound")
        if np.any(self.lower > self.upper):
            raise SolverError(f"velocity bounds: lower > upper: {self.lower} > {self.upper}")


@dataclass
class SolveResult:
    """The output of a TPIK solve.

    Attributes:
        ydot: system velocity, shape (n,), [rad/s] for joints, [m/s, m/s, rad/s] for the base.
        projectors: Q_k after each level k (iCAT; the QP gives the null-space basis
            projector of the levels solved so far), one (n, n) matrix per level.
    """

    ydot: FloatArray
    projectors: list[FloatArray] = field(default_factory=list)
