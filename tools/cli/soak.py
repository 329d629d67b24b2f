"""``youbot-hil soak``: a long process-mode run toward a far goal, and its figures.

The coordinator, the agents (each with its simulated youBot) and the MoCap server run as
processes over UDP on 127.0.0.1, as ``demo --processes`` runs them, for ``--minutes``
(default 30) on the packaged ``soak`` scenario (the seed's group, its obstacle, then a
straight run toward a goal 300 m ahead: never reached in 30 minutes at 0.15 m/s). No
Rerun recording is made (it would grow with the run). While it runs the parent samples
every process's resident memory every 5 s (tools/demo/processes/memory.py).

Printed at the end, with the goals of issue 14 and whether each was met:

* faults (none);
* each agent's arm deadline miss ratio (at most 0.1 %) and its longest run of misses in a
  row (at most 3), with the arm and base step times;
* each process's resident memory one minute after the start, at the end, and its growth
  since that minute (at most 5 %).

``--json PATH`` writes the demo's results with a ``soak`` section (the figures and the
verdicts). Exit code: 0 every goal met, 3 a fault stopped the group, 1 the run ended
without a fault but a goal was missed, 130 Ctrl-C (the figures so far are printed).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any, TextIO

from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli import status
from youbot_hil.tools.demo.results import write_json
from youbot_hil.tools.demo.scenario import load_scenario

MAX_MISS_RATIO = 0.001
"""Goal: arm deadline misses per arm tick, every agent."""
MAX_MISSES_IN_A_ROW = 3
"""Goal: the longest run of late arm ticks (the default deadline budget)."""
MAX_MEMORY_GROWTH = 0.05
"""Goal: resident memory growth of every process after the first minute."""


def soak_scenario_path() -> Path:
    """The packaged soak scenario."""
    return Path(str(resources.files("youbot_hil.tools").joinpath("scenarios/soak.toml")))


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil soak``."""
    p.add_argument("--minutes", type=cli_args.real(0.0, 1440.0, lo_open=True, unit="min"),
                   default=30.0, help="how long to run [min] (default 30)")  # fmt: skip
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario TOML (default: the packaged soak.toml)")  # fmt: skip
    p.add_argument("--seed", type=cli_args.SEED, default=0, help="seed of noise and faults")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--max-misses", type=cli_args.integer(1, 10_000), default=None, metavar="N",
        help="each agent's deadline budget, arm ticks late in a row (default 3, the agent's)",
    )  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the soak, print its figures; the exit code says whether its goals were met."""
    from youbot_hil.tools.demo.processes.run import (
        MAX_CONSECUTIVE_MISSES,
        ProcessDemo,
        run_to_results,
    )

    seconds = 60.0 * float(args.minutes)
    scenario = load_scenario(args.scenario if args.scenario is not None else soak_scenario_path())
    scenario = replace(scenario, duration_s=seconds)
    if not args.quiet:
        print(f"soak: {args.minutes:g} min of {scenario.name} in processes; figures at the end "
              "(Ctrl-C stops early and prints them)", file=sys.stderr)  # fmt: skip
    budget = args.max_misses or MAX_CONSECUTIVE_MISSES
    progress = None if args.quiet else sys.stderr
    demo = ProcessDemo(scenario, seed=args.seed, progress=progress, max_consecutive_misses=budget)
    results = run_to_results(demo, seconds, "soak")
    figures = soak_figures(results)
    print_soak(figures, sys.stdout)
    if args.json is not None:
        write_json({**results, "soak": figures}, args.json)
        print(f"wrote {args.json}")
    if results["run"].get("end") == "interrupted":
        return status.INTERRUPTED
    if results["faults"]:
        return status.FAULT
    return status.OK if all(g["met"] for g in figures["goals"]) else status.GOAL_NOT_REACHED


def soak_figures(results: dict[str, Any]) -> dict[str, Any]:
    """The soak's figures from a process demo's results, and each goal's verdict."""
    names = [k[: -len("_arm")] for k in results["timing"] if k.endswith("_arm")]
    loops: dict[str, dict[str, Any]] = {}
    for key, t in results["timing"].items():
        loops[key] = {
            "ticks": t.get("ticks", 0),
            "miss_ratio": t.get("miss_ratio", 0.0),
            "max_consecutive_misses": t.get("max_consecutive_misses", 0),
            "step_mean_us": t.get("step_mean_us"),
            "step_p99_us": t.get("step_p99_us"),
            "step_max_us": t.get("step_max_us"),
        }
    memory = results.get("memory", {})
    faults = [f"{f.get('code')} ({f.get('source')}, {f.get('time_s', 0.0):.1f} s)"
              for f in results["faults"]]  # fmt: skip
    arm = [loops.get(f"{n}_arm", {}) for n in names]
    worst_ratio = max((a.get("miss_ratio", 0.0) for a in arm), default=0.0)
    worst_row = max((a.get("max_consecutive_misses", 0) for a in arm), default=0)
    growths = [m["growth_after_settle"] for m in memory.values()
               if m.get("growth_after_settle") is not None]  # fmt: skip
    worst_growth = max(growths, default=math.nan)
    goals = [
        {"goal": "no fault", "value": len(faults), "met": not faults},
        {"goal": f"arm misses <= {100 * MAX_MISS_RATIO:.1f} %", "value": worst_ratio,
         "met": worst_ratio <= MAX_MISS_RATIO},
        {"goal": f"<= {MAX_MISSES_IN_A_ROW} misses in a row", "value": worst_row,
         "met": worst_row <= MAX_MISSES_IN_A_ROW},
        {"goal": f"memory growth after 1 min <= {100 * MAX_MEMORY_GROWTH:.0f} %",
         "value": None if math.isnan(worst_growth) else worst_growth,
         "met": bool(growths) and worst_growth <= MAX_MEMORY_GROWTH},
    ]  # fmt: skip
    return {
        "wall_s": results["run"].get("wall_s"),
        "sim_time_s": results["run"].get("sim_time_s"),
        "end": results["run"].get("end"),
        "final_object_error_m": results.get("final_object_error_m"),
        "faults": faults,
        "loops": loops,
        "memory": memory,
        "goals": goals,
    }


def print_soak(figures: dict[str, Any], out: TextIO) -> None:
    """The soak's table."""
    w = out.write
    w(f"soak: {figures['sim_time_s'] or 0.0:.0f} s run ({figures['end']}), "
      f"faults: {', '.join(figures['faults']) or 'none'}\n")  # fmt: skip
    w(f"{'loop':<18}{'ticks':>9}{'miss %':>9}{'in a row':>10}{'mean us':>10}{'p99 us':>10}"
      f"{'max us':>10}\n")  # fmt: skip
    for name, t in figures["loops"].items():
        w(f"{name:<18}{t['ticks']:>9}{100 * t['miss_ratio']:>9.3f}"
          f"{t['max_consecutive_misses']:>10}{_us(t['step_mean_us'])}{_us(t['step_p99_us'])}"
          f"{_us(t['step_max_us'])}\n")  # fmt: skip
    w(f"{'process':<18}{'RSS 1 min MB':>14}{'end MB':>10}{'max MB':>10}{'growth':>9}\n")
    for name, m in figures["memory"].items():
        g = m["growth_after_settle"]
        growth = "-" if g is None else f"{100 * g:+.1f} %"
        w(f"{name:<18}{_mb(m['rss_settled_kb']):>14}{_mb(m['rss_end_kb']):>10}"
          f"{_mb(m['rss_max_kb']):>10}{growth:>9}\n")  # fmt: skip
    for g in figures["goals"]:
        w(f"{'met' if g['met'] else 'NOT MET':<9}{g['goal']}: {_value(g['value'])}\n")


def _us(v: float | None) -> str:
    return f"{'-':>10}" if v is None else f"{v:>10.0f}"


def _mb(kb: int | None) -> str:
    return "-" if kb is None else f"{kb / 1024:.1f}"


def _value(v: Any) -> str:
    if v is None:
        return "not measured (run shorter than a minute)"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
