"""Hierarchical QP TPIK (TPIK.md): level by level through qpsolvers with PIQP.

Level k solves, over the freedom the levels above left,

    minimise  ||A_k (x_dot_k - J_k y)||^2 + damping ||y||^2
    s.t.      the rows of the levels above keep their achieved values,
              lower <= y <= upper   (hard bounds from VelocityBounds),

with ``y = y_prev + Z z``: ``Z`` (n x r, orthonormal) spans the null space of the stacked,
activation-weighted rows of the levels solved so far, so "keep the achieved values" is exact by
construction (no equality constraints, always feasible) and the QP is in r <= n variables with
the bounds as ``[Z; -Z] z <= [upper - y; y - lower]``. After each level the rows
``A_k J_k Z`` (singular values above ``rank_tol``) are locked by shrinking ``Z``.

The solve is lexicographic: any row with activation > 0 is, once optimised, kept, however small
its activation; so unlike iCAT the HQP is not continuous as an activation leaves 0 (that is
the reason iCAT exists). It respects the bounds exactly (within the solver tolerance; the final
y_dot is clipped into the box when it is within ``bound_tol`` of it), where iCAT only scales.

Fast path (``HqpConfig.fast_path``): the level's unconstrained minimiser is computed in closed
form first; if it lies inside the bounds it IS the QP's optimum (convex problem), and PIQP is
only called when a bound would be violated. A level whose activations are all zero is skipped.

The damping term is only a tie-breaker: among a level's optimal solutions PIQP picks one to
its tolerance, not exactly the least-norm one. End the hierarchy with the damping level of
TPIK.md (J = I, x_dot = 0) for a unique, least-norm answer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import qpsolvers
from qpsolvers.exceptions import QPError

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.levels import (
    N_DOF,
    FloatArray,
    SolveResult,
    TaskLevel,
    VelocityBounds,
)

PRIMAL_INFEASIBILITY_EPS = 1e-14
"""PIQP's primal infeasibility test (its default 1e-8). Every level's QP is feasible by
construction (z = 0 keeps y_dot inside the box, to the slack), yet on an ill-conditioned
level (cond H ~ 2e9) with y_dot on a face PIQP's default declared it infeasible, twice;
tightened, it converges there (a random case of tests/test_solvers_agree.py: seed 1531)."""


@dataclass(frozen=True)
class HqpConfig:
    """Parameters of :class:`HqpSolver`.

    Attributes:
        damping: weight of ``||y||^2`` in every level's objective (> 0), which makes each QP
            strictly convex and picks the least-norm solution among equals.
        rank_tol: singular values of a level's weighted rows below this are not locked.
        fast_path: try the closed-form unconstrained optimum before calling PIQP.
        eps_abs: PIQP absolute tolerance.
        bound_tol: largest bound violation [SI velocity] accepted from PIQP (then clipped);
            a larger one raises SolverError.
        qp_slack: margin [SI velocity] added to each level's bound slack so the QP keeps a
            strict interior when y_dot already sits on a bound (PIQP otherwise may stall on
            a degenerate face); violations stay below levels * qp_slack, then clipped. A
            stalled solve is retried once with 100 x qp_slack (at most bound_tol / 10) and a
            looser tolerance.
    """

    damping: float = 1e-8
    rank_tol: float = 1e-9
    fast_path: bool = True
    eps_abs: float = 1e-9
    bound_tol: float = 1e-6
    qp_slack: float = 1e-8

    def __post_init__(self) -> None:
        for name in ("damping", "rank_tol", "eps_abs", "bound_tol"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"HqpConfig.{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.qp_slack) and 0.0 <= self.qp_slack < self.bound_tol):
            raise ConfigError(f"HqpConfig.qp_slack must be in [0, bound_tol): {self.qp_slack}")


class HqpSolver:
    """Strict-priority hierarchical QP over a sequence of :class:`TaskLevel`.

    Args:
        config: solver parameters (defaults of :class:`HqpConfig`).
        n: number of system degrees of freedom (8 for the youBot: 5 arm + 3 base).
    """

    def __init__(self, config: HqpConfig | None = None, n: int = N_DOF) -> None:
        self.config = config if config is not None else HqpConfig()
        self.n = n
        self.qp_calls = 0  # number of PIQP solves so far (telemetry, tests)

    def solve(
        self, levels: Sequence[TaskLevel], bounds: VelocityBounds | None = None
    ) -> SolveResult:
        """Solve the hierarchy; y_dot [rad/s; m/s, m/s, rad/s] and Z Z^T after each level.

        Raises:
            SolverError: wrong shapes, PIQP failure, non-finite or out-of-bounds result.
        """
        n = self.n
        box = self._box(bounds)
        y = np.zeros(n) if box is None else np.clip(np.zeros(n), box[0], box[1])
        Z = np.eye(n)
        P = np.eye(n)
        projectors: list[FloatArray] = []
        for level in levels:
            if level.J.shape[1] != n:
                raise SolverError(f"level {level.name!r}: J has {level.J.shape[1]} != {n} cols")
            on = level.A > 0.0
            if Z.shape[1] > 0 and on.any():
                a = level.A[on]
                Jw = level.J[on] * a[:, None]
                b = a * (level.xdot[on] - level.J[on].dot(y))
                JZ = Jw.dot(Z)
                y = y + Z.dot(self._level_step(level.name, JZ, b, Z, y, box))
                Z = self._shrink(Z, JZ)
                P = Z.dot(Z.T)
            projectors.append(P)
        return SolveResult(self._checked(y, box), projectors)

    def _box(self, bounds: VelocityBounds | None) -> tuple[FloatArray, FloatArray] | None:
        if bounds is None:
            return None
        if bounds.lower.shape != (self.n,):
            raise SolverError(f"velocity bounds have shape {bounds.lower.shape}, need ({self.n},)")
        if not (np.isfinite(bounds.lower).any() or np.isfinite(bounds.upper).any()):
            return None
        return bounds.lower, bounds.upper

    def _level_step(
        self,
        name: str,
        JZ: FloatArray,
        b: FloatArray,
        Z: FloatArray,
        y: FloatArray,
        box: tuple[FloatArray, FloatArray] | None,
    ) -> FloatArray:
        """z minimising ||b - JZ z||^2 + damping ||y + Z z||^2 within the bounds."""
        eps = self.config.damping
        H = JZ.T.dot(JZ)
        H[np.diag_indices_from(H)] += eps
        g = eps * Z.T.dot(y) - JZ.T.dot(b)
        if box is None or self.config.fast_path:
            z = np.linalg.solve(H, -g)
            if box is None or self._inside(y + Z.dot(z), box):
                return np.asarray(z)
        return self._qp(name, H, g, Z, y, box)

    @staticmethod
    def _inside(y: FloatArray, box: tuple[FloatArray, FloatArray]) -> bool:
        return bool((y <= box[1]).all() and (y >= box[0]).all())

    def _qp(
        self,
        name: str,
        H: FloatArray,
        g: FloatArray,
        Z: FloatArray,
        y: FloatArray,
        box: tuple[FloatArray, FloatArray],
    ) -> FloatArray:
        lower, upper = box
        up, lo = np.isfinite(upper), np.isfinite(lower)
        G = np.vstack((Z[up], -Z[lo]))
        # y is feasible up to solver tolerance: clip the slack so z = 0 stays feasible, and
        # widen it by qp_slack so the feasible set keeps an interior
        h = np.maximum(np.concatenate((upper[up] - y[up], y[lo] - lower[lo])), 0.0)
        cfg = self.config
        # second try on a stall: a wider interior, a looser tolerance, more iterations
        retry_slack = min(100.0 * cfg.qp_slack, 0.1 * cfg.bound_tol)
        attempts = ((cfg.qp_slack, cfg.eps_abs, 250), (retry_slack, 1e2 * cfg.eps_abs, 1000))
        for slack, eps, iters in attempts:
            self.qp_calls += 1
            try:
                z = qpsolvers.solve_qp(
                    H, g, G, h + slack, solver="piqp", eps_abs=eps, eps_rel=0.0, max_iter=iters,
                    eps_primal_inf=PRIMAL_INFEASIBILITY_EPS,
                )  # fmt: skip
            except (QPError, ValueError) as exc:
                raise SolverError(f"HQP level {name!r}: PIQP raised {exc}") from exc
            if z is not None and np.all(np.isfinite(z)):
                return np.asarray(z, dtype=np.float64)
        raise SolverError(f"HQP level {name!r}: PIQP found no solution (twice, last {z})")

    def _shrink(self, Z: FloatArray, JZ: FloatArray) -> FloatArray:
        """Null-space basis of the rows just locked, inside the current basis Z."""
        _, s, Vt = np.linalg.svd(JZ, full_matrices=True)
        rank = int(np.count_nonzero(s > self.config.rank_tol))
        return np.asarray(Z.dot(Vt[rank:].T))

    def _checked(self, y: FloatArray, box: tuple[FloatArray, FloatArray] | None) -> FloatArray:
        if not np.all(np.isfinite(y)):
            raise SolverError(f"HQP produced a non-finite y_dot: {y}")
        if box is None:
            return y
        lower, upper = box
        excess = float(max(np.max(y - upper), np.max(lower - y)))
        if excess > self.config.bound_tol:
            raise SolverError(f"HQP result leaves the bounds by {excess:.3g}: {y}")
        return np.asarray(np.clip(y, lower, upper))
