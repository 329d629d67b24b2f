"""TOML config files read one way everywhere: clear ConfigErrors that name the file.

Python 3.11+ has ``tomllib``; 3.10 uses the ``tomli`` backport (same API).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def parse_toml(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse TOML ``text``; ConfigError naming ``source`` when it is not valid TOML."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: bad TOML (not valid TOML): {exc}") from exc


def read_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Read and parse the TOML file ``path``; ``what`` names it in errors ("robot config").

    Raises:
        ConfigError: the file is missing, unreadable, not UTF-8, or not valid TOML.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {what} {p}: {exc}") from exc
    return parse_toml(text, f"{what} {p}")
