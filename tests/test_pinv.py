"""Regularized pseudo-inverses (control/solvers/pinv.py): damping law, limits, iCAT variants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tpik_problems import N, well_conditioned

from youbot_hil.common.errors import SolverError
from youbot_hil.control.solvers.pinv import (
    achieved_range_projector,
    damped_gain,
    damped_range_projector,
    icat_null_projector,
    icat_pinv,
    regularized_pinv,
    sv_damping,
    sym_regularized_inverse,
    unprojected_admissible_spectrum,
)

LAM, STH = 1e-4, 0.01
seeds = st.integers(0, 2**32 - 1)


def test_damping_law_endpoints_and_shape() -> None:
    s = np.array([0.0, 0.25 * STH, 0.5 * STH, 0.75 * STH, STH, 2 * STH, 1.0])
    p = sv_damping(s, LAM, STH)
    assert p[0] == LAM
    np.testing.assert_allclose(p[2], 0.5 * LAM)
    assert np.all(p[4:] < 1e-20)
    assert np.all(np.diff(p[:5]) < 0.0)  # decreasing on [0, s_th]
    np.testing.assert_allclose(p[1], LAM * (0.5 * np.cos(np.pi * 0.25) + 0.5))


def test_gain_is_continuous_zero_at_zero_and_inverse_above_threshold() -> None:
    s = np.linspace(0.0, 3 * STH, 30001)
    g = damped_gain(s, LAM, STH)
    assert g[0] == 0.0
    above = s >= STH
    np.testing.assert_allclose(g[above], 1.0 / s[above], rtol=1e-12)
    # continuous: no step larger than the Lipschitz bound (~1/lambda) times the grid step
    assert np.max(np.abs(np.diff(g))) < 2.0 / LAM * (s[1] - s[0])
    assert g.max() < 1.2 / STH  # bounded gain: no blow-up near singularities


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 8))
def test_regularized_pinv_equals_pinv_when_well_conditioned(seed: int, m: int) -> None:
    X = well_conditioned(np.random.default_rng(seed), m, N, smin=0.05, smax=3.0)
    np.testing.assert_allclose(regularized_pinv(X, LAM, STH), np.linalg.pinv(X), atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 7))
def test_regularized_pinv_is_bounded_on_rank_deficient(seed: int, rank: int) -> None:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(8, rank)) @ rng.normal(size=(rank, N))
    X[0] *= 1e-6  # a nearly singular direction as well
    P = regularized_pinv(X, LAM, STH)
    assert np.all(np.isfinite(P))
    assert np.linalg.norm(P, 2) < 1.2 / STH
    np.testing.assert_allclose(X @ P @ X, X, atol=1e-3 * np.abs(X).max())


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 8))
def test_symmetric_inverse_matches_svd_variant(seed: int, rank: int) -> None:
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(rank, N)) * rng.uniform(0.01, 1.0, size=(rank, 1))
    M = G.T @ G
    np.testing.assert_allclose(
        sym_regularized_inverse(M, LAM, STH), regularized_pinv(M, LAM, STH), atol=1e-8
    )


@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(0, 6), st.sampled_from([1e-3, 1e-2, 0.1]))
def test_damped_range_projector_is_the_svd_formula(seed: int, rank: int, damping: float) -> None:
    """H = U diag(s^2/(s^2+d^2)) U^T of X (6, 8) of any rank, as eq. 10-11's H_i uses it."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(6, rank)) @ rng.normal(size=(rank, 8)) * rng.choice([1e-3, 0.1, 1.0])
    u, s, _ = np.linalg.svd(x, full_matrices=False)
    ref = (u * (s**2 / (s**2 + damping**2))) @ u.T
    h = damped_range_projector(x, damping)
    # the (6, 6) solve and the SVD agree to round-off of the solve: with damping 1e-3 the
    # system's condition is up to ~1e6, so 1e-9 was found too tight (1.7e-9, rank 3)
    np.testing.assert_allclose(h, ref, atol=1e-8)
    np.testing.assert_array_equal(h, h.T)
    with pytest.raises(SolverError, match="damping"):
        damped_range_projector(x, 0.0)


@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(0, 6), st.sampled_from([1e-3, 0.1, 0.3, 1.0]))
def test_achieved_range_projector_is_what_the_damped_solve_delivers(
    seed: int, rank: int, scale: float
) -> None:
    """H = X X^{#,A=1} for X (6, 8) of any rank and scale (eqs. 10-11's H_i as the iCAT
    solve of a top-level task realises it): 1 on strong directions, the damped fraction on
    weak ones, symmetric, eigenvalues in [0, 1]."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(6, rank)) @ rng.normal(size=(rank, 8)) * scale
    h = achieved_range_projector(x, LAM, STH)
    np.testing.assert_allclose(h, x @ icat_pinv(x, np.ones(6), None, LAM, STH), atol=1e-9)
    np.testing.assert_allclose(h, h.T, atol=1e-12)
    w = np.linalg.eigvalsh(h)
    assert w.min() > -1e-9 and w.max() < 1.0 + 1e-9
    # a direction whose bracket eigenvalue w is at or above s_th is delivered whole
    u, s, _ = np.linalg.svd(x, full_matrices=False)
    for k in np.flatnonzero(s**2 >= STH):
        np.testing.assert_allclose(h @ u[:, k], u[:, k], atol=1e-9)
    root = achieved_range_projector(x, LAM, STH, power=0.5)  # its symmetric square root
    np.testing.assert_allclose(root @ root, h, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    seeds,
    st.integers(0, 6),
    st.sampled_from([1e-3, 0.1, 0.3, 1.0]),
    st.sampled_from([0.01, 0.05, 0.2]),
    st.booleans(),
)
def test_unprojected_admissible_spectrum_is_the_composed_projectors(
    seed: int, rank: int, scale: float, damping: float, achieved: bool
) -> None:
    """The one-eigendecomposition form of K H K (Q = I) equals composing the damped range
    projector with the achieved one's square root (or H alone), for X (6, 8) of any rank
    and scale; its eigenvalues ascend, lie in [0, 1], and reject a damping <= 0."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(6, rank)) @ rng.normal(size=(rank, 8)) * scale
    g, u = unprojected_admissible_spectrum(x, damping, LAM, STH, achieved=achieved)
    h = damped_range_projector(x, damping)
    if achieved:
        k = achieved_range_projector(x, LAM, STH, power=0.5)
        h = k @ h @ k
    np.testing.assert_allclose((u * g) @ u.T, h, atol=1e-12)
    np.testing.assert_allclose(u.T @ u, np.eye(6), atol=1e-12)
    assert np.all(np.diff(g) >= -1e-15) and g.min() >= 0.0 and g.max() < 1.0
    with pytest.raises(SolverError, match="damping"):
        unprojected_admissible_spectrum(x, 0.0)


def test_achieved_range_projector_fades_a_direction_continuously() -> None:
    """One singular value swept from 1 to 0: the delivered fraction falls monotonically from
    1 (at s^2 >= s_th) to 0, with no step."""
    base = np.zeros((6, 8))
    base[:5, :5] = np.eye(5)
    fractions = []
    for s in np.linspace(1.0, 0.0, 4001):
        x = base.copy()
        x[5, 5] = s
        fractions.append(achieved_range_projector(x, LAM, STH)[5, 5])
    f = np.array(fractions)
    assert f[0] == pytest.approx(1.0) and f[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(f) <= 1e-12)  # monotone
    assert np.max(np.abs(np.diff(f))) < 0.01  # continuous: no jump between neighbours


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 4), st.integers(1, 4))
def test_icat_pinv_with_full_activation_and_projector_is_pinv(seed: int, m: int, r: int) -> None:
    rng = np.random.default_rng(seed)
    J = well_conditioned(rng, m + r)
    J1, J2 = J[:r], J[r:]
    Q = np.eye(N) - np.linalg.pinv(J1) @ J1  # orthogonal projector on null(J1)
    X = J2 @ Q
    for eta in (1.0, 10.0):
        np.testing.assert_allclose(
            icat_pinv(X, np.ones(m), Q, LAM, STH, eta), np.linalg.pinv(X), atol=1e-9
        )


@settings(max_examples=30, deadline=None)
@given(seeds, st.integers(1, 6))
def test_icat_pinv_activation_limits(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(m, N))
    Q = np.eye(N) - 0.3 * np.outer(np.ones(N), np.ones(N)) / N
    assert np.all(icat_pinv(X, np.zeros(m), Q) == 0.0)  # inactive rows: nothing
    a = (rng.uniform(size=m) < 0.5).astype(float)
    P = icat_pinv(X, a, None)
    assert np.all(P[:, a == 0.0] == 0.0)  # a zero-activation row is ignored
    full = icat_pinv(X[a > 0], np.ones(int(a.sum())), None) if a.any() else None
    if full is not None:
        np.testing.assert_allclose(P[:, a > 0], full, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seeds, st.integers(1, 7))
def test_null_projector_is_orthogonal_projector_for_full_activation(seed: int, m: int) -> None:
    X = well_conditioned(np.random.default_rng(seed), m)
    P = icat_null_projector(X, np.ones(m), LAM, STH)
    np.testing.assert_allclose(X @ P, 0.0, atol=1e-12)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
