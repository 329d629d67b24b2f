"""The ``youbot-hil`` command line: one parser, one module per subcommand.

Each subcommand lives in ``tools/cmd_<name>.py`` (``bench`` targets in
``tools/bench_<name>.py``) and exposes ``register(subparsers)``; the parser it adds sets
``func`` to a callable ``(argparse.Namespace) -> int``. Modules are imported when the
parser is built, so ``youbot-hil --help`` lists every subcommand.
"""

from __future__ import annotations

import argparse
import importlib
import logging
from collections.abc import Sequence

from youbot_common.errors import YoubotHilError

COMMAND_MODULES: tuple[str, ...] = (
    "tools.cmd_sim",
    "tools.cmd_jog",
    "tools.cmd_home",
    "tools.cmd_decode",
    "tools.cmd_mocap",
    "tools.cmd_keygen",
    "tools.cmd_coordinator",
    "tools.cmd_agent",
    "tools.cmd_demo",
)
BENCH_MODULES: tuple[str, ...] = ("tools.bench_driver", "tools.bench_control", "tools.bench_link")

log = logging.getLogger("youbot_hil")


def build_parser() -> argparse.ArgumentParser:
    """The full ``youbot-hil`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="youbot-hil",
        description="Hardware-in-the-loop driver for cooperating KUKA youBots.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    bench = sub.add_parser("bench", help="benchmarks that print figures (and write JSON)")
    bench_sub = bench.add_subparsers(dest="bench_target", metavar="TARGET", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(name).register(bench_sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``youbot-hil`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        code: int = args.func(args)
    except KeyboardInterrupt:
        return 130
    except YoubotHilError as exc:
        parser.exit(2, f"youbot-hil {args.command}: error: {exc}\n")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
