"""Compiled (numba) kernels of the control hot path, with the pure-numpy code as reference.

The 250 Hz TPIK2 step is dominated by Python/numpy call overhead on tiny arrays (8 x 8 and
smaller), not by arithmetic. These kernels do the same computations as the numpy reference
implementations (``IcatSolver._level`` in :mod:`youbot_hil.control.solvers.icat`, ``ObstacleTask``
in
:mod:`youbot_hil.control.tasks.obstacle`) in explicit loops compiled by numba, so that one call
replaces ~25 numpy calls. The eigendecompositions are LAPACK ``dsyevd`` in both (numba's
``np.linalg.eigh``), so the results agree to floating-point noise (property tests in
``tests/test_kernels.py``).

JIT is used when numba is importable and the environment variable ``YOUBOT_HIL_NO_JIT`` is not
``1``; otherwise :data:`JIT_ENABLED` is False and the callers use their numpy reference code.
Compiled code is cached on disk (``cache=True``: in ``NUMBA_CACHE_DIR`` when set, the
installed service's ``/var/cache/youbot-hil/numba``, else next to this module in
``__pycache__``; :func:`_compile` copes with neither being writable); the
first call of each signature compiles (seconds) or loads the cache (milliseconds): call
:func:`youbot_hil.control.jit.warmup` before enabling motors so that no control tick pays for
it. This module imports no task: the task kernels are warmed up from ``jit``, which builds the
real task objects so that every signature (layouts included) is the one a tick uses.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from youbot_hil.control.model.levels import FloatArray

_numba: Any
try:
    import numba as _numba  # type: ignore[import-untyped, no-redef, unused-ignore]
except ImportError:  # pragma: no cover - numba is optional
    _numba = None

JIT_ENABLED: bool = _numba is not None and os.environ.get("YOUBOT_HIL_NO_JIT", "") != "1"
"""True when the compiled kernels are used (numba importable and YOUBOT_HIL_NO_JIT != 1)."""

F = TypeVar("F", bound=Callable[..., Any])

# layout of the iCAT parameter vector
P_SQRT_LAMBDA, P_HALF_PI_OVER_STH, P_STH, P_ETA, P_SAT_TOL, P_DELTA_EPS = range(6)


COMPILED: list[Any] = []
"""The numba dispatchers of this module, in definition order (cache inspection)."""
CACHE_PROBLEM: str | None = None
"""Why compiled code cannot be cached on disk (no writable place), or None."""


def _compile(fn: F) -> F:
    """numba.njit(cache=True) of ``fn`` when JIT is enabled, else ``fn`` itself (Python).

    numba caches in ``NUMBA_CACHE_DIR`` when set, else next to this module, else in the
    user's cache directory. On a read-only install with none of them writable (a systemd
    unit with ``ProtectSystem=strict``), ``cache=True`` would fail at import ("no locator
    available"): the kernel is then compiled without a disk cache and
    :data:`CACHE_PROBLEM` says why (``jit.warmup`` reports it).
    """
    global CACHE_PROBLEM  # noqa: PLW0603 - one module-level fact, set while defining kernels
    if not JIT_ENABLED:
        return fn
    try:
        dispatcher = _numba.njit(cache=True, nogil=True, fastmath=False)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        CACHE_PROBLEM = (
            f"no writable cache directory ({exc}); set NUMBA_CACHE_DIR to a directory the "
            "process may write"
        )
        dispatcher = _numba.njit(cache=False, nogil=True, fastmath=False)(fn)
    COMPILED.append(dispatcher)
    return cast(F, dispatcher)


def cache_paths() -> list[str]:
    """The on-disk index files of the compiled kernels' cache (empty when not cached)."""
    paths: list[str] = []
    for dispatcher in COMPILED:
        cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
        index = getattr(cache_file, "_index_path", None)
        if isinstance(index, str):
            paths.append(index)
    return paths


def cache_is_warm() -> bool:
    """True when every kernel has a cache index on disk (a start then loads, not compiles).

    Approximate: an index written by an older version of this file is found, and numba
    then recompiles the kernel it no longer matches.
    """
    paths = cache_paths()
    return (
        CACHE_PROBLEM is None
        and len(paths) == len(COMPILED)
        and all(os.path.exists(p) for p in paths)
    )


def _gain(w: float, p: FloatArray) -> float:
    """s/(s^2 + lambda cos^2(pi min(s, s_th)/(2 s_th))), as ``IcatSolver._gain``."""
    c = math.cos(min(w, p[P_STH]) * p[P_HALF_PI_OVER_STH]) * p[P_SQRT_LAMBDA]
    den = math.hypot(w, c)
    return w / den / den


_gain_c = _compile(_gain)


JACOBI_MAX_N = 6
"""Symmetric matrices up to this size are diagonalised by cyclic Jacobi rotations in the
kernel (about 3x faster than a LAPACK call on 5 x 5); larger ones by LAPACK dsyevd."""


def _jacobi_eigh(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues w and eigenvectors V (columns) of the symmetric M (cyclic Jacobi).

    Converges quadratically; stops when the off-diagonal mass is below 1e-36 of the
    diagonal's (eigenvalues accurate to rounding, V orthonormal to rounding).
    """
    n = M.shape[0]
    A = np.empty((n, n))
    for i in range(n):  # symmetrised from the lower triangle, as LAPACK's uplo="L"
        for j in range(i + 1):
            A[i, j] = M[i, j]
            A[j, i] = M[i, j]
    Vt = np.eye(n)
    for _ in range(60):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += A[p, p] * A[p, p]
            for q in range(p + 1, n):
                off += A[p, q] * A[p, q]
        if off == 0.0 or off <= 1e-36 * diag:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                _rotate_c(A, Vt, p, q)
    w = np.empty(n)
    for i in range(n):
        w[i] = A[i, i]
    return w, Vt.T.copy()


def _rotate(A: FloatArray, Vt: FloatArray, p: int, q: int) -> None:
    """One Jacobi rotation zeroing A[p, q] (A symmetric, updated in full; Vt rows)."""
    apq = A[p, q]
    if apq == 0.0:
        return
    app = A[p, p]
    aqq = A[q, q]
    theta = (aqq - app) / (2.0 * apq)
    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
    if theta < 0.0:
        t = -t
    c = 1.0 / math.sqrt(t * t + 1.0)
    s = t * c
    A[p, p] = app - t * apq
    A[q, q] = aqq + t * apq
    A[p, q] = 0.0
    A[q, p] = 0.0
    n = A.shape[0]
    for k in range(n):
        if k != p and k != q:  # noqa: PLR1714 (numba loop)
            akp = A[p, k]
            akq = A[q, k]
            new_p = c * akp - s * akq
            new_q = s * akp + c * akq
            A[p, k] = new_p
            A[k, p] = new_p
            A[q, k] = new_q
            A[k, q] = new_q
    for k in range(n):
        vp = Vt[p, k]
        vq = Vt[q, k]
        Vt[p, k] = c * vp - s * vq
        Vt[q, k] = s * vp + c * vq


_rotate_c = _compile(_rotate)
_jacobi_eigh_c = _compile(_jacobi_eigh)


def _sym_eigh(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(w, V) of the symmetric M: Jacobi up to JACOBI_MAX_N, else LAPACK."""
    if M.shape[0] <= JACOBI_MAX_N:
        return _jacobi_eigh_c(M)
    w, V = np.linalg.eigh(M)
    return w, V


_sym_eigh_c = _compile(_sym_eigh)


def _cholesky(M: FloatArray, shift: float, L: FloatArray) -> bool:
    """Lower Cholesky factor of M - shift I (lower triangle of M read) into L; False if
    M - shift I is not positive definite (then L is garbage)."""
    n = M.shape[0]
    for j in range(n):
        d = M[j, j] - shift
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        ljj = math.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, n):
            t = M[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / ljj
    return True


_cholesky_c = _compile(_cholesky)


def _cholesky_solve(L: FloatArray, R: FloatArray) -> FloatArray:
    """(L L^T)^-1 R for the lower factor L (n, n) and R (n, m)."""
    n, m = R.shape
    out = np.empty((n, m))
    for c in range(m):
        for i in range(n):  # L y = r
            t = R[i, c]
            for k in range(i):
                t -= L[i, k] * out[k, c]
            out[i, c] = t / L[i, i]
        for i in range(n - 1, -1, -1):  # L^T x = y
            t = out[i, c]
            for k in range(i + 1, n):
                t -= L[k, i] * out[k, c]
            out[i, c] = t / L[i, i]
    return out


_cholesky_solve_c = _compile(_cholesky_solve)


def _matmul(A: FloatArray, B: FloatArray) -> FloatArray:
    """A B for small dense matrices (explicit loops: no BLAS call overhead)."""
    n, k_dim = A.shape
    m = B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(k_dim):
                s += A[i, k] * B[k, j]
            out[i, j] = s
    return out


_matmul_c = _compile(_matmul)


def _matvec(A: FloatArray, x: FloatArray) -> FloatArray:
    """A x for a small dense matrix."""
    n, m = A.shape
    out = np.zeros(n)
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += A[i, j] * x[j]
        out[i] = s
    return out


_matvec_c = _compile(_matvec)


def _damped_apply(M: FloatArray, R: FloatArray, p: FloatArray) -> FloatArray:
    """V diag(g(w)) V^T R for the symmetric (n, n) M = V diag(w) V^T, R (n, m).

    When every eigenvalue is >= s_th (Cholesky of M - s_th I succeeds) there is no damping
    (g(w) = 1/w), so this is M^-1 R, solved by Cholesky; otherwise by the eigenvectors.
    """
    n, m = R.shape
    L = np.zeros((n, n))
    if _cholesky_c(M, p[P_STH], L):
        _cholesky_c(M, 0.0, L)  # M itself is then positive definite too
        return _cholesky_solve_c(L, R)
    w, V = _sym_eigh_c(M)
    Y = np.zeros((n, m))
    for k in range(n):
        g = _gain_c(w[k], p)
        for j in range(m):
            s = 0.0
            for i in range(n):
                s += V[i, k] * R[i, j]
            Y[k, j] = s * g
    return _matmul_c(V, Y)


_damped_apply_c = _compile(_damped_apply)


def _pinv_identity(
    X: FloatArray, a: FloatArray, M: FloatArray, XtA2: FloatArray, p: FloatArray
) -> FloatArray:
    """X^{#,A,I} (n, m): closed form for one row, else through eigh(X^T A X)."""
    m, n = X.shape
    if m == 1:
        nx2 = 0.0
        for j in range(n):
            nx2 += X[0, j] * X[0, j]
        out = np.zeros((n, 1))
        if nx2 == 0.0:
            return out
        g = _gain_c(a[0] * nx2, p)
        for j in range(n):
            out[j, 0] = XtA2[j, 0] * g
        return out
    return _damped_apply_c(M, XtA2, p)


_pinv_identity_c = _compile(_pinv_identity)


def _scale_into(
    rho: FloatArray, delta: FloatArray, lower: FloatArray, upper: FloatArray, p: FloatArray
) -> None:
    """rho += alpha delta, alpha the largest in [0, 1] keeping rho inside the box (+ sat_tol)."""
    n = rho.shape[0]
    inside = True
    for j in range(n):
        c = rho[j] + delta[j]
        if not (c <= upper[j] and c >= lower[j]):
            inside = False
            break
    if inside:
        for j in range(n):
            rho[j] += delta[j]
        return
    alpha = math.inf
    for j in range(n):
        mag = abs(delta[j])
        if mag > p[P_DELTA_EPS]:
            room = upper[j] - rho[j] if delta[j] > 0.0 else rho[j] - lower[j]
            alpha = min(alpha, (room + p[P_SAT_TOL]) / mag)
    alpha = min(max(alpha, 0.0), 1.0)
    for j in range(n):
        rho[j] += alpha * delta[j]


_scale_into_c = _compile(_scale_into)


def icat_level(
    J: FloatArray,
    xdot: FloatArray,
    a: FloatArray,
    Q: FloatArray,
    q_is_eye: bool,
    rho: FloatArray,
    Qk: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    use_box: bool,
    p: FloatArray,
) -> bool:
    """One iCAT level (same maths as ``IcatSolver._level``): writes Q_k into ``Qk`` and adds
    the (saturated) level contribution to ``rho``. Returns False (nothing written) if every
    activation is 0. ``p`` is the parameter vector (``P_*`` indices)."""
    m_all, n = J.shape
    idx = np.empty(m_all, np.int64)
    m = 0
    for i in range(m_all):
        if a[i] != 0.0:
            idx[m] = i
            m += 1
    if m == 0:
        return False
    X = np.zeros((m, n))
    av = np.zeros(m)
    r = np.zeros(m)
    for ii in range(m):
        i = idx[ii]
        av[ii] = a[i]
        s = xdot[i]
        for j in range(n):
            s -= J[i, j] * rho[j]
        r[ii] = s
        if q_is_eye:
            for j in range(n):
                X[ii, j] = J[i, j]
        else:
            for j in range(n):
                t = 0.0
                for k in range(n):
                    t += J[i, k] * Q[k, j]
                X[ii, j] = t
    XtA2 = np.zeros((n, m))
    M = np.zeros((n, n))
    for ii in range(m):
        for j in range(n):
            xa = X[ii, j] * av[ii]
            XtA2[j, ii] = xa * av[ii]
            for k in range(n):
                M[j, k] += xa * X[ii, k]
    pinv_i = _pinv_identity_c(X, av, M, XtA2, p)
    if q_is_eye:  # X^{#,A,Q} = X^{#,A,I} = T
        T = pinv_i
        v = _matvec_c(T, r)
    else:
        B = M.copy()
        eta = p[P_ETA]
        for j in range(n):
            for k in range(n):
                s = 0.0
                for i in range(n):
                    s += ((1.0 if i == j else 0.0) - Q[i, j]) * ((1.0 if i == k else 0.0) - Q[i, k])
                B[j, k] += eta * s
        u = _matvec_c(XtA2, r).reshape((n, 1))
        v = _damped_apply_c(B, u, p)[:, 0].copy()
        T = _matmul_c(Q, pinv_i)
    delta = _matvec_c(T, _matvec_c(X, v))
    TX = _matmul_c(T, X)
    for j in range(n):
        for k in range(n):
            Qk[j, k] = Q[j, k] - TX[j, k]
    if use_box:
        _scale_into_c(rho, delta, lower, upper, p)
    else:
        for j in range(n):
            rho[j] += delta[j]
    return True


icat_level_c = _compile(icat_level)


def icat_params(
    lambda_: float, s_th: float, eta: float, sat_tol: float, delta_eps: float
) -> FloatArray:
    """The parameter vector of :func:`icat_level`."""
    p = np.zeros(6)
    p[P_SQRT_LAMBDA] = math.sqrt(lambda_)
    p[P_HALF_PI_OVER_STH] = 0.5 * math.pi / s_th
    p[P_STH] = s_th
    p[P_ETA] = eta
    p[P_SAT_TOL] = sat_tol
    p[P_DELTA_EPS] = delta_eps
    return p


def warm_icat(complete: bool = False) -> None:
    """Compile (or load from the cache) the iCAT kernel signatures a control tick uses: the
    whole-hierarchy solve on C-contiguous stacks (TPIK1's 8 columns and TPIK2's 5 share
    it). ``complete``: also the per-level kernel of ``IcatSolver.solve`` and the strided
    layouts a caller of the solver's API may pass (install time: ``youbot-hil warmup``)."""
    p = icat_params(1e-4, 1e-3, 1.0, 1e-9, 1e-12)
    xd, act = np.ones(3), np.ones(3)
    rows = np.array([0, 1], dtype=np.int64), np.array([1, 3], dtype=np.int64)
    for n in (8, 5):
        stack = np.eye(8)[:3, :n].copy()
        full = np.zeros((3, 8))
        full[:, :n] = stack
        views = (stack, full[:, :n]) if complete else (stack,)  # C-contiguous, strided
        for J in views:
            Q = np.eye(n)
            Qk = np.empty((n, n))
            rho = np.zeros(n)
            lo, hi = -np.ones(n), np.ones(n)
            if complete:
                for eye in (True, False):
                    for box in (True, False):
                        icat_level_c(J, xd, act, Q, eye, rho, Qk, lo, hi, box, p)
            Qs = np.empty((2, n, n))
            for box in (True, False):
                icat_solve_rows_c(J, xd, act, *rows, Q, Qs, rho, lo, hi, box, p)
    _warm_tpik2(p)


def _warm_tpik2(p: FloatArray) -> None:
    """:func:`tpik2_reduced` on the array types ``VehicleArmController`` passes (the model's
    configuration is a read-only view)."""
    rows, na = 4, 5
    J = np.zeros((rows, 8))
    J[:, :na] = np.eye(rows, na)
    xd, act = np.ones(rows), np.ones(rows)
    starts, ends = np.array([0, 2], dtype=np.int64), np.array([2, 4], dtype=np.int64)
    keep = np.ones(rows, dtype=np.int64)
    q_store = np.zeros(8)
    q = q_store.view()
    q.flags.writeable = False
    limits = np.stack([-np.ones(na), np.ones(na)])
    v, prior, now = np.zeros(3), np.zeros(na), np.full(na, 0.5)
    for use_prior in (True, False):
        tpik2_reduced_c(
            J, xd, act, starts, ends, keep, keep.astype(np.float64), v, prior, use_prior,
            q, limits, 10.0, 1.5, now, np.full(na, 0.01), True, True, np.eye(na),
            np.empty((2, na, na)), np.zeros(na), p, np.zeros((rows, na)), np.zeros(rows),
            np.zeros((2, na)), np.zeros((2, na)), np.zeros((rows, na)), np.zeros(rows),
            np.zeros((2, na)), 0, 2, np.zeros(8), np.zeros(na),
        )  # fmt: skip


def obstacle_rows(
    chain: FloatArray,
    centers: FloatArray,
    families: NDArray[np.int64],
    base: FloatArray,
    hi: FloatArray,
    par: FloatArray,
    points: FloatArray,
    d: FloatArray,
    x: FloatArray,
    xdot: FloatArray,
    a_int: FloatArray,
    J: FloatArray,
) -> int:
    """Narrow phase of ``ObstacleTask.update`` without the Jacobians; returns the number
    of active rows (0: every row beyond its band, xdot = hi - x unscaled, a = 0).

    ``families`` = (joints, links, base) flags; ``base`` = (x, y, cos yaw, sin yaw, half
    length, half width, bottom z); ``par`` = (gain, max_rate, -1 / delta).
    """
    per = points.shape[0] // centers.shape[0]
    for k in range(centers.shape[0]):
        r = k * per
        c0, c1, c2 = centers[k, 0], centers[k, 1], centers[k, 2]
        if families[0]:
            for i in range(5):
                for j in range(3):
                    points[r + i, j] = chain[i, j]
            r += 5
        if families[1]:
            for i in range(5):
                ab0 = chain[i + 1, 0] - chain[i, 0]
                ab1 = chain[i + 1, 1] - chain[i, 1]
                ab2 = chain[i + 1, 2] - chain[i, 2]
                den = max(ab0 * ab0 + ab1 * ab1 + ab2 * ab2, 1e-12)
                s = (c0 - chain[i, 0]) * ab0 + (c1 - chain[i, 1]) * ab1 + (c2 - chain[i, 2]) * ab2
                s = max(min(s / den, 1.0), 0.0)
                points[r + i, 0] = chain[i, 0] + s * ab0
                points[r + i, 1] = chain[i, 1] + s * ab1
                points[r + i, 2] = chain[i, 2] + s * ab2
            r += 5
        if families[2]:
            bx, by, cs, sn = base[0], base[1], base[2], base[3]
            dx, dy = c0 - bx, c1 - by
            lx = min(max(cs * dx + sn * dy, -base[4]), base[4])
            ly = min(max(-sn * dx + cs * dy, -base[5]), base[5])
            points[r, 0] = bx + cs * lx - sn * ly
            points[r, 1] = by + sn * lx + cs * ly
            points[r, 2] = base[6]
    rows = points.shape[0]
    any_in = False
    for i in range(rows):
        k = i // per
        s = 0.0
        for j in range(3):
            d[i, j] = points[i, j] - centers[k, j]
            s += d[i, j] * d[i, j]
        x[i] = math.sqrt(s)
        xdot[i] = hi[i] - x[i]
        if xdot[i] > 0.0:
            any_in = True
        for j in range(J.shape[1]):
            J[i, j] = 0.0
    if not any_in:
        for i in range(rows):
            a_int[i] = 0.0
        return 0
    active = 0
    gain, rate, inv = par[0], par[1], par[2]
    for i in range(rows):
        u = min(max((x[i] - hi[i]) * inv, 0.0), 1.0)
        a_int[i] = 0.5 * (1.0 - math.cos(math.pi * u))
        xdot[i] = max(min(xdot[i] * gain, rate), -rate)
        if a_int[i] > 0.0:
            active += 1
    return active


obstacle_rows_c = _compile(obstacle_rows)


def obstacle_jacobian(
    bodies: NDArray[np.int64],
    points: FloatArray,
    d: FloatArray,
    x: FloatArray,
    a_int: FloatArray,
    jw: FloatArray,
    ncols: NDArray[np.int64],
    base_map: FloatArray,
    J: FloatArray,
) -> None:
    """Rows n^T J_pos(p) of the active obstacle rows (``YoubotModel.points_normal_jacobian``)
    from the WORLD-frame Jacobian ``jw`` (6, 8) in Pinocchio columns: n . v_p =
    [n; p x n]^T jw over the ``ncols[b]`` leading columns that move body b (arm joints 0..4,
    base 5; ``YoubotModel.body_columns``); ``base_map`` the 3x3 base-twist map."""
    w = np.empty(6)
    nv = jw.shape[1]
    row = np.zeros(nv)
    na = nv - 3
    for i in range(points.shape[0]):
        if not a_int[i] > 0.0:
            continue
        b = bodies[i] if bodies[i] >= 0 else 5
        dist = max(x[i], 1e-9)
        n0, n1, n2 = d[i, 0] / dist, d[i, 1] / dist, d[i, 2] / dist
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        w[0], w[1], w[2] = n0, n1, n2
        w[3] = p1 * n2 - p2 * n1
        w[4] = p2 * n0 - p0 * n2
        w[5] = p0 * n1 - p1 * n0
        for j in range(nv):
            s = 0.0
            if j < ncols[b]:
                for k in range(6):
                    s += w[k] * jw[k, j]
            row[j] = s
        for j in range(na):
            J[i, j] = row[3 + j]
        for j in range(3):
            J[i, na + j] = (
                row[0] * base_map[0, j] + row[1] * base_map[1, j] + row[2] * base_map[2, j]
            )


obstacle_jacobian_c = _compile(obstacle_jacobian)


def object_rows(
    rot: FloatArray,
    t: FloatArray,
    capsule: bool,
    geom: FloatArray,
    centers: FloatArray,
    hi: FloatArray,
    par: FloatArray,
    points: FloatArray,
    d: FloatArray,
    dist: FloatArray,
    x: FloatArray,
    xdot: FloatArray,
    a_int: FloatArray,
    J: FloatArray,
) -> int:
    """``ObjectAvoidanceTask.update`` without the Jacobians; returns the number of active
    rows (their Jacobians: :func:`obstacle_jacobian` with ``dist`` as the distances).

    The object is placed at ``rot`` (3, 3), ``t`` (3,) (world). ``geom``: a box's half
    extents (3) or, with ``capsule``, its segment ends a, b (object frame) and radius (7).
    Row k: p the object point closest to obstacle k (on the axis of a capsule), d = p - c,
    dist = ||d||, x = dist - offset (the capsule radius, 0 for a box); a = bell(x) falling
    on [hi - delta, hi], xdot = clip(gain (hi - x), +-max_rate); ``par`` = (gain,
    max_rate, -1 / delta).
    """
    gain, rate, inv = par[0], par[1], par[2]
    active = 0
    off = geom[6] if capsule else 0.0
    if capsule:
        a = np.empty(3)
        ab = np.empty(3)
        for i in range(3):
            a[i] = rot[i, 0] * geom[0] + rot[i, 1] * geom[1] + rot[i, 2] * geom[2] + t[i]
            bi = rot[i, 0] * geom[3] + rot[i, 1] * geom[4] + rot[i, 2] * geom[5] + t[i]
            ab[i] = bi - a[i]
        den = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    for k in range(centers.shape[0]):
        if capsule:
            s = 0.0
            if den > 0.0:
                s = (centers[k, 0] - a[0]) * ab[0] + (centers[k, 1] - a[1]) * ab[1]
                s = (s + (centers[k, 2] - a[2]) * ab[2]) / den
                s = min(max(s, 0.0), 1.0)
            for i in range(3):
                points[k, i] = a[i] + s * ab[i]
        else:
            for i in range(3):  # clip the obstacle centre, in the object frame, to the box
                loc = 0.0
                for j in range(3):
                    loc += rot[j, i] * (centers[k, j] - t[j])
                points[k, i] = min(max(loc, -geom[i]), geom[i])
            l0, l1, l2 = points[k, 0], points[k, 1], points[k, 2]
            for i in range(3):
                points[k, i] = rot[i, 0] * l0 + rot[i, 1] * l1 + rot[i, 2] * l2 + t[i]
        n2 = 0.0
        for i in range(3):
            d[k, i] = points[k, i] - centers[k, i]
            n2 += d[k, i] * d[k, i]
        dist[k] = math.sqrt(n2)
        x[k] = dist[k] - off
        u = min(max((x[k] - hi[k]) * inv, 0.0), 1.0)
        a_int[k] = 0.5 * (1.0 - math.cos(math.pi * u))
        xdot[k] = max(min((hi[k] - x[k]) * gain, rate), -rate)
        for j in range(J.shape[1]):
            J[k, j] = 0.0
        if a_int[k] > 0.0:
            active += 1
    return active


object_rows_c = _compile(object_rows)


def reduced_rates(
    J: FloatArray,
    xdot: FloatArray,
    v: FloatArray,
    prior: FloatArray,
    use_prior: bool,
    keep: NDArray[np.int64],
    out: FloatArray,
) -> None:
    """TPIK2's reduced references: ``out = xdot - J[:, arm:] v`` with ``na = J.shape[1] -
    len(v)`` arm columns first; with ``use_prior`` also ``- J[:, :na] prior`` and 0 on the
    rows where ``keep`` is 0 (the damping rows: the correction asks delta = 0 there)."""
    na = J.shape[1] - v.shape[0]
    for i in range(J.shape[0]):
        s = xdot[i]
        for j in range(v.shape[0]):
            s -= J[i, na + j] * v[j]
        if use_prior:
            if keep[i] == 0:
                s = 0.0
            else:
                for j in range(na):
                    s -= J[i, j] * prior[j]
        out[i] = s


reduced_rates_c = _compile(reduced_rates)


def joint_limit_rows(
    q: FloatArray,
    lo_in: FloatArray,
    hi_in: FloatArray,
    inv: FloatArray,
    par: FloatArray,
    x: FloatArray,
    xdot: FloatArray,
    a_int: FloatArray,
) -> None:
    """``JointLimitsTask.update``: x = q; a = decreasing on [lo, lo + band] + increasing on
    [hi - band, hi]; xdot = clip(gain (inner edge - q), +-max_rate), all 0 if every joint is
    outside its bands. ``par`` = (gain, max_rate)."""
    n = q.shape[0]
    free = True
    for j in range(n):
        x[j] = q[j]
        if not (q[j] >= lo_in[j] and q[j] <= hi_in[j]):
            free = False
    if free:
        for j in range(n):
            a_int[j] = 0.0
            xdot[j] = 0.0
        return
    gain, rate = par[0], par[1]
    for j in range(n):
        u_lo = min(max((q[j] - lo_in[j]) * -inv[j], 0.0), 1.0)
        u_hi = min(max((q[j] - hi_in[j]) * inv[j], 0.0), 1.0)
        a_lo = 0.5 * (1.0 - math.cos(math.pi * u_lo))
        a_int[j] = a_lo + 0.5 * (1.0 - math.cos(math.pi * u_hi))
        target = lo_in[j] if a_lo > 0.0 else hi_in[j]
        xdot[j] = max(min((target - q[j]) * gain, rate), -rate)


joint_limit_rows_c = _compile(joint_limit_rows)


def base_limit_rows(
    v: FloatArray,
    start: FloatArray,
    inv: FloatArray,
    x: FloatArray,
    xdot: FloatArray,
    a_int: FloatArray,
) -> None:
    """``BaseVelocityLimitTask.update``: x = v; a = increasing(|v|) on [start, v_max];
    xdot = sign(v) start."""
    for j in range(v.shape[0]):
        x[j] = v[j]
        u = min(max((abs(v[j]) - start[j]) * inv[j], 0.0), 1.0)
        a_int[j] = 0.5 * (1.0 - math.cos(math.pi * u))
        sign = 1.0 if v[j] > 0.0 else (-1.0 if v[j] < 0.0 else 0.0)
        xdot[j] = sign * start[j]


base_limit_rows_c = _compile(base_limit_rows)


def icat_solve_rows(
    J: FloatArray,
    xdot: FloatArray,
    a: FloatArray,
    starts: NDArray[np.int64],
    ends: NDArray[np.int64],
    eye: FloatArray,
    Qs: FloatArray,
    rho: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    use_box: bool,
    p: FloatArray,
) -> None:
    """The whole iCAT hierarchy in one call: level k is rows [starts[k], ends[k]) of the
    stacked J, xdot, a; Q_k is written into Qs[k] and y_dot into rho (zeroed first)."""
    for j in range(rho.shape[0]):
        rho[j] = 0.0
    q_is_eye = True
    for k in range(starts.shape[0]):
        s, e = starts[k], ends[k]
        Q = eye if k == 0 else Qs[k - 1]
        if icat_level_c(
            J[s:e], xdot[s:e], a[s:e], Q, q_is_eye, rho, Qs[k], lower, upper, use_box, p
        ):
            q_is_eye = False
        else:
            Qs[k, :, :] = Q


icat_solve_rows_c = _compile(icat_solve_rows)


def all_far(centers: FloatArray, q: FloatArray, base: int, far2: FloatArray) -> bool:
    """``ObstacleTask._far`` test: every obstacle centre's planar squared distance to the base
    (q[base], q[base + 1]) exceeds its ``far2``."""
    for k in range(centers.shape[0]):
        dx = centers[k, 0] - q[base]
        dy = centers[k, 1] - q[base + 1]
        if not dx * dx + dy * dy > far2[k]:
            return False
    return True


all_far_c = _compile(all_far)


def arm_bounds(
    q: FloatArray, limits: FloatArray, brake: float, vmax: float, box: FloatArray
) -> None:
    """``VehicleArmController._bounds`` (arm part): box[:, j] = clip(brake (limits[:, j] -
    q[j]), -vmax, vmax) for rows (lower, upper), then lower = min(lower, upper)."""
    for j in range(limits.shape[1]):
        for r in range(2):
            box[r, j] = max(min((limits[r, j] - q[j]) * brake, vmax), -vmax)
        box[0, j] = min(box[0, j], box[1, j])


arm_bounds_c = _compile(arm_bounds)


def stack_activations(
    a_int: FloatArray,
    ap: FloatArray,
    row_level: NDArray[np.int64],
    A: FloatArray,
    sums: FloatArray,
    J: FloatArray,
    xdot: FloatArray,
) -> bool:
    """``LevelStack.fill_indices`` after the task updates: A = a_int * ap[level of the row],
    ``sums[level]`` = sum of its A; returns whether every J and xdot entry is finite."""
    for k in range(sums.shape[0]):
        sums[k] = 0.0
    finite = True
    for i in range(A.shape[0]):
        A[i] = a_int[i] * ap[row_level[i]]
        sums[row_level[i]] += A[i]
        if not math.isfinite(xdot[i]):
            finite = False
        for j in range(J.shape[1]):
            if not math.isfinite(J[i, j]):
                finite = False
    return finite


stack_activations_c = _compile(stack_activations)


def rate_rows(
    q: FloatArray, target: FloatArray, gain: float, limit: float, x: FloatArray, xdot: FloatArray
) -> None:
    """``ArmShapeTask.update``: x = q, xdot = clip(gain (target - x), +-limit)."""
    for j in range(q.shape[0]):
        x[j] = q[j]
        xdot[j] = max(min((target[j] - x[j]) * gain, limit), -limit)


rate_rows_c = _compile(rate_rows)


def tool_rates(
    x: FloatArray, gain: float, max_lin: float, max_ang: float, ff: FloatArray, xdot: FloatArray
) -> None:
    """``ToolPoseTask`` reference: xdot = gain x, each 3-block scaled to its norm limit, + ff."""
    for b in range(2):
        lim = max_lin if b == 0 else max_ang
        s = 0.0
        for j in range(3 * b, 3 * b + 3):
            xdot[j] = gain * x[j]
            s += xdot[j] * xdot[j]
        nrm = math.sqrt(s)
        if nrm > lim:
            f = lim / nrm
            for j in range(3 * b, 3 * b + 3):
                xdot[j] *= f
    for j in range(6):
        xdot[j] += ff[j]


tool_rates_c = _compile(tool_rates)


def _np_max(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN wins, either side; a tie returns ``a``)."""
    return a if (a >= b or math.isnan(a)) else b


def _np_min(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN wins, either side; a tie returns ``a``)."""
    return a if (a <= b or math.isnan(a)) else b


_np_max_c = _compile(_np_max)
_np_min_c = _compile(_np_min)

HELD_FREE = 1e9
"""TPIK2's re-solve: the bound [rad/s] of a held joint's column (zero there)."""

REACH_TOL = 1e-9
"""TPIK2: a joint this far [rad/s] outside its reachable velocities counts as inside."""


def tpik2_reduced(
    J: FloatArray,
    xdot: FloatArray,
    A: FloatArray,
    starts: NDArray[np.int64],
    ends: NDArray[np.int64],
    keep: NDArray[np.int64],
    keep_f: FloatArray,
    v: FloatArray,
    prior: FloatArray,
    use_prior: bool,
    q: FloatArray,
    arm_limits: FloatArray,
    brake: float,
    vmax: float,
    now: FloatArray,
    step: FloatArray,
    use_reach: bool,
    use_box: bool,
    eye: FloatArray,
    Qs: FloatArray,
    rho: FloatArray,
    p: FloatArray,
    j_arm: FloatArray,
    xred: FloatArray,
    box: FloatArray,
    reach: FloatArray,
    j_held: FloatArray,
    x_held: FloatArray,
    held_box: FloatArray,
    coop_start: int,
    coop_end: int,
    y2: FloatArray,
    qdot: FloatArray,
) -> tuple[int, float]:
    """TPIK2's reduced solve after the task updates, in one call: the same operations in
    the same order as ``VehicleArmController``'s numpy path (``_solve`` with ``reduced``,
    ``_reachable``, the prior's shift, the iCAT solve of the arm columns, and
    ``_hold_reachable``), so the same result.

    ``J`` (rows, 8), ``xdot``, ``A``: the stack; levels ``starts``/``ends``; ``keep``,
    ``keep_f``: 0 on the damping rows; ``v`` the measured base twist; ``prior`` TPIK1's
    arm velocities (``use_prior``); ``q``, ``arm_limits``, ``brake``, ``vmax``: the
    velocity bounds; ``now`` +- ``step``: the reachable velocities (``use_reach``);
    ``use_box``, ``eye``, ``Qs``, ``rho``, ``p``: the iCAT solver's; then scratch
    (``j_arm`` (rows, 5), ``xred``, ``box``/``reach``/``held_box`` (2, 5), ``j_held``,
    ``x_held``, ``y2`` (8,)); the result into ``qdot`` (5,) [rad/s]. With ``coop_start`` <
    ``coop_end`` (the cooperative rows) the residual ||xdot - J [qdot; v]|| is returned.

    Returns (status, residual): status 0 solved, 1 solved with a joint held at its
    reachable velocity, -1 a non-finite solution (nothing usable in ``qdot``).
    """
    na = j_arm.shape[1]
    reduced_rates_c(J, xdot, v, prior, use_prior, keep, xred)
    arm_bounds_c(q, arm_limits, brake, vmax, box)
    if use_reach:
        for r in range(2):
            for j in range(na):
                x = now[j] - step[j] if r == 0 else now[j] + step[j]
                reach[r, j] = _np_min_c(_np_max_c(x, box[0, j]), box[1, j])
    if use_prior:
        for j in range(na):
            box[0, j] -= prior[j]
            box[1, j] -= prior[j]
    for i in range(J.shape[0]):
        for j in range(na):
            j_arm[i, j] = J[i, j]
    icat_solve_rows_c(j_arm, xred, A, starts, ends, eye, Qs, rho, box[0], box[1], use_box, p)
    s = 0.0
    for j in range(na):
        s += rho[j] * rho[j]
    if not math.isfinite(s):
        return -1, 0.0
    for j in range(na):
        qdot[j] = rho[j] + prior[j] if use_prior else rho[j]
    status = 0
    if use_reach:
        inside = True
        for j in range(na):
            if not (reach[0, j] - REACH_TOL <= qdot[j] <= reach[1, j] + REACH_TOL):
                inside = False
        if not inside:
            status = _hold_reachable_c(
                j_arm, xred, A, starts, ends, keep_f, prior, use_prior, use_box, eye, Qs, rho,
                p, box, reach, j_held, x_held, held_box, qdot,
            )  # fmt: skip
            if status < 0:
                return -1, 0.0
    res = 0.0
    if coop_start < coop_end:
        for j in range(na):
            y2[j] = qdot[j]
        for j in range(v.shape[0]):
            y2[na + j] = v[j]
        for i in range(coop_start, coop_end):
            e = 0.0
            for j in range(y2.shape[0]):
                e += J[i, j] * y2[j]
            e -= xdot[i]
            res += e * e
        res = math.sqrt(res)
    return status, res


def _hold_reachable(
    j_arm: FloatArray,
    xred: FloatArray,
    A: FloatArray,
    starts: NDArray[np.int64],
    ends: NDArray[np.int64],
    keep_f: FloatArray,
    prior: FloatArray,
    use_prior: bool,
    use_box: bool,
    eye: FloatArray,
    Qs: FloatArray,
    rho: FloatArray,
    p: FloatArray,
    box: FloatArray,
    reach: FloatArray,
    j_held: FloatArray,
    x_held: FloatArray,
    held_box: FloatArray,
    qdot: FloatArray,
) -> int:
    """:func:`tpik2_reduced`'s saturation in the null space: the joint furthest outside its
    reachable velocities is held there and the hierarchy solved again over the others,
    until none is outside; then ``qdot`` is clipped to them. 1, or -1 on a non-finite
    re-solve."""
    na = qdot.shape[0]
    for i in range(j_arm.shape[0]):
        x_held[i] = xred[i]
        for j in range(na):
            j_held[i, j] = j_arm[i, j]
    for r in range(2):
        for j in range(na):
            held_box[r, j] = box[r, j]
    held = np.zeros(na, dtype=np.bool_)
    values = np.zeros(na)
    for _ in range(na):
        best_j, best = -1, -math.inf
        for j in range(na):
            e = -math.inf if held[j] else _np_max_c(qdot[j] - reach[1, j], reach[0, j] - qdot[j])
            if math.isnan(e):  # np.argmax: the first NaN
                best_j, best = j, e
                break
            if best_j < 0 or e > best:
                best_j, best = j, e
        j = best_j
        if best <= REACH_TOL:
            break
        values[j] = reach[1, j] if qdot[j] > reach[1, j] else reach[0, j]
        held[j] = True
        shift = values[j] - (prior[j] if use_prior else 0.0)
        for i in range(j_held.shape[0]):
            x_held[i] -= keep_f[i] * (j_held[i, j] * shift)
            j_held[i, j] = 0.0
        held_box[0, j], held_box[1, j] = -HELD_FREE, HELD_FREE
        icat_solve_rows_c(
            j_held, x_held, A, starts, ends, eye, Qs, rho, held_box[0], held_box[1], use_box, p
        )
        s = 0.0
        for k in range(na):
            s += rho[k] * rho[k]
        if not math.isfinite(s):
            return -1
        for k in range(na):
            qdot[k] = values[k] if held[k] else rho[k] + (prior[k] if use_prior else 0.0)
    for j in range(na):
        qdot[j] = _np_min_c(_np_max_c(qdot[j], reach[0, j]), reach[1, j])
    return 1


_hold_reachable_c = _compile(_hold_reachable)
tpik2_reduced_c = _compile(tpik2_reduced)
