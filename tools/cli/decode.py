"""``youbot-hil decode LOG``: a python-can log decoded with the youBot DBC.

Reads candump ``.log``, ``.asc`` and ``.blf`` (any format python-can's LogReader knows) and
prints one readable line per frame: time, identifier, message name, signals with units.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import can
import cantools

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.dbc import dbc_path


@dataclass
class DecodeSummary:
    """Counts of one decode run."""

    frames: int = 0
    decoded: int = 0
    unknown: int = 0
    errors: int = 0


def register(sub: Any) -> None:
    """Add the ``decode`` subcommand."""
    p = sub.add_parser("decode", help="decode a python-can log (.log, .asc, .blf) with the DBC")
    p.add_argument("log", type=Path, help="candump .log, .asc or .blf file")
    p.add_argument("--node", type=int, action="append", help="only these node numbers")
    p.set_defaults(func=run)


def _format(db: Any, msg: can.Message, units: dict[tuple[int, str], str]) -> tuple[str, bool]:
    head = f"{msg.timestamp:14.6f}  0x{msg.arbitration_id:03x}"
    try:
        message = db.get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        return f"{head}  unknown  [{msg.dlc}] {bytes(msg.data).hex(' ')}", False
    try:
        signals = message.decode(bytes(msg.data), decode_choices=True)
    except Exception as exc:  # cantools raises several types: report, go on
        return f"{head}  {message.name}  undecodable ({exc}): {bytes(msg.data).hex(' ')}", False
    parts = []
    for name, value in signals.items():
        unit = units.get((msg.arbitration_id, name), "")
        parts.append(f"{name}={value}{' ' + unit if unit else ''}")
    return f"{head}  {message.name:<22} {' '.join(parts)}", True


def decode_log(path: Path, out: TextIO, nodes: list[int] | None = None) -> DecodeSummary:
    """Decode every frame of ``path`` to ``out``; returns the counts.

    Raises:
        ConfigError: the file is missing or not a log format python-can reads.
    """
    if not path.is_file():
        raise ConfigError(f"log {path}: no such file")
    db: Any = cantools.database.load_file(str(dbc_path()))
    units = {(m.frame_id, s.name): s.unit or "" for m in db.messages for s in m.signals}
    summary = DecodeSummary()
    for msg in _read(path):
        if msg.is_error_frame or (nodes and msg.arbitration_id & 0x7F not in nodes):
            continue
        summary.frames += 1
        line, ok = _format(db, msg, units)
        summary.decoded += ok
        summary.unknown += line.split()[2] == "unknown"
        summary.errors += not ok and "undecodable" in line
        out.write(line + "\n")
    return summary


def _read(path: Path) -> Iterator[can.Message]:
    try:
        yield from can.LogReader(str(path))
    except (ValueError, NotImplementedError) as exc:
        raise ConfigError(f"log {path}: cannot read it as a CAN log: {exc}") from exc


def run(args: argparse.Namespace) -> int:
    """Decode ``args.log`` to standard output."""
    s = decode_log(args.log, sys.stdout, args.node)
    print(f"# {s.frames} frames: {s.decoded} decoded, {s.unknown} unknown, {s.errors} errors")
    return 0
