"""The cooperative policy (seed eqs. 9-12): properties for N >= 2 agents."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.cooperation.coordination import (
    constraint_matrix,
    cooperative_velocity,
    feasible_projector,
    weighted_velocity,
    weights,
)

FloatArray = np.ndarray
EYE = np.eye(6)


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
    rng = np.random.default_rng(seed)
    hs = [random_projector(rng, ranks[i]) for i in range(n)]
    xs = [rng.normal(size=6) for _ in range(n)]
    sol = cooperative_velocity(desired, xs, hs)
    parts = [h @ sol.velocity for h in hs]
    for part in parts[1:]:
        np.testing.assert_allclose(part, parts[0], atol=1e-9)
    np.testing.assert_allclose(constraint_matrix(hs) @ sol.velocity, 0.0, atol=1e-9)
    p = sol.projector
    np.testing.assert_allclose(p @ p, p, atol=1e-9)
    np.testing.assert_allclose(p, p.T, atol=1e-12)
    assert sol.weights.shape == (n,)
    assert math.isclose(float(np.sum(sol.shares)), 1.0)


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


def test_noise_below_tolerance_is_not_a_constraint() -> None:
    h_b = EYE + 1e-12 * np.ones((6, 6))
    p = feasible_projector(constraint_matrix([EYE, h_b]))
    np.testing.assert_allclose(p, EYE)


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
