"""Command-line options for telemetry, shared by the demo and agent/coordinator commands."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from youbot_hil.common.optional import require
from youbot_hil.tools.telemetry.api import NullTelemetry, TelemetrySink
from youbot_hil.tools.telemetry.outputs import TelemetryOutputs
from youbot_hil.tools.telemetry.sink import Telemetry


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--rerun-save PATH``, ``--rerun-spawn``, ``--rerun-connect ADDR``, ``--plot PATH``."""
    group = parser.add_argument_group("telemetry (Rerun)")
    group.add_argument(
        "--rerun-save", metavar="PATH", type=Path, help="write a Rerun recording (.rrd) here"
    )
    group.add_argument(
        "--rerun-spawn", action="store_true", help="spawn a Rerun viewer (needs a display)"
    )
    group.add_argument(
        "--rerun-connect",
        metavar="ADDR",
        help="stream to a running viewer: HOST:PORT, PORT or rerun+http://HOST:PORT/proxy",
    )
    group.add_argument(
        "--plot", metavar="PATH", type=Path, help="write the Fig. 7 panels as a PNG at the end"
    )


def outputs_from_args(
    args: argparse.Namespace, default_save: Path | None = None
) -> TelemetryOutputs:
    """The outputs the options ask for; ``default_save`` when ``--rerun-save`` is absent."""
    save = getattr(args, "rerun_save", None) or default_save
    if getattr(args, "plot", None) is not None:
        require("matplotlib", "--plot")  # before a long run, not at its end
    return TelemetryOutputs(
        save=Path(save) if save is not None else None,
        spawn=bool(getattr(args, "rerun_spawn", False)),
        connect=getattr(args, "rerun_connect", None),
        plot=getattr(args, "plot", None),
    )


def telemetry_from_args(
    args: argparse.Namespace,
    application_id: str,
    *,
    agents: Sequence[str] = (),
    default_save: Path | None = None,
    **options: object,
) -> TelemetrySink:
    """A :class:`Telemetry` for the requested outputs, or a :class:`NullTelemetry` if none.

    ``options`` go to :class:`Telemetry` (queue_size, max_samples, robot_period, ...).
    Raises ConfigError when an output cannot be opened (no display for --rerun-spawn, an
    unwritable --rerun-save path, a malformed --rerun-connect address).
    """
    outputs = outputs_from_args(args, default_save)
    if not outputs.enabled:
        return NullTelemetry()
    return Telemetry(application_id, outputs, agents=agents, **options)  # type: ignore[arg-type]
