"""Hierarchical QP solver (control/solvers/hqp.py, PIQP through qpsolvers): TPIK.md properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tpik_problems import N, classic_hierarchy, random_level, stacked_levels, well_conditioned

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.levels import TaskLevel, VelocityBounds
from youbot_hil.control.solvers.hqp import HqpConfig, HqpSolver

seeds = st.integers(0, 2**32 - 1)
sizes = st.lists(st.integers(1, 4), min_size=1, max_size=4).filter(lambda s: sum(s) <= N)
DAMPING = TaskLevel("damping", np.eye(N), np.zeros(N), np.ones(N))
paths = st.sampled_from([True, False])  # closed-form fast path, or PIQP on every level


def _in_box(y: np.ndarray, b: VelocityBounds) -> bool:
    return bool(np.all(y <= b.upper) and np.all(y >= b.lower))


@settings(max_examples=40, deadline=None)
@given(seeds, sizes, paths)
def test_full_activation_reduces_to_classic_null_space_hierarchy(
    seed: int, ms: list[int], fast: bool
) -> None:
    levels = stacked_levels(np.random.default_rng(seed), ms)
    wide = VelocityBounds(np.full(N, -100.0), np.full(N, 100.0))
    solver = HqpSolver(HqpConfig(fast_path=fast))
    # the final damping level of TPIK.md makes the answer unique (least norm, as pinv)
    res = solver.solve([*levels, DAMPING], wide)
    y_ref, Q_ref = classic_hierarchy(levels)
    np.testing.assert_allclose(res.ydot, y_ref, atol=1e-5)
    np.testing.assert_allclose(res.projectors[-2], Q_ref, atol=1e-8)
    np.testing.assert_allclose(res.projectors[-1], 0.0, atol=1e-12)
    assert (solver.qp_calls == 0) == fast  # bounds inactive: the fast path never needs PIQP


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 4), st.lists(st.integers(1, 8), min_size=1, max_size=4), paths)
def test_feasible_top_task_is_met_within_bounds_whatever_lower_levels_ask(
    seed: int, m1: int, lower: list[int], fast: bool
) -> None:
    rng = np.random.default_rng(seed)
    top = stacked_levels(rng, [m1])[0]
    y1, _ = classic_hierarchy([top])
    bounds = VelocityBounds(
        np.minimum(y1, 0.0) - rng.uniform(0.05, 0.3, N),
        np.maximum(y1, 0.0) + rng.uniform(0.05, 0.3, N),
    )
    rest = [random_level(rng, m, f"L{k}", scale=100.0) for k, m in enumerate(lower)]
    solver = HqpSolver(HqpConfig(fast_path=fast))
    y = solver.solve([top, *rest], bounds).ydot
    assert _in_box(y, bounds)
    np.testing.assert_allclose(top.J @ y, top.xdot, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(seeds, st.lists(st.integers(1, 6), min_size=1, max_size=6), st.floats(0.01, 1.0))
def test_bounds_are_respected_exactly(seed: int, ms: list[int], width: float) -> None:
    rng = np.random.default_rng(seed)
    levels = [random_level(rng, m, f"L{k}", kind="binary", scale=10.0) for k, m in enumerate(ms)]
    lower, upper = -width * rng.uniform(0.2, 1.0, N), width * rng.uniform(0.2, 1.0, N)
    lower[0], upper[0] = 0.5 * width, width  # a bound that excludes 0 (position-limit braking)
    upper[1] = np.inf  # and an unbounded component
    bounds = VelocityBounds(lower, upper)
    y = HqpSolver().solve(levels, bounds).ydot
    assert _in_box(y, bounds)


@settings(max_examples=40, deadline=None)
@given(seeds, st.lists(st.integers(1, 6), min_size=1, max_size=5), st.integers(1, 8))
def test_inactive_level_does_not_over_constrain(seed: int, ms: list[int], m0: int) -> None:
    rng = np.random.default_rng(seed)
    levels = [random_level(rng, m, f"L{k}", kind="binary") for k, m in enumerate(ms)]
    dead = TaskLevel("inactive", rng.normal(size=(m0, N)), 1e3 * rng.normal(size=m0), np.zeros(m0))
    pos = int(rng.integers(0, len(levels) + 1))
    bounds = VelocityBounds(np.full(N, -0.3), np.full(N, 0.3))
    solver = HqpSolver()
    for b in (None, bounds):
        base = solver.solve(levels, b)
        more = solver.solve([*levels[:pos], dead, *levels[pos:]], b)
        np.testing.assert_array_equal(more.ydot, base.ydot)
        assert len(more.projectors) == len(levels) + 1


@settings(max_examples=30, deadline=None)
@given(seeds, st.integers(1, 7))
def test_projector_is_the_null_space_projector_of_the_locked_rows(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    J = well_conditioned(rng, m)
    a = (rng.uniform(size=m) < 0.7).astype(float)
    res = HqpSolver().solve([TaskLevel("t", J, rng.normal(size=m), a)])
    rows = J[a > 0]
    expected = np.eye(N) - np.linalg.pinv(rows) @ rows if rows.size else np.eye(N)
    np.testing.assert_allclose(res.projectors[0], expected, atol=1e-10)


def test_all_freedom_used_skips_the_rest() -> None:
    rng = np.random.default_rng(0)
    full = TaskLevel("full", well_conditioned(rng, N), rng.normal(size=N), np.ones(N))
    solver = HqpSolver()
    y = solver.solve([full, random_level(rng, 5, "late", scale=100.0)]).ydot
    np.testing.assert_allclose(full.J @ y, full.xdot, atol=1e-6)
    np.testing.assert_allclose(solver.solve([full]).ydot, y, atol=0.0)


def test_bad_inputs_raise_clear_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(SolverError, match="cols"):
        HqpSolver().solve([TaskLevel("narrow", rng.normal(size=(2, 6)), np.zeros(2), np.ones(2))])
    with pytest.raises(SolverError, match="bounds"):
        HqpSolver().solve([random_level(rng, 2)], VelocityBounds(-np.ones(3), np.ones(3)))
    for bad in ({"damping": 0.0}, {"rank_tol": -1.0}, {"bound_tol": float("inf")}):
        with pytest.raises(ConfigError):
            HqpConfig(**bad)  # type: ignore[arg-type]
    assert np.all(HqpSolver().solve([]).ydot == 0.0)
