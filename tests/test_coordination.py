"""The cooperative policy (seed eqs. 9-12): properties for N >= 2 agents."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.cooperation.coordination import (
    PROJECTION_THRESHOLD,
    constraint_matrix,
    cooperative_velocity,
    feasible_projector,
    projection_gain,
    weighted_velocity,
    weights,
)

FloatArray = np.ndarray
EYE = np.eye(6)
MAX_DISAGREEMENT = 0.34  # max over s < s_th of (1 - g(s)) s / s_th (coordination docstring)


def random_projector(rng: np.random.Generator, rank: int) -> FloatArray:
    q, _ = np.linalg.qr(rng.normal(size=(6, rank)))
    out: FloatArray = q @ q.T
    return out


twists = st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=6, max_size=6).map(np.array)


@settings(max_examples=200)
@given(
    st.integers(2, 4),
    st.integers(0, 2**32 - 1),
    st.lists(st.integers(1, 6), min_size=4, max_size=4),
    twists,
)
def test_every_agent_produces_the_same_part(
    n: int, seed: int, ranks: list[int], desired: FloatArray
) -> None:
    """Eq. 10-11 exactly (a threshold near zero: every difference of the H is removed),
    and with the default threshold within its documented bound."""
    rng = np.random.default_rng(seed)
    hs = [random_projector(rng, ranks[i]) for i in range(n)]
    xs = [rng.normal(size=6) for _ in range(n)]
    sol = cooperative_velocity(desired, xs, hs, threshold=1e-9)
    parts = [h @ sol.velocity for h in hs]
    for part in parts[1:]:
        np.testing.assert_allclose(part, parts[0], atol=1e-9)
    np.testing.assert_allclose(constraint_matrix(hs) @ sol.velocity, 0.0, atol=1e-9)
    p = sol.projector
    np.testing.assert_allclose(p @ p, p, atol=1e-9)
    np.testing.assert_allclose(p, p.T, atol=1e-12)
    assert sol.weights.shape == (n,)
    assert math.isclose(float(np.sum(sol.shares)), 1.0)
    smooth = cooperative_velocity(desired, xs, hs)
    left = float(np.linalg.norm(constraint_matrix(hs) @ smooth.velocity))
    assert left <= MAX_DISAGREEMENT * PROJECTION_THRESHOLD * np.linalg.norm(smooth.weighted) + 1e-9
    w = np.linalg.eigvalsh(smooth.projector)
    assert w.min() >= -1e-12 and w.max() <= 1.0 + 1e-12


@settings(max_examples=100)
@given(st.integers(2, 4), twists, twists)
def test_equal_inputs_identity_h_give_that_input(
    n: int, x: FloatArray, desired: FloatArray
) -> None:
    sol = cooperative_velocity(desired, [x] * n, [EYE] * n)
    np.testing.assert_allclose(sol.velocity, x, atol=1e-12)
    np.testing.assert_allclose(sol.shares, np.full(n, 1.0 / n))


@settings(max_examples=200)
@given(twists, twists, twists)
def test_weights_lean_toward_the_agent_in_trouble(
    desired: FloatArray, xa: FloatArray, xb: FloatArray
) -> None:
    ea, eb = np.linalg.norm(desired - xa), np.linalg.norm(desired - xb)
    sol = cooperative_velocity(desired, [xa, xb], [EYE, EYE])
    mu_a, mu_b = sol.weights
    assert (mu_a >= mu_b) if ea >= eb else (mu_a <= mu_b)  # monotone, even after rounding
    if ea > eb + 1e-9:
        assert mu_a > mu_b
        assert np.linalg.norm(sol.weighted - xa) <= np.linalg.norm(sol.weighted - xb) + 1e-12
        assert sol.shares[0] > 0.5


def test_weights_equation_12() -> None:
    desired = np.array([0.1, 0, 0, 0, 0, 0])
    mu = weights(desired, [np.zeros(6), desired], mu_0=1e-3)
    np.testing.assert_allclose(mu, [1e-3 + 0.1, 1e-3])
    x_hat = weighted_velocity([np.zeros(6), desired], mu)
    np.testing.assert_allclose(x_hat, desired * 1e-3 / (0.102))


def test_direction_one_agent_cannot_produce_is_removed() -> None:
    h_a = np.diag([1.0, 0.0, 1.0, 1.0, 1.0, 1.0])  # agent a: no object motion along y
    x = np.array([0.1, 0.2, 0.0, 0.0, 0.0, 0.3])
    sol = cooperative_velocity(x, [x, x], [h_a, EYE])
    np.testing.assert_allclose(sol.velocity, [0.1, 0.0, 0.0, 0.0, 0.0, 0.3], atol=1e-15)


def test_three_agents() -> None:
    rng = np.random.default_rng(3)
    hs = [EYE, random_projector(rng, 5), EYE]
    xs = [np.full(6, 0.1), np.full(6, 0.2), np.full(6, 0.4)]
    sol = cooperative_velocity(np.full(6, 0.1), xs, hs)
    assert sol.weights.shape == (3,) and np.argmax(sol.weights) == 2
    np.testing.assert_allclose(hs[1] @ sol.velocity, sol.velocity, atol=1e-9)


def _shrinking(rng: np.random.Generator, g: float) -> FloatArray:
    """An agent's (sharpened) H whose direction u0 is admissible to the degree g (1: fully,
    0: not at all), in a random orthonormal frame."""
    u, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    out: FloatArray = (u * np.array([g, 1, 1, 1, 1, 1.0])) @ u.T
    return out


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4))
def test_the_cooperative_velocity_is_continuous_as_an_agent_is_swept_into_a_constraint(
    seed: int, agents: int
) -> None:
    """Agent 0's admissible space loses one direction step by step (H's eigenvalue there
    from 1 to 0 in 2000 steps): x_tilde changes by at most a bounded multiple of the step
    (no jump where a singular value of C leaves zero), stays within x_hat's norm, and is
    feasible - every agent produces it alike - where the direction is plainly lost
    (eigenvalue difference >= s_th) and within the documented bound below."""
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 2**32 - 1)
    xs = [rng.normal(scale=0.1, size=6) for _ in range(agents)]
    steps = np.linspace(1.0, 0.0, 2001)
    last = None
    for g in steps:
        hs = [_shrinking(np.random.default_rng(frame), float(g))] + [EYE] * (agents - 1)
        sol = cooperative_velocity(np.zeros(6), xs, hs)
        x_hat, x = sol.weighted, sol.velocity
        assert np.linalg.norm(x) <= np.linalg.norm(x_hat) + 1e-12
        c = constraint_matrix(hs)
        disagreement = float(np.linalg.norm(c @ x))
        if 1.0 - g >= PROJECTION_THRESHOLD:
            assert disagreement <= 1e-12
        else:
            bound = MAX_DISAGREEMENT * PROJECTION_THRESHOLD * np.linalg.norm(x_hat)
            assert disagreement <= bound + 1e-12
        if last is not None:  # |d x / d g| stays bounded: a few |x_hat| per unit of g
            assert (
                np.linalg.norm(x - last)
                <= 4.0 * np.linalg.norm(x_hat) * (steps[0] - steps[1]) / PROJECTION_THRESHOLD
            )
        last = x


def test_projection_gain_rises_smoothly_to_one() -> None:
    s = np.linspace(0.0, 2 * PROJECTION_THRESHOLD, 4001)
    g = projection_gain(s)
    assert g[0] == 0.0 and np.all(g[s >= PROJECTION_THRESHOLD] == 1.0)
    assert np.all(np.diff(g) >= -1e-15) and np.max(np.diff(g)) < 2e-3
    np.testing.assert_allclose(projection_gain(np.array([1e-12])), 0.0, atol=1e-20)
    with pytest.raises(ConfigError, match="threshold"):
        projection_gain(s, 0.0)


def test_noise_below_tolerance_is_not_a_constraint() -> None:
    h_b = EYE + 1e-12 * np.ones((6, 6))
    p = feasible_projector(constraint_matrix([EYE, h_b]))
    np.testing.assert_allclose(p, EYE, rtol=0, atol=1e-15)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_inputs_are_refused(bad: float) -> None:
    x = np.zeros(6)
    with pytest.raises(CommandError, match="NaN"):
        cooperative_velocity(x, [x, np.full(6, bad)], [EYE, EYE])
    h = EYE.copy()
    h[2, 3] = bad
    with pytest.raises(CommandError, match="NaN"):
        cooperative_velocity(x, [x, x], [EYE, h])
    with pytest.raises(CommandError, match="NaN"):
        cooperative_velocity(np.full(6, bad), [x, x], [EYE, EYE])


def test_bad_shapes_and_counts_are_refused() -> None:
    x = np.zeros(6)
    with pytest.raises(CommandError, match="at least 2"):
        cooperative_velocity(x, [x], [EYE])
    with pytest.raises(CommandError, match="H matrices"):
        cooperative_velocity(x, [x, x], [EYE])
    with pytest.raises(CommandError, match="shape"):
        cooperative_velocity(x, [x, np.zeros(5)], [EYE, EYE])
    with pytest.raises(CommandError, match="shape"):
        cooperative_velocity(x, [x, x], [EYE, np.eye(5)])
    with pytest.raises(ConfigError, match="mu_0"):
        cooperative_velocity(x, [x, x], [EYE, EYE], mu_0=0.0)
