"""``youbot-hil demo``: the seed experiment (two youBots carry one object past an obstacle).

Lockstep by default (one VirtualClock, deterministic for a given ``--seed``): coordinator,
agents, simulated youBots on their own virtual CAN buses, simulated MoCap through the same
NatNet bytes in-process. ``--realtime`` paces the same scheduler on the wall clock (still
deterministic; ``run.late_ticks`` / ``run.max_lag_ms`` say whether the CPU kept up).
``--processes`` runs the coordinator, the agents (each with its simulated youBot) and the
MoCap server as separate processes over UDP on 127.0.0.1, on the wall clock (see
tools/demo/processes/run.py); the same results keys, and the same telemetry: every process logs
its part of one Rerun recording (merged into the .rrd afterwards; a viewer at --rerun-connect
merges the streams), results["telemetry"]["processes"] has each one's logged/dropped counts.

Prints a results table; ``--json PATH`` writes them (tools/demo/results.py lists the keys);
a Rerun recording is saved next to the JSON unless ``--rerun-save`` says otherwise.
Exit code 0 when the goal was reached without a fault, 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Any

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.tools.demo.lockstep import LockstepDemo, lockstep_results
from youbot_hil.tools.demo.results import print_table, write_json
from youbot_hil.tools.demo.scenario import load_scenario, with_agents
from youbot_hil.tools.telemetry import add_rerun_arguments, telemetry_from_args


def register(sub: Any) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser("demo", help="the seed experiment: two youBots carry one object")
    p.add_argument("--scenario", type=Path, default=None, help="scenario TOML (default: packaged)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and faults (default 0)")
    p.add_argument("--duration", type=float, default=None, help="simulated time limit [s]")
    p.add_argument("--agents", type=int, default=None, help="number of agents (default: all)")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--realtime", action="store_true", help="pace the run on the wall clock")
    p.add_argument(
        "--processes", action="store_true", help="coordinator, agents, MoCap as processes (UDP)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_rerun_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the demo, print the table, write the JSON; exit 0 on success."""
    scenario = load_scenario(args.scenario)
    if args.agents is not None:
        scenario = with_agents(scenario, args.agents)
    if args.processes:
        try:
            procs = importlib.import_module("youbot_hil.tools.demo.processes.run")
        except ImportError as exc:
            raise ConfigError(f"--processes is not available in this build: {exc}") from exc
        results = procs.run_processes(scenario, args)
    else:
        results = _lockstep(scenario, args)
    print_table(results, sys.stdout)
    if args.json is not None:
        write_json(results, args.json)
        print(f"wrote {args.json}")
    ok = results["goal_reached"] and not results["faults"]
    return 0 if ok else 1


def _lockstep(scenario: Any, args: argparse.Namespace) -> dict[str, Any]:
    default_rrd = args.json.with_suffix(".rrd") if args.json is not None else None
    names = tuple(r.name for r in scenario.robots)
    tel = telemetry_from_args(args, "youbot-hil-demo", agents=names, default_save=default_rrd)
    demo = LockstepDemo(
        scenario, seed=args.seed, telemetry=tel, progress=None if args.quiet else sys.stderr
    )
    if args.realtime:
        demo.pace(WallClock())
    try:
        demo.start()
        demo.run(args.duration)
    finally:
        demo.close()
        tel.close()
    stats = tel.stats
    info: dict[str, Any] = {
        "logged": stats.logged,
        "dropped": stats.dropped,
        "errors": stats.errors,
    }
    if default_rrd is not None or args.rerun_save is not None:
        info["rrd"] = str(args.rerun_save or default_rrd)
    return lockstep_results(demo, info)
