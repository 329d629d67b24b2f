"""``youbot-hil rehearse``: the documented deployment on this machine, out of namespaces.

One network namespace per host (coordinator, Motive, one per robot) on a private bridge,
each host on its own monotonic clock (``--clock-skew S``: host k of n runs S*(k+1)/n ahead);
every process started with the deployment's commands and files (tools/rehearse/plan.py),
each robot's ``tool_offset`` from ``youbot-hil calibrate grasp``; each robot host's internal
bus (``--robot-bus``) is its emulated EtherCAT chain, its CAN bus, or none (the simulated
robot inside the agent). Prints the demo's results table; ``--json`` has the demo's keys
plus ``hosts`` and ``calibration``. Needs root (network and time namespaces); without it: a
message and exit 2. Exit codes as ``demo``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli.demo import exit_code
from youbot_hil.tools.rehearse.plan import CAN_URL, ROBOT_BUSES


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil rehearse``."""
    p.add_argument("--scenario", type=Path, default=None, help="scenario TOML (default: packaged)")
    p.add_argument(
        "--seed", type=cli_args.SEED, default=0, help="seed of noise and faults (default 0)"
    )
    p.add_argument(
        "--duration", type=cli_args.DURATION, default=None, help="time limit of the run [s]"
    )
    p.add_argument(
        "--clock-skew", type=cli_args.real(-1e6, 1e6, unit="s"), default=0.0, metavar="S",
        help="spread the hosts' monotonic clocks up to S seconds apart (negative: behind)",
    )  # fmt: skip
    p.add_argument(
        "--max-misses", type=cli_args.integer(1, 10_000), default=None, metavar="N",
        help="each agent's deadline budget, arm ticks late in a row (default: the process "
             "demo's; raise it on a loaded machine)",
    )  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="the deployment folder (default: a temporary one, kept on failure)",
    )
    p.add_argument(
        "--robot-bus", choices=ROBOT_BUSES, default="ethercat",
        help="each robot host's internal bus: 'ethercat' (default: the robot's emulated "
             "EtherCAT chain on a veth pair in its namespace, in its own process, the agent "
             "on real pysoem, as deploy/robot_*.toml configure it), 'can' (the robot's "
             "simulated CAN controllers in their own process, the agent's CAN transport, "
             f"on the udp_multicast bus {CAN_URL} routed to the host's loopback) or "
             "'in-process' (the simulated robot inside the agent's process; no pysoem needed)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Rehearse, print the table, write the JSON; the demo's exit codes."""
    from youbot_hil.common.optional import require
    from youbot_hil.control import jit
    from youbot_hil.tools.demo.results import print_table, write_json
    from youbot_hil.tools.demo.scenario import load_scenario
    from youbot_hil.tools.rehearse.netns import check_permitted
    from youbot_hil.tools.rehearse.run import run_rehearsal

    check_permitted()  # before anything slow: no namespaces, no rehearsal (exit 2)
    if args.robot_bus == "ethercat":
        require("pysoem", "rehearse --robot-bus ethercat (the default; in-process needs none)")
    scenario = load_scenario(args.scenario)
    if not args.quiet:
        print("rehearse: loading the control kernels (compiling them once if not cached)",
              file=sys.stderr)  # fmt: skip
    jit.warmup()  # every host loads them from the warm cache
    results = run_rehearsal(scenario, args)
    print_table(results, sys.stdout)
    for h in results["hosts"]:
        print(f"host {h['name']:<12} {h['netns']:<22} {h['address']:<12} "
              f"clock {h['clock_offset_s']:+.1f} s")  # fmt: skip
    if args.json is not None:
        write_json(results, args.json)
        print(f"wrote {args.json}")
    return exit_code(results)
