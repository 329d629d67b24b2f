"""``youbot-hil keygen --group a,b --out DIR``: one key file per node of a group (mode 0600).

Writes ``coordinator.key`` (one pairwise secret per robot) and ``robot_<name>.key`` per
robot (only its secret with the coordinator), then prints where each file goes. Robot ids
are 1, 2, ... in the order given, or explicit: ``--group a=1,b=2`` (they must match each
robot's ``[agent].id``). Rotation: ``--key-id N+1`` into a new directory, then
docs/link-protocol.md ("Keys").
"""

from __future__ import annotations

import argparse
import getpass
from pathlib import Path

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.link.keys import (
    COORDINATOR_NAME,
    MAX_KEY_ID,
    NodeKeys,
    agent_node_name,
    generate_group,
    write_group,
)
from youbot_hil.tools.cli import args as cli_args

INSTALL_DIR = "/etc/youbot-hil"


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil keygen``."""
    p.add_argument(
        "--group", required=True, metavar="A,B",
        help="robot names, comma-separated, optionally with ids: a,b or a=1,b=2",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="directory for the files (0700)")
    p.add_argument(
        "--key-id",
        type=cli_args.integer(0, MAX_KEY_ID),
        default=1,
        help=f"key id 0..{MAX_KEY_ID} (default 1)",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.set_defaults(func=run)


def parse_group(text: str) -> list[tuple[str, int]]:
    """``"a,b"`` -> [("a", 1), ("b", 2)]; ``"a=3,b=5"`` -> [("a", 3), ("b", 5)]."""
    out: list[tuple[str, int]] = []
    for i, item in enumerate(p.strip() for p in text.split(",")):
        name, sep, ident = item.partition("=")
        if not name:
            raise ConfigError(f"--group {text!r}: empty robot name")
        if sep and not ident.strip().isdigit():
            raise ConfigError(f"--group {text!r}: {item!r} needs NAME=ID with ID a number")
        out.append((name.strip(), int(ident) if sep else i + 1))
    if len(out) < 2:
        raise ConfigError(f"--group {text!r}: a cooperative group needs at least 2 robots")
    return out


def install_lines(paths: dict[str, Path], group: dict[str, NodeKeys]) -> list[str]:
    """Where each file goes, on which host, with which owner and mode."""
    user = getpass.getuser()
    lines = []
    for name, path in paths.items():
        keys = group[name]
        host = (
            "the coordinator host"
            if name == COORDINATOR_NAME
            else (
                f"robot {name.removeprefix('robot_')}'s onboard computer (agent id {keys.node_id})"
            )
        )
        lines.append(
            f"  {path}  ->  {host}: {INSTALL_DIR}/{path.name}, owner = the user that runs "
            f"the {keys.role.value} (here {user}), mode 0600, directory 0700"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    """Generate the group's keys and write them; ConfigError on bad arguments."""
    robots = parse_group(args.group)
    group = generate_group(robots, key_id=args.key_id)
    paths = write_group(args.out, group, force=args.force)
    names = ", ".join(agent_node_name(n) for n, _ in robots)
    print(f"wrote key id {args.key_id} for coordinator, {names} into {args.out} (mode 0600)")
    print("install each file on its host only (never copy a file to another node):")
    for line in install_lines(paths, group):
        print(line)
    print(
        "then point key_file in coordinator.toml and each robot's toml at it, and delete "
        f"the copies in {args.out}"
    )
    return 0
