"""``--check`` of ``youbot-hil agent`` and ``youbot-hil coordinator``: validate a config file
and the key file it names without opening any bus or socket; list every problem.

Exit 0 with one summary line on stdout, or 2 with every problem on stderr (status.USAGE).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import ConfigProblems
from youbot_hil.common.toml import read_toml
from youbot_hil.tools.cli import status


def problems_of(exc: ConfigError) -> list[str]:
    """The problem lines of a ConfigError (one, or each of a ConfigProblems)."""
    if isinstance(exc, ConfigProblems):
        return [f"{exc.source}: {p}" for p in exc.problems]
    return [str(exc)]


def raw_key_file(path: Path, section: str) -> Path | None:
    """The key file a config names (``[SECTION] key_file``), read without the schema."""
    try:
        doc: Any = read_toml(path, "config")
    except ConfigError:
        return None
    table = doc.get(section) if isinstance(doc, dict) else None
    name = table.get("key_file") if isinstance(table, dict) else None
    return (path.parent / name).resolve() if isinstance(name, str) and name else None


def run_check(
    command: str,
    path: Path,
    load: Callable[[Path], Any],
    check_keys: Callable[[Any], str],
    load_keys_only: Callable[[Path], object],
    section: str,
) -> int:
    """Load ``path``; then the keys (``check_keys(config)`` returns the summary line). When
    the config itself is invalid the key file it names is still loaded and checked alone.

    A key file that does not exist yet is a note, not a problem: the file is valid and only
    waits for its key (an example from deploy/ before ``youbot-hil keygen``). A key file
    that exists and is wrong (mode, owner, another node's, not matching the config) is a
    problem. The agent and the coordinator refuse to start without their key either way.
    """
    problems: list[str] = []
    notes: list[str] = []
    summary = ""
    key_file = raw_key_file(path, section)
    missing = key_file is not None and not key_file.exists()
    if missing:
        notes.append(f"key file {key_file} does not exist yet: create the group's files "
                     "(youbot-hil keygen --group a,b --out DIR), install this node's, then "
                     "run --check again; the key is not checked")  # fmt: skip
    try:
        config = load(path)
    except ConfigError as exc:
        problems += problems_of(exc)
        if key_file is not None and not missing:
            try:
                load_keys_only(key_file)
            except ConfigError as key_exc:
                problems.append(str(key_exc))
    else:
        if not missing:
            try:
                summary = check_keys(config)
            except ConfigError as exc:
                problems.append(str(exc))
    for n in notes:
        print(f"youbot-hil {command} --check: note: {n}", file=sys.stderr)
    if problems:
        print(f"youbot-hil {command} --check: {path}: {len(problems)} problem(s):", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        return status.USAGE
    print(f"{path}: OK: {summary or 'config valid (key not checked)'}")
    return status.OK
