"""iCAT TPIK solver (control/solvers/icat.py): every solver property of TPIK.md, on random
problems."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tpik_problems import (
    N,
    classic_hierarchy,
    random_level,
    stacked_levels,
    well_conditioned,
    with_activation,
)

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.levels import SolveResult, TaskLevel, VelocityBounds
from youbot_hil.control.solvers.icat import IcatConfig, IcatSolver
from youbot_hil.control.solvers.pinv import icat_pinv

seeds = st.integers(0, 2**32 - 1)
sizes = st.lists(st.integers(1, 4), min_size=1, max_size=4).filter(lambda s: sum(s) <= N)


def direct_icat(levels: list[TaskLevel], eta: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Straight transcription of the TPIK.md recursion with
    youbot_hil.control.solvers.pinv.icat_pinv."""
    rho, Q = np.zeros(N), np.eye(N)
    for lv in levels:
        X = lv.J @ Q
        W = X @ icat_pinv(X, lv.A, Q, eta=eta)
        pinv_i = icat_pinv(X, lv.A, None)
        rho = rho + Q @ pinv_i @ W @ (lv.xdot - lv.J @ rho)
        Q = Q @ (np.eye(N) - pinv_i @ X)
    return rho, Q


@settings(max_examples=60, deadline=None)
@given(seeds, st.lists(st.integers(1, 6), min_size=1, max_size=7), st.sampled_from([1.0, 5.0]))
def test_matches_direct_transcription_of_the_recursion(
    seed: int, ms: list[int], eta: float
) -> None:
    rng = np.random.default_rng(seed)
    levels = [random_level(rng, m, f"L{k}") for k, m in enumerate(ms)]
    res = IcatSolver(IcatConfig(eta=eta)).solve(levels)
    rho, Q = direct_icat(levels, eta)
    np.testing.assert_allclose(res.ydot, rho, atol=1e-8 * (1 + np.abs(rho).max()))
    np.testing.assert_allclose(res.projectors[-1], Q, atol=1e-8)
    assert len(res.projectors) == len(levels)


@settings(max_examples=60, deadline=None)
@given(seeds, sizes)
def test_full_activation_reduces_to_classic_null_space_hierarchy(seed: int, ms: list[int]) -> None:
    levels = stacked_levels(np.random.default_rng(seed), ms)
    res = IcatSolver().solve(levels)
    y_ref, Q_ref = classic_hierarchy(levels)
    np.testing.assert_allclose(res.ydot, y_ref, atol=1e-9)
    np.testing.assert_allclose(res.projectors[-1], Q_ref, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(1, 6), st.lists(st.integers(1, 8), min_size=1, max_size=5))
def test_feasible_top_task_is_met_whatever_lower_levels_ask(
    seed: int, m1: int, lower: list[int]
) -> None:
    rng = np.random.default_rng(seed)
    a1 = (rng.uniform(size=m1) < 0.7).astype(float)
    a1[0] = 1.0
    top = TaskLevel("top", well_conditioned(rng, m1), rng.normal(size=m1), a1)
    rest = [random_level(rng, m, f"L{k}", scale=100.0) for k, m in enumerate(lower)]
    y = IcatSolver().solve([top, *rest]).ydot
    on = a1 > 0
    np.testing.assert_allclose(top.J[on] @ y, top.xdot[on], atol=1e-8 * (1 + np.abs(y).max()))


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 3), st.integers(1, 3))
def test_two_feasible_levels_are_both_met(seed: int, m1: int, m2: int) -> None:
    rng = np.random.default_rng(seed)
    top = stacked_levels(rng, [m1, m2])
    rest = [random_level(rng, 5, "noise", scale=50.0), random_level(rng, 8, "damping")]
    y = IcatSolver().solve([*top, *rest]).ydot
    for lv in top:
        np.testing.assert_allclose(lv.J @ y, lv.xdot, atol=1e-7 * (1 + np.abs(y).max()))


def _sweep(solve, levels: list[TaskLevel], k: int, row: int | None, grid: np.ndarray) -> np.ndarray:
    out = []
    for a in grid:
        A = levels[k].A.copy()
        if row is None:
            A = A * a  # an action transition: the whole level fades in
        else:
            A[row] = a  # an inequality task switching on
        out.append(solve([*levels[:k], with_activation(levels[k], A), *levels[k + 1 :]]))
    return np.array(out)


def _continuity_metrics(solve, levels, k, row) -> tuple[float, float, float]:
    """(max step / (h scale), worst step, its largest sub-step after refining it 100x)."""
    h = 2e-3
    grid = np.linspace(0.0, 1.0, 501)
    ys = _sweep(solve, levels, k, row, grid)
    steps = np.linalg.norm(np.diff(ys, axis=0), axis=1)
    i = int(np.argmax(steps))
    lo, hi = grid[i], grid[i + 1]
    for _ in range(2):  # refine the worst step 10x, twice: a jump stays whole, a steep
        # but continuous transition shrinks (one refinement alone can keep > half of it)
        fine_grid = np.linspace(lo, hi, 11)
        fine = _sweep(solve, levels, k, row, fine_grid)
        sub_steps = np.linalg.norm(np.diff(fine, axis=0), axis=1)
        j = int(np.argmax(sub_steps))
        lo, hi = fine_grid[j], fine_grid[j + 1]
    sub = float(sub_steps.max())
    scale = max(1.0, float(np.linalg.norm(ys, axis=1).max()))
    return float(steps[i] / (h * scale)), float(steps[i]), sub


@settings(max_examples=12, deadline=None)
@given(seeds, st.booleans())
def test_output_is_continuous_as_an_activation_goes_from_0_to_1(seed: int, whole: bool) -> None:
    rng = np.random.default_rng(seed)
    levels = [random_level(rng, int(m), f"L{k}") for k, m in enumerate(rng.integers(1, 6, 4))]
    levels.append(random_level(rng, N, "damping", kind="ones"))
    k = int(rng.integers(0, 4))
    row = None if whole else int(rng.integers(0, levels[k].J.shape[0]))
    solver = IcatSolver()
    slope, step, sub = _continuity_metrics(lambda L: solver.solve(L).ydot, levels, k, row)
    # Bounded change: slope is limited by the damping band (about 1/s_th), far from a jump.
    assert slope < 1000.0
    # And no hidden jump: refining the worst step shrinks it (a jump would stay whole).
    assert sub <= 0.5 * step + 1e-12


def test_continuity_check_detects_a_hard_switch() -> None:
    """The same metric flags the classic hierarchy, where a task switches on as a step."""
    rng = np.random.default_rng(3)
    levels = [*stacked_levels(rng, [3, 2]), random_level(rng, N, "damping", kind="ones")]
    _, step, sub = _continuity_metrics(lambda L: classic_hierarchy(L)[0], levels, 1, 0)
    assert sub > 0.9 * step  # the worst step does not shrink when refined: a jump


@settings(max_examples=50, deadline=None)
@given(seeds, st.lists(st.integers(1, 6), min_size=1, max_size=6), st.integers(1, 8))
def test_inactive_level_does_not_over_constrain(seed: int, ms: list[int], m0: int) -> None:
    rng = np.random.default_rng(seed)
    levels = [random_level(rng, m, f"L{k}") for k, m in enumerate(ms)]
    dead = TaskLevel("inactive", rng.normal(size=(m0, N)), 1e3 * rng.normal(size=m0), np.zeros(m0))
    pos = int(rng.integers(0, len(levels) + 1))
    solver = IcatSolver()
    base = solver.solve(levels)
    more = solver.solve([*levels[:pos], dead, *levels[pos:]])
    np.testing.assert_array_equal(more.ydot, base.ydot)
    np.testing.assert_array_equal(
        more.projectors[pos], more.projectors[pos - 1] if pos else np.eye(N)
    )


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(2, 6))
def test_zero_activation_rows_cost_nothing(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    top = random_level(rng, 3, "top")
    lv = random_level(rng, m, "mixed")
    lv.A[0] = 0.0
    lv.A[1] = max(lv.A[1], 0.3)
    keep = lv.A > 0
    pruned = TaskLevel("pruned", lv.J[keep], lv.xdot[keep], lv.A[keep])
    solver = IcatSolver()
    np.testing.assert_allclose(
        solver.solve([top, lv]).ydot, solver.solve([top, pruned]).ydot, atol=1e-12
    )


def _feasible_box(y1: np.ndarray, rng: np.random.Generator) -> VelocityBounds:
    """Bounds that contain 0 and y1 with some margin, tight enough to be hit by greedy levels."""
    upper = np.maximum(y1, 0.0) + rng.uniform(0.05, 0.3, N)
    lower = np.minimum(y1, 0.0) - rng.uniform(0.05, 0.3, N)
    return VelocityBounds(lower, upper)


@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(1, 4))
def test_saturation_keeps_a_feasible_top_task_exact(seed: int, m1: int) -> None:
    rng = np.random.default_rng(seed)
    top = stacked_levels(rng, [m1])[0]
    solver = IcatSolver()
    bounds = _feasible_box(solver.solve([top]).ydot, rng)
    greedy = [random_level(rng, 5, "greedy", kind="ones", scale=100.0), random_level(rng, 8, "d")]
    y = solver.solve([top, *greedy], bounds).ydot
    assert np.all(y <= bounds.upper + 2e-9) and np.all(y >= bounds.lower - 2e-9)
    np.testing.assert_allclose(top.J @ y, top.xdot, atol=1e-9)


def test_final_uniform_rescale_would_break_the_top_task() -> None:
    """Why per-level scaling: rescaling the unsaturated result shrinks the top task too."""
    rng = np.random.default_rng(7)
    top = stacked_levels(rng, [3])[0]
    solver = IcatSolver()
    bounds = _feasible_box(solver.solve([top]).ydot, rng)
    levels = [top, random_level(rng, 5, "greedy", kind="ones", scale=100.0)]
    y_free = IcatSolver(IcatConfig(saturation="none")).solve(levels).ydot
    factor = min(1.0, float(np.min(np.where(y_free > 0, bounds.upper / y_free, np.inf))))
    factor = min(factor, float(np.min(np.where(y_free < 0, bounds.lower / y_free, np.inf))))
    assert factor < 0.5  # the greedy level does not fit...
    assert np.linalg.norm(top.J @ (factor * y_free) - top.xdot) > 0.1  # ...rescale breaks top
    y = solver.solve(levels, bounds).ydot
    np.testing.assert_allclose(top.J @ y, top.xdot, atol=1e-9)  # per-level scaling does not


@settings(max_examples=60, deadline=None)
@given(seeds, st.integers(1, 4), st.lists(st.integers(1, 8), min_size=1, max_size=4))
def test_lower_levels_cannot_take_budget_from_a_saturated_top(
    seed: int, m1: int, lower: list[int]
) -> None:
    rng = np.random.default_rng(seed)
    top = stacked_levels(rng, [m1], scale=5.0)[0]
    width = rng.uniform(0.05, 0.5, N)
    bounds = VelocityBounds(-width, width)
    rest = [random_level(rng, m, f"L{k}", scale=30.0) for k, m in enumerate(lower)]
    solver = IcatSolver()
    alone = solver.solve([top], bounds).ydot
    full = solver.solve([top, *rest], bounds).ydot
    np.testing.assert_allclose(top.J @ full, top.J @ alone, atol=1e-8)
    assert np.all(np.abs(full) <= width + 2e-9)
    # the top level kept its direction: a scaled copy of its unbounded correction
    free = solver.solve([top]).ydot
    alpha = float(alone @ free / (free @ free))
    assert 0.0 <= alpha <= 1.0 + 1e-12
    np.testing.assert_allclose(alone, alpha * free, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_bound_excluding_zero_is_never_left_further(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lower, upper = -np.ones(N), np.ones(N)
    lower[0], upper[0] = 0.2, 0.8  # braking: joint 0 must move forward
    levels = [random_level(rng, int(m), f"L{k}") for k, m in enumerate(rng.integers(1, 6, 4))]
    y = IcatSolver().solve(levels, VelocityBounds(lower, upper)).ydot
    assert y[0] >= -1e-11 and y[0] <= 0.8 + 2e-9
    assert np.all(np.abs(y[1:]) <= 1.0 + 2e-9)


def test_unbounded_components_and_none_saturation() -> None:
    rng = np.random.default_rng(0)
    levels = [random_level(rng, 4, "a", scale=10.0), random_level(rng, 8, "d")]
    free = IcatSolver().solve(levels).ydot
    inf = VelocityBounds(np.full(N, -np.inf), np.full(N, np.inf))
    np.testing.assert_array_equal(IcatSolver().solve(levels, inf).ydot, free)
    tight = VelocityBounds(np.full(N, -1e-3), np.full(N, 1e-3))
    none = IcatSolver(IcatConfig(saturation="none")).solve(levels, tight).ydot
    np.testing.assert_array_equal(none, free)


def test_buffers_mode_gives_same_numbers_without_copies() -> None:
    rng = np.random.default_rng(1)
    levels = [random_level(rng, 3, "a"), random_level(rng, 5, "b")]
    ref = IcatSolver().solve(levels)
    fast = IcatSolver(IcatConfig(copy_result=False))
    out = fast.solve(levels)
    assert isinstance(out, SolveResult)
    np.testing.assert_array_equal(out.ydot, ref.ydot)
    for P, R in zip(out.projectors, ref.projectors, strict=True):
        np.testing.assert_array_equal(P, R)
    assert fast.solve(levels).ydot is out.ydot  # the same buffer, reused


def test_bad_inputs_raise_clear_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(SolverError, match="cols"):
        IcatSolver().solve([TaskLevel("narrow", rng.normal(size=(2, 6)), np.zeros(2), np.ones(2))])
    with pytest.raises(SolverError, match="bounds"):
        IcatSolver().solve([random_level(rng, 2)], VelocityBounds(-np.ones(3), np.ones(3)))
    for bad in ({"lambda_": 0.0}, {"s_th": -1.0}, {"eta": float("nan")}, {"saturation": "clip"}):
        with pytest.raises(ConfigError):
            IcatConfig(**bad)  # type: ignore[arg-type]
    assert np.all(IcatSolver().solve([]).ydot == 0.0)
