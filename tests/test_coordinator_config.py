"""The coordinator's TOML config and the keygen/coordinator commands' error paths."""

from __future__ import annotations

import stat
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import exit_code

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.cooperation.coordinator_config import load_coordinator_config
from youbot_hil.control.link.keys import Role, load_node_keys
from youbot_hil.control.link.udp import LoopbackNetwork, parse_address
from youbot_hil.tools.cli.main import main

GOOD = """
[coordinator]
port = 47200
key_file = "coordinator.key"
base_rate_hz = 100
report_timeout_ticks = 2

[mission]
goal_position = [2, 0, 0.45]
max_linear_speed = 0.05

[[agent]]
id = 1
address = "127.0.0.1:47201"

[[agent]]
id = 2
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "coordinator.toml"
    path.write_text(text)
    return path


def test_good_config(tmp_path: Path) -> None:
    setup = load_coordinator_config(write(tmp_path, GOOD))
    cfg = setup.config
    assert setup.listen == ("127.0.0.1", 47200)
    assert setup.key_file == (tmp_path / "coordinator.key").resolve()
    assert setup.max_ticks is None
    assert cfg.base_rate_hz == 100.0 and cfg.report_timeout_s == pytest.approx(0.02)
    assert [(a.agent_id, a.address) for a in cfg.agents] == [(1, ("127.0.0.1", 47201)), (2, None)]
    assert cfg.mission.goal_position == (2.0, 0.0, 0.45)
    assert cfg.mission.max_linear_speed == 0.05


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("base_rate_hz", "base_rate"), "unknown key 'base_rate'"),
        (lambda t: t.replace('key_file = "coordinator.key"\n', ""), "key_file is required"),
        (
            lambda t: t.replace("[2, 0, 0.45]", "[2, 0]"),
            "goal_position = \\[2, 0\\]: expected 3 entries",
        ),
        (lambda t: t.replace("port = 47200", 'port = "x"'), "port = 'x': expected an integer"),
        (
            lambda t: t.replace("port = 47200", "port = 70000"),
            r"outside the allowed range \[0, 65535",
        ),
        (lambda t: t.replace("[[agent]]\nid = 2\n", ""), "at least 2 agents"),
        (lambda t: t.replace("id = 2", "id = 1"), "unique"),
        (lambda t: t.replace("127.0.0.1:47201", "127.0.0.1:http"), "with a numeric port"),
        (lambda t: t + "[extra]\n", r"unknown section \[extra\]"),
        (
            lambda t: t.replace("report_timeout_ticks = 2", "report_timeout_ticks = 0.5"),
            r"report_timeout_ticks = 0.5: outside the allowed range \[1, 25\] ticks",
        ),
        (lambda t: t.replace("[mission]", "[mission]\ngain_linear = 0"), "gain_linear"),
        (lambda t: t.replace("[[agent]]", "[[agent", 1), "not valid TOML"),
    ],
)
def test_bad_configs_name_the_problem(
    tmp_path: Path, edit: Callable[[str], str], match: str
) -> None:
    with pytest.raises(ConfigError, match=match):
        load_coordinator_config(write(tmp_path, edit(GOOD)))


def test_mocap_table_tracks_the_groups_object(tmp_path: Path) -> None:
    text = (
        GOOD
        + """
[group]
object_rigid_body_id = 3

[mocap]
server_address = "10.0.0.5"
local_address = "10.0.0.1"

[mocap.transform]
up = "z"
"""
    )
    text = text.replace("report_timeout_ticks = 2", "report_timeout_ticks = 2\n"
                        "max_object_error_m = 0.04\nmax_object_error_rad = 0.06")  # fmt: skip
    setup = load_coordinator_config(write(tmp_path, text))
    assert setup.mocap is not None
    assert [(b.robot, b.rigid_body_id) for b in setup.mocap.bodies] == [("object", 3)]
    assert setup.mocap.server_address == "10.0.0.5"
    assert (setup.config.max_object_error_m, setup.config.max_object_error_rad) == (0.04, 0.06)
    assert load_coordinator_config(write(tmp_path, GOOD)).mocap is None  # optional


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ('[mocap]\nserver_address = "10.0.0.5"\n', "needs [group] object_rigid_body_id"),
        ('[group]\nobject_rigid_body_id = 3\n[mocap]\n[[mocap.bodies]]\nrobot = "a"\nid = 1\n',
         "tracks only the object"),
        ('[group]\nobject_rigid_body_id = 3\n[mocap]\nserver_address = "motive"\n',
         "server_address"),
    ],
)  # fmt: skip
def test_bad_mocap_tables_name_the_problem(tmp_path: Path, extra: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_coordinator_config(write(tmp_path, GOOD + extra))
    assert message in str(err.value)


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_coordinator_config(tmp_path / "none.toml")


def test_keygen_writes_one_private_file_per_node(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "keys"
    assert main(["keygen", "--group", "a,b", "--out", str(out), "--key-id", "9"]) == 0
    printed = capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["coordinator.key", "robot_a.key", "robot_b.key"]
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    keys = {n: load_node_keys(out / n) for n in names}
    for n in names:
        assert stat.S_IMODE((out / n).stat().st_mode) == 0o600
        assert str(out / n) in printed and "mode 0600" in printed
    coord, a, b = keys["coordinator.key"], keys["robot_a.key"], keys["robot_b.key"]
    assert (coord.role, coord.node_id, sorted(coord.peers)) == (Role.COORDINATOR, 0, [1, 2])
    assert (a.node_id, list(a.peers), b.node_id, list(b.peers)) == (1, [0], 2, [0])
    # each robot holds only its own pair secret, the coordinator both; none is printed
    sa, sb = a.peer(0).keys[0], b.peer(0).keys[0]
    assert sa.key_id == 9 and sa != sb
    assert coord.peer(1).keys == (sa,) and coord.peer(2).keys == (sb,)
    assert sa.secret.hex() not in printed and sb.secret.hex() not in printed
    assert sa.secret.hex() not in (out / "robot_b.key").read_text()
    assert exit_code(["keygen", "--group", "a,b", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["keygen", "--group", "a=3,b=5", "--out", str(out), "--force"]) == 0
    assert load_node_keys(out / "robot_b.key").node_id == 5
    assert load_node_keys(out / "robot_a.key").peer(0).keys[0] != sa


@pytest.mark.parametrize(
    ("group", "match"), [("a", "at least 2"), ("a,a", "unique"), ("a=x,b", "NAME=ID")]
)
def test_keygen_refuses_bad_groups(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], group: str, match: str
) -> None:
    assert exit_code(["keygen", "--group", group, "--out", str(tmp_path / "k")]) == 2
    assert match in capsys.readouterr().err


def test_coordinator_refuses_an_agents_key_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["keygen", "--group", "a,b", "--out", str(tmp_path / "k")]) == 0
    (tmp_path / "k" / "robot_a.key").rename(tmp_path / "coordinator.key")
    assert exit_code(["coordinator", "--config", str(write(tmp_path, GOOD))]) == 2
    assert "an agent's file" in capsys.readouterr().err


def test_coordinator_command_reports_missing_key_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert exit_code(["coordinator", "--config", str(write(tmp_path, GOOD))]) == 2
    assert "youbot-hil keygen" in capsys.readouterr().err


def test_address_parsing_and_loopback_accounting() -> None:
    assert parse_address("10.0.0.2:5000") == ("10.0.0.2", 5000)
    assert parse_address("5000") == ("127.0.0.1", 5000)
    assert parse_address("[::1]:5000") == ("::1", 5000)
    net = LoopbackNetwork(queue_limit=1)
    a, b = net.endpoint(("h", 1)), net.endpoint(("h", 2))
    with pytest.raises(ConfigError, match="in use"):
        net.endpoint(("h", 1))
    a.send(b"x", ("h", 3))
    a.send(b"y", ("h", 2))
    a.send(b"z", ("h", 2))
    assert (a.stats.undeliverable, a.stats.overflow, a.stats.sent) == (1, 1, 1)
    assert b.recv() == [(b"y", ("h", 1))] and b.recv() == []
