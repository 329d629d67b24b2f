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
    the config itself is invalid the key file it names is still loaded and checked alone."""
    problems: list[str] = []
    summary = ""
    try:
        config = load(path)
    except ConfigError as exc:
        problems += problems_of(exc)
        key_file = raw_key_file(path, section)
        if key_file is not None:
            try:
                load_keys_only(key_file)
            except ConfigError as key_exc:
                problems.append(str(key_exc))
    else:
        try:
            summary = check_keys(config)
        except ConfigError as exc:
            problems.append(str(exc))
    if problems:
        print(f"youbot-hil {command} --check: {path}: {len(problems)} problem(s):", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        return status.USAGE
    print(f"{path}: OK: {summary}")
    return status.OK
