"""iCAT and the hierarchical QP on the same problems (TPIK.md): agreement and bounds."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from tpik_problems import N, random_level, stacked_levels

from youbot_hil.control.model.levels import TaskLevel, VelocityBounds
from youbot_hil.control.solvers.hqp import HqpConfig, HqpSolver
from youbot_hil.control.solvers.icat import IcatConfig, IcatSolver

seeds = st.integers(0, 2**32 - 1)
sizes = st.lists(st.integers(1, 4), min_size=1, max_size=4).filter(lambda s: sum(s) <= N)


def _binary(levels: list[TaskLevel], rng: np.random.Generator) -> list[TaskLevel]:
    """Switch some rows (or whole levels) off: binary activations, as both solvers see them."""
    out = []
    for lv in levels:
        a = (rng.uniform(size=lv.A.size) < 0.75).astype(float)
        out.append(TaskLevel(lv.name, lv.J, lv.xdot, a))
    return out


@settings(max_examples=50, deadline=None)
@given(seeds, sizes, st.sampled_from([True, False]))
def test_agree_where_no_bound_is_active_and_well_conditioned(
    seed: int, ms: list[int], fast: bool
) -> None:
    rng = np.random.default_rng(seed)
    levels = _binary(stacked_levels(rng, ms), rng)
    levels.append(TaskLevel("damping", np.eye(N), np.zeros(N), np.ones(N)))
    y_icat = IcatSolver().solve(levels).ydot
    # inactive bounds: wider than every partial sum rho_k (iCAT saturates each of them)
    partial = [np.abs(IcatSolver().solve(levels[: k + 1]).ydot) for k in range(len(levels))]
    room = np.max(partial, axis=0) + 1.0
    wide = VelocityBounds(-room, room)
    y_hqp = HqpSolver(HqpConfig(fast_path=fast)).solve(levels, wide).ydot
    np.testing.assert_allclose(y_hqp, y_icat, atol=1e-5)
    y_icat_b = IcatSolver().solve(levels, wide).ydot
    np.testing.assert_array_equal(y_icat_b, y_icat)  # inactive bounds change nothing


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 4))
@example(1531, 1)  # PIQP's default infeasibility test refused this feasible level
def test_qp_respects_bounds_that_icat_only_approaches(seed: int, m1: int) -> None:
    rng = np.random.default_rng(seed)
    levels = [
        *stacked_levels(rng, [m1], scale=5.0),
        random_level(rng, 4, "greedy", kind="ones", scale=20.0),
        TaskLevel("damping", np.eye(N), np.zeros(N), np.ones(N)),
    ]
    free = IcatSolver(IcatConfig(saturation="none")).solve(levels).ydot
    width = 0.5 * np.abs(free) + 0.01  # every component would be over its bound
    bounds = VelocityBounds(-width, width)
    unsat = IcatSolver(IcatConfig(saturation="none")).solve(levels, bounds).ydot
    assert np.any(np.abs(unsat) > width)  # iCAT without saturation leaves the box
    y_qp = HqpSolver().solve(levels, bounds).ydot
    assert np.all(np.abs(y_qp) <= width)  # the QP keeps it exactly
    y_sat = IcatSolver().solve(levels, bounds).ydot
    assert np.all(np.abs(y_sat) <= width + 2e-9)  # iCAT's scaling stays inside too...
    top = levels[0]
    r_qp = np.linalg.norm(top.xdot - top.J @ y_qp)
    r_sat = np.linalg.norm(top.xdot - top.J @ y_sat)
    assert r_qp <= r_sat + 1e-6  # ...but the QP uses the budget at least as well for the top
