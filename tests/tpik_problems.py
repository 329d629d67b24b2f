"""Random TPIK problems for the solver tests (shared by test_icat/test_hqp/test_solvers_agree)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from youbot_hil.control.model.levels import FloatArray, TaskLevel

N = 8


def well_conditioned(
    rng: np.random.Generator, m: int, n: int = N, smin: float = 0.5, smax: float = 2.0
) -> FloatArray:
    """An (m, n) matrix whose singular values lie in [smin, smax]."""
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    k = min(m, n)
    S = np.zeros((m, n))
    S[np.arange(k), np.arange(k)] = rng.uniform(smin, smax, size=k)
    return np.asarray(U @ S @ V.T)


def stacked_levels(
    rng: np.random.Generator, sizes: Sequence[int], scale: float = 1.0
) -> list[TaskLevel]:
    """Levels of the given row counts, all A = 1, cut from one well-conditioned stack.

    If sum(sizes) <= N every X = J_k Q_{k-1} keeps singular values >= 0.5 (block-triangular
    argument), so no damping is active and the hierarchy is exactly feasible.
    """
    J = well_conditioned(rng, sum(sizes))
    xdot = scale * rng.normal(size=sum(sizes))
    levels, i = [], 0
    for k, m in enumerate(sizes):
        levels.append(TaskLevel(f"L{k}", J[i : i + m], xdot[i : i + m], np.ones(m)))
        i += m
    return levels


def random_level(
    rng: np.random.Generator, m: int, name: str = "R", kind: str = "any", scale: float = 1.0
) -> TaskLevel:
    """A random level; kind: "ones", "binary" (0/1 activations) or "any" (mixed in [0, 1])."""
    if kind == "ones":
        a = np.ones(m)
    elif kind == "binary":
        a = (rng.uniform(size=m) < 0.6).astype(float)
    else:
        a = rng.uniform(size=m)
        a[rng.uniform(size=m) < 0.25] = 0.0
        a[rng.uniform(size=m) < 0.25] = 1.0
    return TaskLevel(name, rng.normal(size=(m, N)), scale * rng.normal(size=m), a)


def classic_hierarchy(levels: Sequence[TaskLevel]) -> tuple[FloatArray, FloatArray]:
    """Null-space hierarchy with numpy.linalg.pinv on the rows with a > 0 (a treated as 1)."""
    rho, Q = np.zeros(N), np.eye(N)
    for level in levels:
        rows = level.A > 0
        if not rows.any():
            continue
        J, xdot = level.J[rows], level.xdot[rows]
        Xp = np.linalg.pinv(J @ Q)
        rho = rho + Xp @ (xdot - J @ rho)
        Q = Q - Xp @ (J @ Q)
    return rho, Q


def with_activation(level: TaskLevel, a: FloatArray) -> TaskLevel:
    """A copy of level with another activation vector."""
    return TaskLevel(level.name, level.J, level.xdot, np.asarray(a, dtype=float))
