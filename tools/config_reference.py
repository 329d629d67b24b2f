"""The config file kinds, their sections, and the generated reference (docs/config-reference.md).

Every reader checks its tables with the :class:`~youbot_hil.common.schema.Section` objects
listed here; the reference tables are generated from the same objects, so the documented
keys, defaults and ranges are exactly the enforced ones. Regenerate after changing a schema::

    python -m youbot_hil.tools.config_reference docs/config-reference.md
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from youbot_hil.common.schema import Section
from youbot_hil.control.agent import config as agent_config
from youbot_hil.control.agent import realtime
from youbot_hil.control.cooperation import coordinator_config
from youbot_hil.driver import config as driver_config
from youbot_hil.mocap import client_config, transform
from youbot_hil.tools.demo import scenario

BEGIN = "<!-- BEGIN GENERATED: python -m youbot_hil.tools.config_reference -->"
END = "<!-- END GENERATED -->"


@dataclass(frozen=True)
class FileKind:
    """One kind of config file: who reads it, examples, its sections."""

    title: str
    command: str
    examples: str
    sections: tuple[Section, ...]


KINDS: tuple[FileKind, ...] = (
    FileKind(
        "Robot config (one per robot)",
        "`youbot-hil agent --config FILE [--check]`; its `[driver]` table also for "
        "`youbot-hil jog/home --config FILE`",
        "`deploy/robot_a.toml`, `deploy/robot_b.toml` (installed as `/etc/youbot-hil/robot.toml`)",
        (
            *agent_config.SECTIONS,
            driver_config.SECTION,
            client_config.SECTION,
            transform.TRANSFORM,
            client_config.BODIES,
            realtime.SECTION,
        ),
    ),
    FileKind(
        "Coordinator config (the coordinator host)",
        "`youbot-hil coordinator --config FILE [--check]`",
        "`deploy/coordinator.toml` (installed as `/etc/youbot-hil/coordinator.toml`)",
        (*coordinator_config.SECTIONS, client_config.SECTION, transform.TRANSFORM),
    ),
    FileKind(
        "Demo scenario",
        "`youbot-hil demo --scenario FILE`",
        "`tools/scenarios/default.toml` (docs/scenarios.md)",
        scenario.SECTIONS,
    ),
)


def generated() -> str:
    """The generated part of docs/config-reference.md."""
    out = [BEGIN, ""]
    for kind in KINDS:
        out += [f"### {kind.title}", "", f"Read by {kind.command}. Examples: {kind.examples}.", ""]
        for section in kind.sections:
            out += [section.markdown(), ""]
    out.append(END)
    return "\n".join(out)


def rewrite(path: Path) -> bool:
    """Replace the generated part of ``path``; True when it changed."""
    text = path.read_text(encoding="utf-8")
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    new = head + generated() + tail
    path.write_text(new, encoding="utf-8")
    return new != text


if __name__ == "__main__":
    target = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/config-reference.md")
    print(f"{target}: {'updated' if rewrite(target) else 'unchanged'}")
