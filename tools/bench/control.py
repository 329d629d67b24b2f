"""``youbot-hil bench control``: time of a TPIK1 and a TPIK2 step (iCAT and HQP) against Pink.

Scenario (the default task stack of ``youbot_hil.control.tasks.stack``): the youBot starts in its
ready pose, the tool target is 0.6 m ahead, 0.3 m left and 0.1 m lower than the start; one
hemisphere obstacle (r = 0.25 m) stands 1.1 m ahead, 0.6 m left so that the obstacle task runs its
full narrow phase. A closed-loop kinematic run (iCAT, 50 Hz) records the configurations; every
solver is then timed on the same configurations, the same tool target and the same limits.

TPIK2 runs in its reduced form (the measured base twist eliminated exactly, the arm solver
on 5 columns; see ``VehicleArmController.tpik2``); ``tpik2_icat_stacked`` times the literal
form (vehicle level on top, 8 columns) for comparison.

A step is what one control tick costs: model kinematics + task evaluation + solve
(TPIK1 -> base twist; TPIK2 with the measured base twist on top -> arm joint velocities).
Pink (pin-pink) solves one weighted QP on the same Pinocchio model per step, timed with every QP
back-end of PINK_SOLVERS that qpsolvers has here; the fastest in the run is the baseline:
``Configuration.update`` (its kinematics) + ``solve_ik`` with a FrameTask on the same tool frame
and target, a small PostureTask toward the same ready pose, ConfigurationLimit and
VelocityLimit (the same joint position and velocity limits).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.common.errors import SolverError
from youbot_hil.common.optional import require
from youbot_hil.control import jit
from youbot_hil.control.agent.vehicle_arm import Solver, VehicleArmController, youbot_solvers
from youbot_hil.control.model.levels import FloatArray
from youbot_hil.control.model.youbot import READY_POSE, YoubotModel
from youbot_hil.control.solvers.hqp import HqpSolver
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.control.tasks.stack import default_stack
from youbot_hil.tools.cli import args as cli_args

DT = 0.02  # [s] TPIK1 period of the recorded run
ATOM_SLOWDOWN = (4.0, 6.0)  # Atom D510 vs this machine, per core (assumed range)
ARM_PERIOD_US = 4000.0  # 250 Hz


def _controller(solver: Solver, arm_solver: Solver | None = None) -> VehicleArmController:
    model = YoubotModel()
    model.update(model.neutral())
    target = model.tool_placement()
    target.translation += np.array([0.6, 0.3, -0.1])
    stack = default_stack(model, target, [Hemisphere((1.1, 0.6, 0.0), 0.25)])
    return VehicleArmController(model, stack.manager, stack.tool, solver, arm_solver)


def _record(n: int) -> list[tuple[FloatArray, FloatArray]]:
    """(q, measured base twist) along a closed-loop run."""
    ctrl = _controller(*youbot_solvers())
    q = ctrl.model.neutral()
    out = []
    for k in range(n):
        base = ctrl.tpik1(q, k * DT).base_twist
        arm = ctrl.tpik2(q, base, k * DT)
        out.append((q.copy(), base.copy()))
        c, s = np.cos(q[7]), np.sin(q[7])
        q[:5] += DT * arm
        q[5] += DT * (c * base[0] - s * base[1])
        q[6] += DT * (s * base[0] + c * base[1])
        q[7] += DT * base[2]
    return out


def _time(fn: Callable[[int], object], n: int, warmup: int) -> FloatArray:
    for i in range(warmup):
        fn(i)
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        ts[i] = time.perf_counter() - t0
    return ts


def _tpik1_step(
    ctrl: VehicleArmController, samples: list[tuple[FloatArray, FloatArray]]
) -> Callable[[int], object]:
    return lambda i: ctrl.tpik1(samples[i % len(samples)][0], 10.0)


def _tpik2_step(
    ctrl: VehicleArmController, samples: list[tuple[FloatArray, FloatArray]]
) -> Callable[[int], object]:
    return lambda i: ctrl.tpik2(*samples[i % len(samples)], 10.0)


PINK_SOLVERS = ("daqp", "quadprog", "proxqp", "osqp", "piqp")
"""QP back-ends Pink is timed with when qpsolvers has them; the fastest is the baseline."""


def _pink_step(
    samples: list[tuple[FloatArray, FloatArray]], solver: str
) -> Callable[[int], object]:
    pink = require("pink", "bench control (the Pink baseline)")
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask

    ctrl = _controller(youbot_solvers()[0])
    model = ctrl.model
    target = ctrl.tool_task.target  # type: ignore[attr-defined]
    ready = model.to_pinocchio(np.array([*READY_POSE, 0.0, 0.0, 0.0]))
    conf = pink.Configuration(model.model, model.data, ready, copy_data=True)
    frame = FrameTask("tool", position_cost=1.0, orientation_cost=1.0)
    frame.set_target(target)
    posture = PostureTask(cost=1e-3)
    posture.set_target(ready)
    limits = [ConfigurationLimit(model.model), VelocityLimit(model.model)]
    qs = [model.to_pinocchio(q) for q, _ in samples]

    def step(i: int) -> object:
        conf.update(qs[i % len(qs)])
        return pink.solve_ik(conf, [frame, posture], DT, solver=solver, limits=limits)

    return step


def _breakdown(
    ctrl: VehicleArmController, samples: list[tuple[FloatArray, FloatArray]], n: int
) -> dict[str, float]:
    """Median split of a reduced TPIK2 step [us]: model kinematics + task evaluation (the
    stack fill) vs the rest (iCAT solve, bounds, bookkeeping) = step - fill."""
    stack, ap = ctrl._stack, ctrl._ap2  # internals: the same fill the step runs

    def fill(i: int) -> object:
        q, _ = samples[i % len(samples)]
        ctrl.model.update(q)
        return stack.fill_indices(ctrl.model, ap)

    step = _tpik2_step(ctrl, samples)
    step(0)  # sets ap for the hierarchy (vehicle level eliminated)
    t_fill = float(np.median(_time(fill, n, 10))) * 1e6
    t_step = float(np.median(_time(step, n, 10))) * 1e6
    return {
        "model_and_tasks_us": t_fill,
        "solve_and_rest_us": t_step - t_fill,
        "step_us": t_step,
    }


def run(iterations: int = 2000, warmup: int = 100) -> dict[str, Any]:
    """Run the benchmark; returns the JSON-ready result dict (times in microseconds)."""
    t0 = time.perf_counter()
    warm = jit.warmup()  # compile or load the kernels before anything is timed
    jit_info = {
        "enabled": jit.enabled(),
        "warmup_s": time.perf_counter() - t0,
        "warmup_parts_s": warm,
    }
    samples = _record(max(50, min(iterations, 400)))
    steps: dict[str, Callable[[int], object]] = {}
    tpik1, tpik2 = youbot_solvers(copy_result=False)
    pairs: dict[str, tuple[Solver, Solver | None]] = {
        "icat": (tpik1, tpik2),
        "qp": (HqpSolver(), HqpSolver(n=5)),
        "icat_stacked": (youbot_solvers(copy_result=False)[0], None),
    }
    breakdown: dict[str, float] = {}
    for name, (solver, arm_solver) in pairs.items():
        c1, c2 = _controller(solver, None), _controller(solver, arm_solver)
        if name == "icat":
            breakdown = _breakdown(_controller(solver, arm_solver), samples, iterations)
        if name != "icat_stacked":
            steps[f"tpik1_{name}"] = _tpik1_step(c1, samples)
        steps[f"tpik2_{name}"] = _tpik2_step(c2, samples)
    pink_failed: dict[str, str] = {}
    for backend in _pink_solvers():
        step = _pink_step(samples, backend)
        try:
            step(0)  # a back-end that cannot solve this problem is reported, not timed
        except Exception as exc:  # qpsolvers/Pink raise several types for a failed solve
            pink_failed[backend] = f"{type(exc).__name__}: {exc}"
            continue
        steps[f"pink_{backend}"] = step
    if not any(k.startswith("pink_") for k in steps):
        raise SolverError(f"bench control: Pink solved with no QP back-end: {pink_failed}")
    results: dict[str, Any] = {}
    for name, fn in steps.items():
        ts = _time(fn, iterations, warmup) * 1e6
        results[name] = {"median_us": float(np.median(ts)), "p99_us": float(np.percentile(ts, 99))}
    pink_runs = {k: v for k, v in results.items() if k.startswith("pink_")}
    fastest = min(pink_runs, key=lambda k: pink_runs[k]["median_us"])
    results["pink"] = dict(pink_runs[fastest])  # the baseline: Pink with its fastest back-end
    pink_med = results["pink"]["median_us"]
    ratios = {
        f"{k}_vs_pink": v["median_us"] / pink_med
        for k, v in results.items()
        if not k.startswith("pink")
    }
    ratios["tpik2_vs_pink"] = ratios["tpik2_icat_vs_pink"]
    ratios["tpik1_vs_pink"] = ratios["tpik1_icat_vs_pink"]
    return {
        "iterations": iterations,
        "scenario": "default stack, 1 obstacle in reach, 6-D tool target 0.69 m away",
        "steps": results,
        "pink_baseline": {
            "solver": fastest.removeprefix("pink_"),
            "timed": sorted(k.removeprefix("pink_") for k in pink_runs),
            "failed": pink_failed,
        },
        "ratios": ratios,
        "atom_d510": _atom(results),
        "tpik2_icat_breakdown": breakdown,
        "jit": jit_info,
    }


def _pink_solvers() -> list[str]:
    """The back-ends of :data:`PINK_SOLVERS` that qpsolvers can use here."""
    import qpsolvers

    return [s for s in PINK_SOLVERS if s in qpsolvers.available_solvers]


def _atom(results: dict[str, Any]) -> dict[str, Any]:
    """Estimated TPIK2 (iCAT) p99 on the Atom and its share of the 4 ms 250 Hz period."""
    p99 = results["tpik2_icat"]["p99_us"]
    med = results["tpik2_icat"]["median_us"]
    lo, hi = ATOM_SLOWDOWN
    return {
        "assumed_slowdown": [lo, hi],
        "tpik2_icat_median_us": [med * lo, med * hi],
        "tpik2_icat_p99_us": [p99 * lo, p99 * hi],
        "share_of_250hz_period": [p99 * lo / ARM_PERIOD_US, p99 * hi / ARM_PERIOD_US],
    }


def _print(res: dict[str, Any]) -> None:
    print(f"control bench: {res['iterations']} steps each; {res['scenario']}")
    base = res["pink_baseline"]
    print(f"baseline: Pink with its fastest QP back-end in this run, {base['solver']} "
          f"(timed: {', '.join(base['timed'])})")  # fmt: skip
    for solver, why in base["failed"].items():
        print(f"  Pink with {solver} failed on this problem: {why}")
    w = max(len(name) for name in res["steps"])
    print(f"{'step':<{w}} {'median [us]':>12} {'p99 [us]':>10} {'vs Pink':>8}")
    for name, r in res["steps"].items():
        ratio = r["median_us"] / res["steps"]["pink"]["median_us"]
        print(f"{name:<{w}} {r['median_us']:>12.1f} {r['p99_us']:>10.1f} {ratio:>8.2f}")
    b = res["tpik2_icat_breakdown"]
    print(
        f"tpik2_icat split: model + tasks {b['model_and_tasks_us']:.1f} us, solve + rest "
        f"{b['solve_and_rest_us']:.1f} us (of {b['step_us']:.1f} us)"
    )
    j = res["jit"]
    print(
        f"compiled kernels: {'on' if j['enabled'] else 'off (numpy reference)'}; warm-up "
        f"{j['warmup_s']:.2f} s (compile on first use, else numba's disk cache)"
    )
    a = res["atom_d510"]
    lo, hi = a["assumed_slowdown"]
    print(
        f"Atom D510 (assumed {lo:g}-{hi:g}x slower per core): a TPIK2 (iCAT) step would take "
        f"{a['tpik2_icat_median_us'][0]:.0f}-{a['tpik2_icat_median_us'][1]:.0f} us median, "
        f"{a['tpik2_icat_p99_us'][0]:.0f}-{a['tpik2_icat_p99_us'][1]:.0f} us p99, i.e. "
        f"{100 * a['share_of_250hz_period'][0]:.0f}-{100 * a['share_of_250hz_period'][1]:.0f}% "
        "of the 4 ms period of a 250 Hz arm loop (TPIK1 runs at the 50 Hz base rate, on the "
        "other core or between arm ticks)."
    )


def _main(args: argparse.Namespace) -> int:
    require("pink", "bench control (the Pink baseline)")  # before minutes of timing, not after
    res = run(args.iterations, args.warmup)
    _print(res)
    if args.json is not None:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil bench control``."""
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument(
        "--iterations", type=cli_args.integer(1, 10**7), default=2000, help="timed steps per solver"
    )
    p.add_argument(
        "--warmup", type=cli_args.integer(0, 10**7), default=100, help="untimed steps first"
    )
    p.set_defaults(func=_main)
