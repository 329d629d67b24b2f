"""Per-node key files: format round trip, what each node holds, permissions, clear errors."""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

import pytest

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.link.keys import (
    Key,
    NodeKeys,
    Peer,
    Role,
    format_node_keys,
    generate_group,
    load_node_keys,
    parse_node_keys,
    write_group,
    write_node_keys,
)

SECRET = bytes(range(32))
COORD = Peer(0, "coordinator", Role.COORDINATOR, (Key(2, SECRET), Key(1, bytes(16))))
ROBOT_A = NodeKeys(1, "robot_a", Role.AGENT, {0: COORD})


def test_format_parse_round_trip_keeps_rotation_order() -> None:
    back = parse_node_keys(format_node_keys(ROBOT_A), "a.key")
    assert back.peers == ROBOT_A.peers and back.node_id == 1 and back.role is Role.AGENT
    assert back.coordinator.signing_key() == Key(2, SECRET)  # the first listed signs
    assert back.coordinator.signing_key(1) == Key(1, bytes(16))
    with pytest.raises(ConfigError, match="no key id 3"):
        back.coordinator.signing_key(3)


def test_group_gives_each_node_only_what_it_needs() -> None:
    group = generate_group([("a", 1), ("b", 2)])
    coord, a, b = group["coordinator"], group["robot_a"], group["robot_b"]
    assert sorted(coord.peers) == [1, 2] and list(a.peers) == [0] and list(b.peers) == [0]
    assert coord.peer(1).keys == a.peer(0).keys and coord.peer(2).keys == b.peer(0).keys
    assert a.peer(0).keys != b.peer(0).keys
    with pytest.raises(ConfigError, match="no key for node id 2"):
        a.peer(2)


def test_written_files_are_private_and_load(tmp_path: Path) -> None:
    paths = write_group(tmp_path / "k", generate_group([("a", 1), ("b", 2)]))
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o700
    for name, path in paths.items():
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert load_node_keys(path).name == name
    with pytest.raises(ConfigError, match="--force"):
        write_group(tmp_path / "k", generate_group([("a", 1), ("b", 2)]))


def test_refuses_overwrite_without_force(tmp_path: Path) -> None:
    path = tmp_path / "a.key"
    write_node_keys(path, ROBOT_A)
    with pytest.raises(ConfigError, match="--force"):
        write_node_keys(path, ROBOT_A)
    write_node_keys(path, ROBOT_A, force=True)
    assert [p.name for p in tmp_path.iterdir()] == ["a.key"]


@pytest.mark.parametrize(
    ("mode", "match"),
    [(0o644, "readable by other"), (0o620, "group- or world-writable"), (0o602, "writable")],
)
def test_insecure_modes_are_refused(tmp_path: Path, mode: int, match: str) -> None:
    path = tmp_path / "a.key"
    write_node_keys(path, ROBOT_A)
    os.chmod(path, mode)
    with pytest.raises(ConfigError, match=match) as info:
        load_node_keys(path)
    assert str(path) in str(info.value) and "chmod 600" in str(info.value)


def test_group_readable_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "a.key"
    write_node_keys(path, ROBOT_A)
    os.chmod(path, 0o640)
    with caplog.at_level(logging.WARNING):
        load_node_keys(path)
    assert "group-readable" in caplog.text


def test_world_writable_directory_is_refused(tmp_path: Path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    path = shared / "a.key"
    write_node_keys(path, ROBOT_A)
    os.chmod(shared, 0o1777)  # even with the sticky bit: the file's own directory
    with pytest.raises(ConfigError, match="world-writable directory"):
        load_node_keys(path)
    inner = shared / "private"
    inner.mkdir(mode=0o700)
    write_node_keys(inner / "a.key", ROBOT_A)
    assert load_node_keys(inner / "a.key").node_id == 1  # below a sticky one: allowed
    os.chmod(shared, 0o777)  # below a non-sticky world-writable one: anyone can swap it
    with pytest.raises(ConfigError, match="world-writable directory"):
        load_node_keys(inner / "a.key")
    os.chmod(shared, 0o700)


def test_foreign_owner_is_refused(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root to chown a file to another user")
    path = tmp_path / "a.key"
    write_node_keys(path, ROBOT_A)
    os.chown(path, 12345, 12345)
    with pytest.raises(ConfigError, match="owned by uid 12345"):
        load_node_keys(path)


def test_missing_file_names_keygen(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="youbot-hil keygen --group"):
        load_node_keys(tmp_path / "nope.key")
    with pytest.raises(ConfigError, match="does not exist"):
        load_node_keys(tmp_path)  # a directory is not a key file


HEAD = 'format = "youbot-hil-keys/2"\nnode = "robot_a"\nid = 1\nrole = "agent"\n'
PEER = '[[peer]]\nnode = "coordinator"\nid = 0\nrole = "coordinator"\nkey_id = 1\n'


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("not = [toml", "not valid TOML"),
        ('format = "youbot-hil-keys/1"', "does not bind the sender"),
        ('format = "other"', "format must be"),
        (HEAD, "no \\[\\[peer\\]\\]"),
        (HEAD + PEER + 'secret = "zz"', "peer #1: secret is not hex"),
        (HEAD + PEER + 'secret = "00ff"', "need 16..64"),
        (HEAD + PEER, "needs exactly"),
        (HEAD.replace('"agent"', '"boss"') + PEER + f'secret = "{SECRET.hex()}"', "role must"),
        (HEAD.replace("id = 1", "id = 70000") + PEER + f'secret = "{SECRET.hex()}"', "0..65535"),
        (HEAD + "extra = 1\n" + PEER + f'secret = "{SECRET.hex()}"', "unknown"),
        (
            HEAD + (PEER + f'secret = "{SECRET.hex()}"\n') * 2,
            "duplicate key id",
        ),
        (
            HEAD
            + (PEER + f'secret = "{SECRET.hex()}"\n').replace("id = 0", "id = 2")
            + "\n"
            + PEER
            + f'secret = "{SECRET.hex()}"',
            "exactly one coordinator peer",
        ),
        (
            HEAD.replace('"agent"', '"coordinator"') + PEER + f'secret = "{SECRET.hex()}"',
            "agent peers only",
        ),
    ],
)
def test_malformed_files_raise_config_error_naming_the_file(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        parse_node_keys(text, "test.key")
    assert "test.key" in str(info.value)


def test_repr_hides_secret() -> None:
    assert SECRET.hex() not in repr(ROBOT_A)
    assert repr(SECRET) not in repr(Key(1, SECRET))
