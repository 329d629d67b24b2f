"""Shared secret keys for signing agent/coordinator packets: the key file format.

A key file is TOML, one table per key::

    # youbot-hil key file: keep it secret (mode 0600)
    format = "youbot-hil-keys/1"

    [[key]]
    id = 1                     # key id, 0..65535, sent in every packet header
    secret = "3f9a...64 hex"   # 16..64 bytes as hex, 32 bytes from `youbot-hil keygen`

Every agent and the coordinator of one group load the same file (or the same key id with
the same secret). The file must not be accessible by "other" users: :func:`load_keys`
refuses a world-readable/-writable file and warns (logging) when the group can read it.
Keys are never printed: :class:`Key`'s repr hides the secret.
"""

from __future__ import annotations

import logging
import os
import secrets
import stat
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.toml import parse_toml

log = logging.getLogger(__name__)

FORMAT_TAG = "youbot-hil-keys/1"
MIN_SECRET_BYTES = 16
MAX_SECRET_BYTES = 64
DEFAULT_SECRET_BYTES = 32
MAX_KEY_ID = 0xFFFF


@dataclass(frozen=True)
class Key:
    """One signing key.

    Attributes:
        key_id: the id carried in packet headers, 0..65535.
        secret: the shared secret, 16..64 bytes (hidden from repr).
    """

    key_id: int
    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.key_id, bool) or not isinstance(self.key_id, int):
            raise ConfigError(f"key id must be an integer, got {self.key_id!r}")
        if not 0 <= self.key_id <= MAX_KEY_ID:
            raise ConfigError(f"key id {self.key_id} out of range 0..{MAX_KEY_ID}")
        if not MIN_SECRET_BYTES <= len(self.secret) <= MAX_SECRET_BYTES:
            raise ConfigError(
                f"key {self.key_id}: secret is {len(self.secret)} bytes, "
                f"need {MIN_SECRET_BYTES}..{MAX_SECRET_BYTES}"
            )


class KeyRing(Mapping[int, Key]):
    """Keys by id (read-only mapping). The first key is the default signing key."""

    def __init__(self, keys: Iterable[Key]) -> None:
        self._keys: dict[int, Key] = {}
        for key in keys:
            if key.key_id in self._keys:
                raise ConfigError(f"duplicate key id {key.key_id}")
            self._keys[key.key_id] = key
        if not self._keys:
            raise ConfigError("no keys given")

    def __getitem__(self, key_id: int) -> Key:
        return self._keys[key_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def default(self) -> Key:
        """The first key of the file."""
        return next(iter(self._keys.values()))

    def signing_key(self, key_id: int | None) -> Key:
        """The key with ``key_id`` (the default one when None); ConfigError when absent."""
        if key_id is None:
            return self.default
        if key_id not in self._keys:
            raise ConfigError(f"key id {key_id} not in key file (have {sorted(self._keys)})")
        return self._keys[key_id]


def generate_key(key_id: int = 1, n_bytes: int = DEFAULT_SECRET_BYTES) -> Key:
    """A fresh random key from the operating system's CSPRNG."""
    return Key(key_id, secrets.token_bytes(n_bytes))


def format_keys(keys: Iterable[Key]) -> str:
    """The key file text for ``keys`` (the inverse of :func:`parse_keys`)."""
    lines = [
        "# youbot-hil key file: keep it secret (mode 0600)",
        f'format = "{FORMAT_TAG}"',
    ]
    for key in keys:
        lines += ["", "[[key]]", f"id = {key.key_id}", f'secret = "{key.secret.hex()}"']
    return "\n".join(lines) + "\n"


def parse_keys(text: str, source: str = "<string>") -> KeyRing:
    """Parse key file text; ConfigError naming ``source`` when malformed."""
    doc = parse_toml(text, source)
    if doc.get("format") != FORMAT_TAG:
        raise ConfigError(f"{source}: format must be {FORMAT_TAG!r}, got {doc.get('format')!r}")
    unknown = set(doc) - {"format", "key"}
    if unknown:
        raise ConfigError(f"{source}: unknown top-level entries {sorted(unknown)}")
    entries = doc.get("key")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{source}: no [[key]] tables")
    return KeyRing(_parse_entry(entry, source, i) for i, entry in enumerate(entries))


def _parse_entry(entry: object, source: str, index: int) -> Key:
    where = f"{source}: key #{index + 1}"
    if not isinstance(entry, dict) or set(entry) != {"id", "secret"}:
        raise ConfigError(f"{where}: needs exactly 'id' and 'secret'")
    key_id, secret = entry["id"], entry["secret"]
    if not isinstance(secret, str):
        raise ConfigError(f"{where}: secret must be a hex string")
    try:
        raw = bytes.fromhex(secret)
    except ValueError as exc:
        raise ConfigError(f"{where}: secret is not hex") from exc
    try:
        return Key(key_id, raw)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def check_permissions(path: Path) -> None:
    """Refuse a key file that "other" users may access; warn when the group may read it."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        raise ConfigError(f"key file {path}: cannot stat: {exc.strerror}") from exc
    if mode & (stat.S_IROTH | stat.S_IWOTH):
        raise ConfigError(
            f"key file {path} is accessible by other users (mode {stat.filemode(mode)}); "
            f"run: chmod 600 {path}"
        )
    if mode & stat.S_IRGRP:
        log.warning("key file %s is group-readable (mode %s)", path, stat.filemode(mode))


def load_keys(path: str | os.PathLike[str]) -> KeyRing:
    """Load a key file; ConfigError when missing, unreadable, insecure or malformed."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"key file {p} does not exist (create one: youbot-hil keygen {p})")
    check_permissions(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"key file {p}: cannot read: {exc}") from exc
    return parse_keys(text, str(p))


def write_key_file(path: str | os.PathLike[str], keys: Iterable[Key], force: bool = False) -> None:
    """Write ``keys`` to ``path`` with mode 0600; refuse to overwrite unless ``force``."""
    p = Path(path)
    text = format_keys(keys).encode()
    if p.exists() and not force:
        raise ConfigError(f"{p} exists; pass --force to overwrite it")
    tmp = p.with_name(f".{p.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(text)
        os.replace(tmp, p)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write key file {p}: {exc.strerror}") from exc
