"""The deployment procedure (deploy/procedure.toml): each step's host and command, in order.

The one list of bring-up commands: docs/bring-up.md shows exactly these commands in this
order (tests/test_procedure.py), and the rehearsal can run them from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from youbot_hil.common.schema import REQUIRED, Key, Problems, Section, check_sections
from youbot_hil.common.toml import read_toml

HOSTS = ("robot", "coordinator", "motive")
STEP = Section(
    "step",
    (
        Key("id", "str", REQUIRED, doc="unique name of the step"),
        Key("section", "str", REQUIRED, doc="the docs/bring-up.md section it belongs to"),
        Key("host", "choice", REQUIRED, choices=HOSTS, doc="where it runs"),
        Key("title", "str", REQUIRED, doc="what it does"),
        Key("command", "str", None, doc="the shell command (none: a GUI step)"),
    ),
    array=True,
    doc="one step of the procedure",
)


@dataclass(frozen=True)
class Step:
    """One step: where it runs, what it does, and its shell command (None: a GUI step)."""

    id: str
    section: str
    host: str
    title: str
    command: str | None


def load_procedure(path: str | Path) -> tuple[Step, ...]:
    """The steps of ``path`` in order; ConfigError listing every problem."""
    problems = Problems(str(path))
    parts = check_sections(read_toml(path, "procedure"), {"step": STEP}, problems)
    steps = [Step(s["id"], s["section"], s["host"], s["title"], s.get("command"))
             for s in STEP.check_array(parts.get("step"), problems)
             if {"id", "section", "host", "title"} <= set(s)]  # fmt: skip
    ids = [s.id for s in steps]
    for dup in sorted({i for i in ids if ids.count(i) > 1}):
        problems.add(f"[[step]] id {dup!r} is used twice")
    problems.raise_if_any()
    return tuple(steps)
