"""The ``youbot-hil`` command line: one parser, one module per subcommand.

Each subcommand is a row of :data:`COMMANDS` (name, ``module:function``, help); the function
adds the subcommand's arguments to its parser and sets ``func`` to a callable
``(argparse.Namespace) -> int`` that returns an exit code of :mod:`.status`. Only the module
of the subcommand on the command line is imported (``youbot-hil --help`` imports none of
them, so it stays fast: no Pinocchio, numba, rerun or matplotlib); :func:`build_parser` with
no arguments builds the full parser.

Errors: a :class:`YoubotHilError` or an ``OSError`` (a file that cannot be read or written)
ends the command with its message and exit code 2, a safety fault with 3, Ctrl-C with 130;
no traceback for any of them (``-vv`` logs it).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata

from youbot_hil.common.errors import (
    CoordinationError,
    DeviceFault,
    MocapTimeout,
    YoubotHilError,
)
from youbot_hil.tools.cli import status


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, ``module:function`` that configures its parser, its help."""

    name: str
    target: str
    help: str


COMMANDS: tuple[Command, ...] = (
    Command("sim", "youbot_hil.tools.cli.sim:configure",
            "run a simulated youBot on a CAN bus until stopped"),
    Command("jog", "youbot_hil.tools.cli.jog:configure",
            "jog the base or one arm joint for a few seconds"),
    Command("home", "youbot_hil.tools.cli.home:configure",
            "set the arm's joint zeros (manual by default)"),
    Command("decode", "youbot_hil.tools.cli.decode:configure",
            "decode a python-can log (.log, .asc, .blf) with the DBC"),
    Command("mocap-sim", "youbot_hil.tools.cli.mocap:configure_sim",
            "simulated Motive: stream fixed rigid bodies"),
    Command("mocap-echo", "youbot_hil.tools.cli.mocap:configure_echo",
            "print rigid bodies from a NatNet server"),
    Command("keygen", "youbot_hil.tools.cli.keygen:configure",
            "write per-node key files for a group (signed agent/coordinator UDP)"),
    Command("warmup", "youbot_hil.tools.cli.warmup:configure",
            "compile the control kernels into their disk cache (install time)"),
    Command("coordinator", "youbot_hil.tools.cli.coordinator:configure",
            "run the group coordinator (signed UDP)"),
    Command("agent", "youbot_hil.tools.cli.agent:configure", "run one robot's onboard agent"),
    Command("demo", "youbot_hil.tools.cli.demo:configure",
            "the seed experiment: two youBots carry one object"),
    Command("calibrate", "youbot_hil.tools.cli.calibrate:configure",
            "measure and write calibration values (grasp: the tool -> object offset)"),
    Command("rehearse", "youbot_hil.tools.cli.rehearse:configure",
            "the documented deployment in network namespaces, each host on its own clock"),
    Command("soak", "youbot_hil.tools.cli.soak:configure",
            "a long process-mode run toward a far goal: misses and memory over time"),
)  # fmt: skip
BENCH: tuple[Command, ...] = (
    Command("driver", "youbot_hil.tools.bench.driver:configure",
            "codec, cycle timing and bus load figures"),
    Command("control", "youbot_hil.tools.bench.control:configure",
            "TPIK1/TPIK2 step time (iCAT, HQP) against Pink on the same problem"),
    Command("agent", "youbot_hil.tools.bench.agent:configure",
            "one agent's arm and base tick, phase by phase (read, TPIK, write, ...)"),
    Command("link", "youbot_hil.tools.bench.link:configure",
            "per-datagram cost of sealing and opening the signed link (HMAC vs Ed25519)"),
)  # fmt: skip
BENCH_HELP = "benchmarks that print figures (and write JSON)"
SAFETY_FAULTS = (DeviceFault, CoordinationError, MocapTimeout)
"""Errors that mean a safety stop of the robots: exit code 3, not 2."""

log = logging.getLogger("youbot_hil")


def version() -> str:
    """The installed distribution's version."""
    try:
        return metadata.version("youbot-hil")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
        return "unknown (not installed)"


def _selected(argv: Sequence[str]) -> tuple[str | None, str | None]:
    """The subcommand (and bench target) named on the command line, before parsing."""
    words = [a for a in argv if not a.startswith("-")]
    command = words[0] if words else None
    target = words[1] if command == "bench" and len(words) > 1 else None
    return command, target


def _configure(cmd: Command, parser: argparse.ArgumentParser) -> None:
    module, _, function = cmd.target.partition(":")
    getattr(importlib.import_module(module), function)(parser)


def _add(sub: argparse._SubParsersAction[argparse.ArgumentParser], cmd: Command,
         full: bool, prefix: str) -> None:  # fmt: skip
    p = sub.add_parser(cmd.name, help=cmd.help, description=f"{prefix}{cmd.name}: {cmd.help}.",
                       epilog=status.EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    if full:
        _configure(cmd, p)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``youbot-hil`` argument parser: complete without ``argv``; with it, only the
    subcommand named in ``argv`` gets its arguments (the others list their help line)."""
    command, target = _selected(argv) if argv is not None else (None, None)
    everything = argv is None
    parser = argparse.ArgumentParser(
        prog="youbot-hil",
        description="Hardware-in-the-loop driver for cooperating KUKA youBots.",
        epilog=status.EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"youbot-hil {version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in COMMANDS:
        _add(sub, cmd, everything or cmd.name == command, "youbot-hil ")
    bench = sub.add_parser("bench", help=BENCH_HELP, description=f"youbot-hil bench: {BENCH_HELP}.",
                           epilog=status.EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    bench_sub = bench.add_subparsers(dest="bench_target", metavar="TARGET", required=True)
    for cmd in BENCH:
        full = everything or (command == "bench" and cmd.name == target)
        _add(bench_sub, cmd, full, "youbot-hil bench ")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``youbot-hil`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    name = f"youbot-hil {args.command}"
    try:
        code: int = args.func(args)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return status.INTERRUPTED
    except SAFETY_FAULTS as exc:
        log.debug("safety fault", exc_info=True)
        print(f"{name}: safety stop: {exc}", file=sys.stderr)
        return status.FAULT
    except (YoubotHilError, OSError) as exc:
        log.debug("error", exc_info=True)
        print(f"{name}: error: {exc}", file=sys.stderr)
        return status.USAGE
    return code


if __name__ == "__main__":
    raise SystemExit(main())
