"""``youbot-hil keygen PATH``: write a fresh signing key file (mode 0600) for a group."""

from __future__ import annotations

import argparse
from pathlib import Path

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.link.keys import MAX_KEY_ID, generate_key, write_key_file
from youbot_hil.tools.cli import args as cli_args


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil keygen``."""
    p.add_argument("path", type=Path, help="key file to create (mode 0600)")
    p.add_argument(
        "--key-id",
        type=cli_args.integer(0, MAX_KEY_ID),
        default=1,
        help=f"key id 0..{MAX_KEY_ID} (default 1)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Generate the key and write it; ConfigError on a bad id or an existing file."""
    if not 0 <= args.key_id <= MAX_KEY_ID:
        raise ConfigError(f"--key-id {args.key_id} out of range 0..{MAX_KEY_ID}")
    write_key_file(args.path, [generate_key(args.key_id)], force=args.force)
    print(f"wrote key id {args.key_id} to {args.path} (mode 0600); copy it to every node")
    return 0
