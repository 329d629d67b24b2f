"""The iCAT task-priority solver with activation functions (TPIK.md, Simetti & Casalino 2016).

For levels k = 1..p with ``X = J_k Q_{k-1}``, starting from ``rho_0 = 0`` and ``Q_0 = I``:

    W_k   = X X^{#,A_k,Q_{k-1}}
    Q_k   = Q_{k-1} (I - X^{#,A_k,I} X)
    rho_k = rho_{k-1} + Sat_k( Q_{k-1} X^{#,A_k,I} W_k (x_dot_k - J_k rho_{k-1}) )

and ``y_dot = rho_p`` (pseudo-inverses of :mod:`youbot_hil.control.solvers.pinv`, damped-inverse
variant).

Saturation that keeps priorities (``IcatConfig.saturation = "scale"``): each level's
contribution ``delta_k`` is scaled by the largest ``alpha_k`` in [0, 1] such that
``rho_{k-1} + alpha_k delta_k`` stays inside the velocity bounds. The budget a higher level
has used is part of ``rho_{k-1}`` and is never scaled again, so a lower level can only use
what is left: it cannot reduce a higher level's task velocity. Because ``delta_k`` lies in the
null space left by the higher levels (through ``Q_{k-1}``), scaling it does not disturb them,
and scaling keeps the direction of the level's own correction. A component already outside
its bounds (a bound that excludes 0) may move back toward the box but not further out. The
bounds can be exceeded by at most ``sat_tol``; components a level moves by less than
``delta_eps`` are ignored by the test (numerical noise of the projections). A final uniform
rescale of ``y_dot`` is deliberately NOT done: it would scale the top level as well.
Limitation: a level that would push an already saturated joint further is blocked entirely
(``alpha_k = 0``); the HQP (:mod:`youbot_hil.control.solvers.hqp`) uses the remaining budget
optimally.

Inactive rows (activation exactly 0) contribute exactly nothing and are dropped; a level whose
activations are all 0 is skipped (``Q_k = Q_{k-1}``, ``rho_k = rho_{k-1}``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.levels import (
    N_DOF,
    FloatArray,
    SolveResult,
    TaskLevel,
    VelocityBounds,
)
from youbot_hil.control.solvers import kernels

try:  # one LAPACK call per symmetric 8x8 decomposition (about half of numpy's overhead)
    from scipy.linalg import lapack as _lapack

    _dsyevd = _lapack.dsyevd
except ImportError:  # pragma: no cover - scipy ships with qpsolvers
    _dsyevd = None


_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class IcatConfig:
    """Parameters of :class:`IcatSolver`.

    Attributes:
        lambda_: maximum singular-value damping (> 0), in the squared units of the bracket.
        s_th: singular-value threshold below which damping starts (> 0).
        eta: weight of the (I - Q)^T (I - Q) term that keeps a level out of the
            directions the higher levels have taken (1..10 typical).
        saturation: "scale" (priority-preserving per-level scaling, module docstring) or
            "none" (bounds ignored by the solver).
        sat_tol: how far [SI velocity] the scaled solution may exceed a bound (rounding).
        delta_eps: a level's component smaller than this [SI velocity] is not limited.
        copy_result: if False, ``SolveResult`` holds the solver's internal buffers
            (no allocation; valid only until the next ``solve`` call).
    """

    lambda_: float = 1e-4
    s_th: float = 0.01
    eta: float = 1.0
    saturation: Literal["scale", "none"] = "scale"
    sat_tol: float = 1e-9
    delta_eps: float = 1e-12
    copy_result: bool = True

    def __post_init__(self) -> None:
        for name in ("lambda_", "s_th", "eta"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ConfigError(f"IcatConfig.{name} must be finite and > 0, got {value}")
        if not (self.sat_tol >= 0.0 and self.delta_eps >= 0.0):
            raise ConfigError("IcatConfig.sat_tol and delta_eps must be >= 0")
        if self.saturation not in ("scale", "none"):
            raise ConfigError(f"IcatConfig.saturation must be 'scale' or 'none': {self.saturation}")


class IcatSolver:
    """iCAT TPIK over a sequence of :class:`TaskLevel` (highest priority first).

    Args:
        config: solver parameters (defaults of :class:`IcatConfig`).
        n: number of system degrees of freedom (8 for the youBot: 5 arm + 3 base).
    """

    def __init__(self, config: IcatConfig | None = None, n: int = N_DOF) -> None:
        self.config = config if config is not None else IcatConfig()
        self.n = n
        self._eye = np.eye(n)
        self._rho = np.zeros(n)
        self._q_buffers: list[FloatArray] = []
        self._ratio = np.empty(n)
        self._half_pi_over_sth = 0.5 * np.pi / self.config.s_th
        self._sqrt_lambda = float(np.sqrt(self.config.lambda_))
        cfg = self.config
        self._params = kernels.icat_params(
            cfg.lambda_, cfg.s_th, cfg.eta, cfg.sat_tol, cfg.delta_eps
        )
        self._no_box = (np.zeros(n), np.zeros(n))
        self._q_stack = np.empty((0, n, n))
        self.jit = kernels.JIT_ENABLED
        """Use the compiled level kernel (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""

    def solve(
        self, levels: Sequence[TaskLevel], bounds: VelocityBounds | None = None
    ) -> SolveResult:
        """Solve the hierarchy; returns y_dot [rad/s; m/s, m/s, rad/s] and Q_k per level.

        Raises:
            SolverError: a level or the bounds do not have n columns, or the result is not
                finite.
        """
        n, cfg = self.n, self.config
        box = self._box(bounds) if cfg.saturation == "scale" else None
        rho = self._rho
        rho.fill(0.0)
        Q = self._eye
        q_is_eye = True
        projectors: list[FloatArray] = []
        with np.errstate(divide="ignore", invalid="ignore"):
            for k, level in enumerate(levels):
                if level.J.shape[1] != n:
                    raise SolverError(f"level {level.name!r}: J has {level.J.shape[1]} != {n} cols")
                Qk = self._q_buffer(k)
                if self._level_any(level, Q, q_is_eye, rho, Qk, box):
                    q_is_eye = False
                else:
                    np.copyto(Qk, Q)
                Q = Qk
                projectors.append(Qk)
        if not math.isfinite(float(rho.dot(rho))):
            raise SolverError(f"iCAT produced a non-finite y_dot: {rho}")
        if cfg.copy_result:
            return SolveResult(rho.copy(), [P.copy() for P in projectors])
        return SolveResult(rho, projectors)

    def solve_rows(
        self,
        J: FloatArray,
        xdot: FloatArray,
        A: FloatArray,
        starts: NDArray[np.int64],
        ends: NDArray[np.int64],
        bounds: VelocityBounds | None = None,
    ) -> SolveResult:
        """:meth:`solve` of the levels stored as row ranges of one stack: level k is rows
        ``starts[k]:ends[k]`` of ``J`` (rows, n), ``xdot`` and ``A`` (rows,). Same result as
        ``solve([TaskLevel(name, J[s:e], xdot[s:e], A[s:e]) ...], bounds)``; with the
        compiled kernel it is one call for the whole hierarchy (the control tick's path).
        No validation of the rows (as ``TaskLevel.trusted``); the result is checked.
        """
        n, cfg = self.n, self.config
        if not (self.jit and J.dtype is _F64 and xdot.dtype is _F64 and A.dtype is _F64):
            return self.solve(_row_levels(J, xdot, A, starts, ends), bounds)
        if J.shape[1] != n:
            raise SolverError(f"stacked levels: J has {J.shape[1]} != {n} cols")
        box = self._box(bounds) if cfg.saturation == "scale" else None
        lo, hi = box if box is not None else self._no_box
        count = len(starts)
        if self._q_stack.shape[0] < count:
            self._q_stack = np.empty((count, n, n))
        Qs = self._q_stack
        rho = self._rho
        try:
            kernels.icat_solve_rows_c(
                J, xdot, A, starts, ends, self._eye, Qs, rho, lo, hi, box is not None, self._params
            )
        except (ValueError, np.linalg.LinAlgError) as exc:  # non-finite input to eigh
            raise SolverError(f"iCAT: {exc}") from exc
        if not math.isfinite(float(rho.dot(rho))):
            raise SolverError(f"iCAT produced a non-finite y_dot: {rho}")
        if cfg.copy_result:
            return SolveResult(rho.copy(), [Qs[k].copy() for k in range(count)])
        return SolveResult(rho, [Qs[k] for k in range(count)])

    def kernel_buffers(
        self, count: int
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool] | None:
        """For a caller that runs the compiled whole-hierarchy solve inside its own kernel
        (``kernels.tpik2_reduced``): this solver's identity, projector stack (room for
        ``count`` levels), y_dot buffer, kernel parameters, and whether the bounds apply
        (saturation "scale"); None when this solver runs its numpy reference."""
        if not self.jit:
            return None
        if self._q_stack.shape[0] < count:
            self._q_stack = np.empty((count, self.n, self.n))
        return self._eye, self._q_stack, self._rho, self._params, self.config.saturation == "scale"

    def _box(self, bounds: VelocityBounds | None) -> tuple[FloatArray, FloatArray] | None:
        if bounds is None:
            return None
        if bounds.lower.shape != (self.n,):
            raise SolverError(f"velocity bounds have shape {bounds.lower.shape}, need ({self.n},)")
        return bounds.lower, bounds.upper

    def _q_buffer(self, k: int) -> FloatArray:
        while len(self._q_buffers) <= k:
            self._q_buffers.append(np.empty((self.n, self.n)))
        return self._q_buffers[k]

    def _level_any(
        self,
        level: TaskLevel,
        Q: FloatArray,
        q_is_eye: bool,
        rho: FloatArray,
        Qk: FloatArray,
        box: tuple[FloatArray, FloatArray] | None,
    ) -> bool:
        """One level through the compiled kernel when possible, else :meth:`_level`."""
        J, xdot, a = level.J, level.xdot, level.A
        if not (self.jit and J.dtype is _F64 and xdot.dtype is _F64 and a.dtype is _F64):
            return self._level(level, Q, q_is_eye, rho, Qk, box)
        lo, hi = box if box is not None else self._no_box
        try:
            return bool(
                kernels.icat_level_c(
                    J, xdot, a, Q, q_is_eye, rho, Qk, lo, hi, box is not None, self._params
                )
            )
        except (ValueError, np.linalg.LinAlgError) as exc:  # non-finite input to eigh
            raise SolverError(f"iCAT level {level.name!r}: {exc}") from exc

    def _level(
        self,
        level: TaskLevel,
        Q: FloatArray,
        q_is_eye: bool,
        rho: FloatArray,
        Qk: FloatArray,
        box: tuple[FloatArray, FloatArray] | None,
    ) -> bool:
        """One iCAT level; writes Q_k into Qk, adds the level to rho. False if inactive."""
        a = level.A
        J, xdot = level.J, level.xdot
        if not a.all():
            idx = np.flatnonzero(a)
            if idx.size == 0:
                return False
            J, xdot, a = J[idx], xdot[idx], a[idx]
        X = J if q_is_eye else J.dot(Q)
        XtA = X.T * a
        XtA2 = XtA * a  # X^T A A
        r = xdot - J.dot(rho)
        if q_is_eye:  # Q = I: the eta term vanishes and X^{#,A,Q} = X^{#,A,I} = T
            T = self._pinv_identity(X, a, XtA, XtA2)
            v = T.dot(r)
        else:
            pinv_I, v = self._pinv_pair(X, a, Q, XtA, XtA2, r)
            T = Q.dot(pinv_I)
        # delta = Q X^{#,A,I} W (xdot - J rho) with W = X X^{#,A,Q}
        delta = T.dot(X.dot(v))
        np.subtract(Q, T.dot(X), out=Qk)
        if box is None or self._inside(rho, delta, box):
            rho += delta
        else:
            rho += self._scale(rho, delta, box) * delta
        return True

    def _pinv_identity(
        self, X: FloatArray, a: FloatArray, XtA: FloatArray, XtA2: FloatArray
    ) -> FloatArray:
        """X^{#,A,I} = (X^T A X)^{#,P} X^T A A; closed form for one row (rank-1 bracket)."""
        if X.shape[0] == 1:
            nx2 = float(X[0].dot(X[0]))
            if nx2 == 0.0:
                return np.zeros_like(XtA2)
            s = a * nx2  # the only nonzero eigenvalue of a x x^T (eigenvector x/|x|)
            return np.asarray(XtA2 * self._gain(s))
        w, V = self._eigh(XtA.dot(X))
        return np.asarray((V * self._gain(w)).dot(V.T.dot(XtA2)))

    def _pinv_pair(
        self,
        X: FloatArray,
        a: FloatArray,
        Q: FloatArray,
        XtA: FloatArray,
        XtA2: FloatArray,
        r: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """(X^{#,A,I}, X^{#,A,Q} r): both brackets, one fused damping pass when m > 1."""
        M = XtA.dot(X)  # X^T A X
        IQ = self._eye - Q
        B = IQ.T.dot(IQ)
        B *= self.config.eta
        B += M
        wq, Vq = self._eigh(B)
        if X.shape[0] == 1:
            pinv_I = self._pinv_identity(X, a, XtA, XtA2)
            gq = self._gain(wq)
        else:
            wi, Vi = self._eigh(M)
            g = self._gain(np.concatenate((wq, wi)))
            gq = g[: self.n]
            pinv_I = (Vi * g[self.n :]).dot(Vi.T.dot(XtA2))
        v = Vq.dot(gq * Vq.T.dot(XtA2.dot(r)))
        return pinv_I, v

    def _eigh(self, B: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Eigendecomposition of a symmetric bracket (its SVD, up to signs)."""
        if _dsyevd is None:  # pragma: no cover
            w, V = np.linalg.eigh(B)
            return w, V
        w, V, info = _dsyevd(B.T, compute_v=1, lower=0, overwrite_a=1)
        if info != 0:
            raise SolverError(f"iCAT: eigendecomposition failed (LAPACK dsyevd info={info})")
        return w, V

    def _gain(self, w: FloatArray) -> FloatArray:
        """s/(s^2+p(s)) for eigenvalues w >= -eps of a PSD bracket (pinv.damped_gain, fused).

        Uses lambda (0.5 cos(pi s/s_th) + 0.5) = lambda cos^2(pi s/(2 s_th)) for s < s_th.
        """
        c = np.minimum(w, self.config.s_th)
        c *= self._half_pi_over_sth
        np.cos(c, out=c)
        c *= self._sqrt_lambda
        den = np.hypot(w, c)
        return np.asarray(w / den / den)

    def _inside(
        self, rho: FloatArray, delta: FloatArray, box: tuple[FloatArray, FloatArray]
    ) -> bool:
        cand = rho + delta
        return bool((cand <= box[1]).all() and (cand >= box[0]).all())

    def _scale(
        self, rho: FloatArray, delta: FloatArray, box: tuple[FloatArray, FloatArray]
    ) -> float:
        """Largest alpha in [0, 1] keeping rho + alpha delta inside the bounds (+ sat_tol)."""
        lower, upper = box
        room = np.where(delta > 0.0, upper - rho, rho - lower)
        room += self.config.sat_tol
        mag = np.abs(delta)
        ratio = self._ratio
        ratio.fill(np.inf)
        np.divide(room, mag, out=ratio, where=mag > self.config.delta_eps)
        alpha = float(ratio.min())
        return min(max(alpha, 0.0), 1.0)


def _row_levels(
    J: FloatArray,
    xdot: FloatArray,
    A: FloatArray,
    starts: NDArray[np.int64],
    ends: NDArray[np.int64],
) -> list[TaskLevel]:
    return [
        TaskLevel.trusted(f"rows {s}:{e}", J[s:e], xdot[s:e], A[s:e])
        for s, e in zip(starts.tolist(), ends.tolist(), strict=True)
    ]
