"""deploy/procedure.toml is the one list of bring-up commands: docs/bring-up.md shows exactly
those commands, in that order, and each references only files that exist in deploy/."""

from __future__ import annotations

import re
from pathlib import Path

from youbot_hil.tools.cli.main import COMMANDS
from youbot_hil.tools.procedure import load_procedure

ROOT = Path(__file__).resolve().parents[1]
PROCEDURE = ROOT / "deploy" / "procedure.toml"
BRING_UP = ROOT / "docs" / "bring-up.md"


def shell_commands(markdown: str) -> list[str]:
    """The command lines of the ```sh blocks, in order (comment lines and comments dropped)."""
    commands = []
    for block in re.findall(r"^```sh\n(.*?)^```", markdown, flags=re.MULTILINE | re.DOTALL):
        for raw in block.splitlines():
            line = re.sub(r"\s+#\s.*$", "", raw).strip()
            if line and not line.startswith("#"):
                commands.append(line)
    return commands


def test_bring_up_shows_exactly_the_procedure_in_order() -> None:
    steps = load_procedure(PROCEDURE)
    assert shell_commands(BRING_UP.read_text(encoding="utf-8")) == [
        s.command for s in steps if s.command is not None
    ]


def test_procedure_sections_follow_the_document() -> None:
    text = BRING_UP.read_text(encoding="utf-8")
    headings = re.findall(r"^## (\d+\. .*)$", text, flags=re.MULTILINE)
    sections = list(dict.fromkeys(s.section for s in load_procedure(PROCEDURE)))
    for section in sections:
        assert any(h.startswith(section) for h in headings), section
    positions = [next(i for i, h in enumerate(headings) if h.startswith(s)) for s in sections]
    assert positions == sorted(positions)


def test_procedure_uses_real_commands_and_files() -> None:
    names = {c.name for c in COMMANDS} | {"calibrate"}  # calibrate: the rehearsal branch
    for step in load_procedure(PROCEDURE):
        if step.command is None:
            continue
        for sub in re.findall(r"youbot-hil (\S+)", step.command):
            assert sub in names, (step.id, sub)
        for name in re.findall(r"deploy/([\w.-]+)", step.command):
            assert (ROOT / "deploy" / name).is_file(), (step.id, name)
