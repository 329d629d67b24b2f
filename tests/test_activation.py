"""Bell-shaped activation functions: limits, monotonicity, continuity, symmetry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ControlError
from youbot_hil.control.model.activation import bell, bell_into, decreasing, increasing

finite = st.floats(-10, 10)


def test_end_values_and_midpoint() -> None:
    assert increasing(0.0, 0.0, 1.0) == 0.0
    assert increasing(1.0, 0.0, 1.0) == 1.0
    assert increasing(0.5, 0.0, 1.0) == pytest.approx(0.5)
    assert increasing(-3.0, 0.0, 1.0) == 0.0
    assert increasing(7.0, 0.0, 1.0) == 1.0
    assert decreasing(0.0, 0.0, 1.0) == 1.0
    assert decreasing(2.0, 0.0, 1.0) == 0.0


@settings(max_examples=100, deadline=None)
@given(finite, finite, st.floats(0.01, 5))
def test_monotone_and_complementary(x: float, lo: float, width: float) -> None:
    hi = lo + width
    a = increasing(x, lo, hi)
    assert 0.0 <= a <= 1.0
    assert increasing(x + 0.1, lo, hi) >= a
    assert decreasing(x, lo, hi) == pytest.approx(1.0 - a)


@settings(max_examples=50, deadline=None)
@given(finite, st.floats(0.01, 5))
def test_lipschitz_continuity(lo: float, width: float) -> None:
    """C1 raised cosine: slope at most pi / (2 width) everywhere."""
    x = np.linspace(lo - width, lo + 2 * width, 2001)
    a = increasing(x, lo, lo + width)
    slope = np.abs(np.diff(a)) / np.diff(x)
    assert slope.max() <= np.pi / (2 * width) * (1 + 1e-6)
    # C1 at the band edges: the slope vanishes there
    eps = 1e-4 * width
    assert increasing(lo + eps, lo, lo + width) < 1e-6
    assert increasing(lo + width - eps, lo, lo + width) > 1 - 1e-6


def test_hot_path_versions_agree() -> None:
    x = np.linspace(-1.0, 3.0, 41)
    lo, hi = np.full(41, 0.5), np.full(41, 2.0)
    out = np.empty(41)
    bell_into(x, lo, 1.0 / (hi - lo), out)
    np.testing.assert_allclose(out, increasing(x, lo, hi), atol=1e-15)
    bell_into(x, hi, -1.0 / (hi - lo), out)
    np.testing.assert_allclose(out, decreasing(x, lo, hi), atol=1e-15)
    assert bell(0.25) == pytest.approx(increasing(0.25, 0.0, 1.0))


def test_bad_band_is_refused() -> None:
    with pytest.raises(ControlError):
        increasing(0.0, 1.0, 1.0)
    with pytest.raises(ControlError):
        decreasing(np.zeros(2), np.array([0.0, 2.0]), np.array([1.0, 1.0]))
