"""Regularized pseudo-inverses of the iCAT task-priority solver (TPIK.md).

Singular-value-oriented damping (Simetti & Casalino 2016): a singular value ``s_i`` below the
threshold ``s_th`` gets the damping

    p_i = lambda * (0.5 * cos(pi * s_i / s_th) + 0.5)    (s_i < s_th), else 0,

which rises smoothly from 0 at ``s_i = s_th`` to ``lambda`` at ``s_i = 0``.

Variant used here (the one of the public reference code, TPIK.md): P is applied as a *damped
inverse*, ``M^{#,P} = V diag(s_i / (s_i^2 + p_i)) U^T`` for ``M = U S V^T``. Its gain
``g(s) = s / (s^2 + p(s))`` is continuous on ``[0, inf)`` with ``g(0) = 0`` and ``g(s) = 1/s``
above the threshold, so a direction that fades out (activation -> 0) fades out of the inverse
continuously instead of jumping to ``1/lambda``.

The iCAT brackets ``X^T A X + eta (I - Q)^T (I - Q)`` are symmetric positive semi-definite, so
their SVD is their eigendecomposition ``V diag(w) V^T`` (``s_i = |w_i|``, ``U = V sign(w)``):
:func:`sym_regularized_inverse` computes exactly ``V diag(s_i/(s_i^2+p_i)) U^T`` through one
LAPACK ``dsyevd`` call, which costs about half of a general SVD on 8 x 8 matrices.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from youbot_hil.common.errors import SolverError
from youbot_hil.control.model.levels import FloatArray

DEFAULT_LAMBDA = 1e-4
DEFAULT_S_TH = 0.01


def sv_damping(
    s: FloatArray, lambda_: float = DEFAULT_LAMBDA, s_th: float = DEFAULT_S_TH
) -> FloatArray:
    """Damping p_i of singular values s_i >= 0: lambda (0.5 cos(pi s/s_th) + 0.5) below s_th."""
    c = np.cos(np.minimum(np.abs(s), s_th) * (math.pi / s_th))
    return np.asarray((0.5 * lambda_) * (1.0 + c), dtype=np.float64)


def damped_gain(
    s: FloatArray, lambda_: float = DEFAULT_LAMBDA, s_th: float = DEFAULT_S_TH
) -> FloatArray:
    """Gain s / (s^2 + p(s)) that replaces 1/s in the inverse; 0 at s = 0, 1/s above s_th.

    ``s`` may be a signed eigenvalue of a symmetric matrix: the damping uses |s| and the
    gain keeps the sign, which is the SVD-based damped inverse of that matrix.
    """
    den = s * s + sv_damping(s, lambda_, s_th)
    if lambda_ > 0.0:  # den >= min(s^2, lambda) > 0 wherever s != 0, and = lambda at s = 0
        return np.asarray(s / den)
    out = np.zeros_like(s)
    np.divide(s, den, out=out, where=den > 0.0)
    return out


def regularized_pinv(
    X: FloatArray, lambda_: float = DEFAULT_LAMBDA, s_th: float = DEFAULT_S_TH
) -> FloatArray:
    """Damped pseudo-inverse ``V diag(s_i/(s_i^2+p_i)) U^T`` of any (m, n) matrix, via one SVD."""
    U, s, Vt = np.linalg.svd(X, full_matrices=False)
    g = damped_gain(s, lambda_, s_th)
    return np.asarray((Vt.T * g) @ U.T, dtype=np.float64)


def sym_regularized_inverse(
    M: FloatArray, lambda_: float = DEFAULT_LAMBDA, s_th: float = DEFAULT_S_TH
) -> FloatArray:
    """Damped inverse of a symmetric (n, n) matrix through one eigendecomposition (= its SVD).

    Only the upper triangle of ``M`` is read. Raises SolverError if LAPACK fails.
    """
    w, V, info = lapack.dsyevd(M, compute_v=1, lower=0)
    if info != 0:
        raise SolverError(f"symmetric eigendecomposition failed (LAPACK dsyevd info={info})")
    g = damped_gain(w, lambda_, s_th)
    return np.asarray((V * g) @ V.T, dtype=np.float64)


def icat_pinv(
    X: FloatArray,
    A: FloatArray,
    Q: FloatArray | None = None,
    lambda_: float = DEFAULT_LAMBDA,
    s_th: float = DEFAULT_S_TH,
    eta: float = 1.0,
) -> FloatArray:
    """iCAT regularized pseudo-inverse ``X^{#,A,Q}`` (TPIK.md), shape (n, m).

    ``X^{#,A,Q} = (X^T A X + eta (I-Q)^T (I-Q) + V^T P V)^# X^T A A`` with the damped-inverse
    variant of the module docstring. ``A`` is the diagonal of the activation matrix, shape
    (m,); ``Q=None`` means the identity (no eta term).
    """
    XtA = X.T * A
    B = XtA @ X
    if Q is not None:
        IQ = np.eye(Q.shape[0]) - Q
        B = B + eta * (IQ.T @ IQ)
    return sym_regularized_inverse(B, lambda_, s_th) @ (XtA * A)


def icat_null_projector(
    X: FloatArray,
    A: FloatArray,
    lambda_: float = DEFAULT_LAMBDA,
    s_th: float = DEFAULT_S_TH,
) -> FloatArray:
    """``I - X^{#,A,I} X``, shape (n, n): the (activation-weighted) null-space projector of X."""
    n = X.shape[1]
    return np.eye(n) - icat_pinv(X, A, None, lambda_, s_th) @ X


def damped_range_projector(x: FloatArray, damping: float) -> FloatArray:
    """``U diag(s^2 / (s^2 + damping^2)) U^T`` of ``x = U S V^T`` (m, n): the damped
    projector onto the range of ``x``, from one (m, m) solve instead of an SVD.

    With ``M = x x^T = U S^2 U^T`` it is ``(M + damping^2 I)^-1 M`` (the two factors
    commute); ``damping > 0`` keeps the solve well posed when ``x`` loses rank.
    """
    if not damping > 0.0:
        raise SolverError(f"damping must be > 0, got {damping}")
    m = x @ x.T
    h = np.linalg.solve(m + damping * damping * np.eye(m.shape[0]), m)
    out: FloatArray = 0.5 * (h + h.T)
    return out


def achieved_range_projector(
    x: FloatArray, lambda_: float = DEFAULT_LAMBDA, s_th: float = DEFAULT_S_TH, power: float = 1.0
) -> FloatArray:
    """``X X^#`` with ``X^# = (X^T X)^{#,P} X^T`` the damped inverse of this module: the map
    from a velocity asked of a task with Jacobian ``x`` (m, n) to the part the damped solve
    delivers, ``U diag(w g(w)) U^T`` = ``U diag(w^2 / (w^2 + p(w))) U^T`` over the
    eigenvalues ``w = s^2`` of ``x x^T`` (the bracket's; ``g`` = :func:`damped_gain`).

    A direction with ``w >= s_th`` is delivered whole (1); below, the fraction falls
    continuously to 0 with ``w``: what the solver's own damping leaves of it. One (m, m)
    eigendecomposition. ``power``: the same map raised to it (0.5: its symmetric square
    root, for composing it with another projector). Raises SolverError if LAPACK fails.
    """
    m = x @ x.T
    w, u, info = lapack.dsyevd(m, compute_v=1, lower=0)
    if info != 0:
        raise SolverError(f"symmetric eigendecomposition failed (LAPACK dsyevd info={info})")
    w = np.maximum(w, 0.0)  # x x^T is PSD; round-off may leave -1e-17
    f = w * damped_gain(w, lambda_, s_th)
    if power != 1.0:
        f = np.power(f, power)
    out: FloatArray = (u * f) @ u.T
    return out


def unprojected_admissible_spectrum(
    x: FloatArray,
    damping: float,
    lambda_: float = DEFAULT_LAMBDA,
    s_th: float = DEFAULT_S_TH,
    achieved: bool = True,
) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues (ascending) and eigenvectors of ``K H K`` for ``H`` =
    :func:`damped_range_projector` of ``x`` (m, n) and ``K`` =
    :func:`achieved_range_projector` of ``x`` at ``power`` 0.5 (``achieved`` False: K = I),
    from one (m, m) eigendecomposition instead of a solve and two.

    Both are functions of the one matrix ``M = x x^T = U diag(w) U^T``: ``H = U diag(w /
    (w + damping^2)) U^T`` and ``K^2 = U diag(w g(w)) U^T``, so ``K H K = U diag(w g(w) w /
    (w + damping^2)) U^T`` (both factors increase with ``w``: ascending as ``w``). Raises
    SolverError on a damping <= 0 or a LAPACK failure."""
    if not damping > 0.0:
        raise SolverError(f"damping must be > 0, got {damping}")
    w, u, info = lapack.dsyevd(x @ x.T, compute_v=1, lower=0)
    if info != 0:
        raise SolverError(f"symmetric eigendecomposition failed (LAPACK dsyevd info={info})")
    w = np.maximum(w, 0.0)  # x x^T is PSD; round-off may leave -1e-17
    g = w / (w + damping * damping)
    if achieved:
        g *= w * damped_gain(w, lambda_, s_th)
    return g, u
