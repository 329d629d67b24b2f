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
Exit code (tools/cli/status.py): 0 the goal reached without a fault, 1 the run ended (time
limit) without reaching it, 3 a fault stopped the group, 4 a body or the carried object went
into an obstacle (negative clearance; ``results["failure"]`` says where), 130 Ctrl-C: the
run stops where it is (process mode: the coordinator stops the agents and every process
writes its part) and the partial results are printed and written to ``--json`` as usual,
with ``run.end`` = "interrupted".
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Any

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli import status
from youbot_hil.tools.demo.lockstep import LockstepDemo, lockstep_results
from youbot_hil.tools.demo.results import print_table, write_json
from youbot_hil.tools.demo.scenario import MAX_AGENTS, load_scenario, with_agents
from youbot_hil.tools.demo.world import BACKENDS
from youbot_hil.tools.telemetry import add_rerun_arguments, telemetry_from_args


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil demo``."""
    p.add_argument("--scenario", type=Path, default=None, help="scenario TOML (default: packaged)")
    p.add_argument(
        "--seed", type=cli_args.SEED, default=0, help="seed of noise and faults (default 0)"
    )
    p.add_argument(
        "--duration", type=cli_args.DURATION, default=None, help="simulated time limit [s]"
    )
    p.add_argument("--agents", type=cli_args.integer(2, MAX_AGENTS), default=None,
                   help=f"number of agents, 2-{MAX_AGENTS} (default: the scenario's)")  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--realtime", action="store_true", help="pace the run on the wall clock")
    p.add_argument(
        "--processes", action="store_true", help="coordinator, agents, MoCap as processes (UDP)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--max-misses", type=cli_args.integer(1, 10_000), default=None, metavar="N",
        help="--processes: each agent's deadline budget, arm ticks late in a row (default 3, "
             "the agent's; raise it on a loaded machine)",
    )  # fmt: skip
    p.add_argument("--backend", choices=BACKENDS, default="auto",
                   help="lockstep: how the drivers reach the simulated firmware: direct (the "
                        "process image, no bus), can-virtual (CAN frames on a python-can "
                        "virtual bus), auto (direct unless the scenario has CAN frame "
                        "faults)")  # fmt: skip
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
    return exit_code(results)


def exit_code(results: dict[str, Any]) -> int:
    """130 interrupted, 4 a negative clearance, 3 a fault stopped the group, 1 the goal not
    reached, else 0."""
    if results["run"].get("end") == "interrupted":
        return status.INTERRUPTED
    if results.get("failure") is not None:
        return status.COLLISION
    if results["faults"]:
        return status.FAULT
    return status.OK if results["goal_reached"] else status.GOAL_NOT_REACHED


def _lockstep(scenario: Any, args: argparse.Namespace) -> dict[str, Any]:
    default_rrd = args.json.with_suffix(".rrd") if args.json is not None else None
    names = tuple(r.name for r in scenario.robots)
    tel = telemetry_from_args(args, "youbot-hil-demo", agents=names, default_save=default_rrd)
    demo = LockstepDemo(scenario, seed=args.seed, telemetry=tel, backend=args.backend,
                        progress=None if args.quiet else sys.stderr)  # fmt: skip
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
