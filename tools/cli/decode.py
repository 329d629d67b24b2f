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

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.optional import require
from youbot_hil.driver.dbc import dbc_path
from youbot_hil.tools.cli import args as cli_args


@dataclass
class DecodeSummary:
    """Counts of one decode run."""

    frames: int = 0
    decoded: int = 0
    unknown: int = 0
    errors: int = 0


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil decode``."""
    p.add_argument("log", type=Path, help="candump .log, .asc or .blf file")
    p.add_argument(
        "--node", type=cli_args.integer(1, 127), action="append", help="only these node numbers"
    )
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
    cantools = require("cantools", "decode (the DBC decoder)")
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


class _Lines:
    """A text file whose iteration counts the lines handed out (for error messages)."""

    def __init__(self, file: TextIO) -> None:
        self.file = file
        self.line = 0

    def __iter__(self) -> Iterator[str]:
        for text in self.file:
            self.line += 1
            yield text

    def __getattr__(self, name: str) -> Any:
        return getattr(self.file, name)


TEXT_READERS: dict[str, tuple[Any, str]] = {
    ".log": (can.CanutilsLogReader, "candump .log"),
    ".asc": (can.ASCReader, "Vector .asc"),
}


def _read(path: Path) -> Iterator[can.Message]:
    """The frames of ``path``; a file python-can cannot parse is a ConfigError naming the
    file and the line (text formats) or byte offset (.blf) where it went wrong."""
    suffix = path.suffix.lower()
    if suffix in TEXT_READERS:
        reader, kind = TEXT_READERS[suffix]
        with path.open(encoding="utf-8") as f:
            lines = _Lines(f)
            try:
                yield from reader(lines)
            except Exception as exc:  # python-can's parsers raise many types on bad input
                raise ConfigError(f"{path}:{lines.line}: not a valid {kind} line "
                                  f"({type(exc).__name__}: {exc})") from exc  # fmt: skip
    elif suffix == ".blf":
        with path.open("rb") as f:
            try:
                yield from can.BLFReader(f)
            except Exception as exc:  # BLFParseError, zlib.error, struct.error, ...
                raise ConfigError(f"{path}: not a valid .blf file near byte {f.tell()} "
                                  f"({type(exc).__name__}: {exc})") from exc  # fmt: skip
    else:
        raise ConfigError(f"{path}: unknown log format {suffix!r}; give a .log, .asc or .blf file")


def run(args: argparse.Namespace) -> int:
    """Decode ``args.log`` to standard output."""
    s = decode_log(args.log, sys.stdout, args.node)
    print(f"# {s.frames} frames: {s.decoded} decoded, {s.unknown} unknown, {s.errors} errors")
    return 0
