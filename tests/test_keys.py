"""Key files: format round trip, permissions, clear errors."""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

import pytest

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.link.keys import (
    Key,
    KeyRing,
    format_keys,
    generate_key,
    load_keys,
    parse_keys,
    write_key_file,
)

SECRET = bytes(range(32))


def test_format_parse_round_trip() -> None:
    keys = [Key(1, SECRET), Key(7, bytes(16))]
    ring = parse_keys(format_keys(keys))
    assert [ring[k] for k in ring] == keys
    assert ring.default == keys[0]
    assert ring.signing_key(7) == keys[1]


def test_written_file_is_private_and_loads(tmp_path: Path) -> None:
    path = tmp_path / "group.key"
    key = generate_key(3)
    write_key_file(path, [key])
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_keys(path).signing_key(3) == key
    assert len(key.secret) == 32


def test_refuses_overwrite_without_force(tmp_path: Path) -> None:
    path = tmp_path / "group.key"
    write_key_file(path, [Key(1, SECRET)])
    with pytest.raises(ConfigError, match="--force"):
        write_key_file(path, [Key(2, SECRET)])
    write_key_file(path, [Key(2, SECRET)], force=True)
    assert list(load_keys(path)) == [2]
    assert [p.name for p in tmp_path.iterdir()] == ["group.key"]


def test_world_readable_is_refused_group_readable_warns(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "group.key"
    write_key_file(path, [Key(1, SECRET)])
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        load_keys(path)
    os.chmod(path, 0o640)
    with caplog.at_level(logging.WARNING):
        load_keys(path)
    assert "group-readable" in caplog.text


def test_missing_file_names_keygen(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="youbot-hil keygen"):
        load_keys(tmp_path / "nope.key")
    with pytest.raises(ConfigError, match="does not exist"):
        load_keys(tmp_path)  # a directory is not a key file


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("not = [toml", "not valid TOML"),
        ('format = "other"', "format must be"),
        ('format = "youbot-hil-keys/1"', "no \\[\\[key\\]\\]"),
        ('format = "youbot-hil-keys/1"\n[[key]]\nid = 1\nsecret = "zz"', "not hex"),
        ('format = "youbot-hil-keys/1"\n[[key]]\nid = 1\nsecret = "00ff"', "need 16..64"),
        ('format = "youbot-hil-keys/1"\n[[key]]\nid = 1', "exactly 'id' and 'secret'"),
        (f'format = "youbot-hil-keys/1"\n[[key]]\nid = 70000\nsecret = "{SECRET.hex()}"', "range"),
        (f'format = "youbot-hil-keys/1"\n[[key]]\nid = "1"\nsecret = "{SECRET.hex()}"', "integer"),
        ('format = "youbot-hil-keys/1"\nextra = 1\n[[key]]\nid = 1\nsecret = "00"', "unknown"),
    ],
)
def test_malformed_files_raise_config_error(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_keys(text, "test.key")


def test_duplicate_ids_and_empty_ring_refused() -> None:
    with pytest.raises(ConfigError, match="duplicate"):
        KeyRing([Key(1, SECRET), Key(1, SECRET)])
    with pytest.raises(ConfigError, match="no keys"):
        KeyRing([])
    with pytest.raises(ConfigError, match="not in key file"):
        KeyRing([Key(1, SECRET)]).signing_key(2)


def test_repr_hides_secret() -> None:
    assert SECRET.hex() not in repr(Key(1, SECRET))
    assert repr(SECRET) not in repr(Key(1, SECRET))
