"""Every config kind against its schema: deploy/ files valid, the reference generated from the
schema, and a matrix of bad values (wrong type, NaN, inf, negative, absurd) for every key of
every section: a ConfigError for each bad one, never another exception."""

from __future__ import annotations

import contextlib
import copy
import math
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import exit_code
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import ConfigProblems, Key, Section
from youbot_hil.common.toml import read_toml
from youbot_hil.control.agent.config import parse_agent_config
from youbot_hil.control.cooperation.coordinator_config import parse_coordinator_config
from youbot_hil.control.link.keys import generate_group, write_group
from youbot_hil.tools import config_reference
from youbot_hil.tools.demo.scenario import default_scenario_path, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
REFERENCE = ROOT / "docs" / "config-reference.md"


def _parse_agent(doc: dict[str, Any]) -> object:
    return parse_agent_config(doc, DEPLOY, "robot_a.toml")


def _parse_coordinator(doc: dict[str, Any]) -> object:
    return parse_coordinator_config(doc, DEPLOY, "coordinator.toml")


def _parse_scenario(doc: dict[str, Any]) -> object:
    return parse_scenario(doc, "default.toml")


KIND_FILES: dict[str, tuple[Path, Callable[[dict[str, Any]], object]]] = {
    "Robot config (one per robot)": (DEPLOY / "robot_a.toml", _parse_agent),
    "Coordinator config (the coordinator host)": (DEPLOY / "coordinator.toml", _parse_coordinator),
    "Demo scenario": (default_scenario_path(), _parse_scenario),
}


def _cases() -> list[tuple[str, Section, Key]]:
    return [(kind.title, sec, key) for kind in config_reference.KINDS
            for sec in kind.sections for key in sec.keys]  # fmt: skip


def _bad_values(key: Key) -> list[object]:
    if key.kind in ("floats", "ints"):
        n = key.length or 1
        return ["0,1", 5, ["x"] * n, [math.nan] * n, [math.inf] * n, [-1.0] * n, [-1] * n,
                [1e9] * n, [10**9] * n, [0.0] * (n + 1)]  # fmt: skip
    if key.kind in ("int", "float"):
        return ["abc", True, [1], math.nan, math.inf, -math.inf, -1, -1.0, 1e9, 10**9, 0.5]
    if key.kind == "bool":
        return ["yes", 1, math.nan]
    return [5, math.nan, True, [], "", "no such value: ;:/"]


def _target(doc: dict[str, Any], section: Section) -> dict[str, Any]:
    """The table of ``section`` inside ``doc`` (the first entry of an array, made if absent)."""
    node: Any = doc
    parts = section.name.split(".")
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if last and section.array:
            entries = node.setdefault(part, [])
            if not entries:
                entries.append(_minimal_entry(section))
            return entries[0]  # type: ignore[no-any-return]
        node = node.setdefault(part, {})
    return node  # type: ignore[no-any-return]


def _minimal_entry(section: Section) -> dict[str, Any]:
    """A valid entry of an array section (only the obstacle kinds are absent in the bases)."""
    samples = {"center": [1.0, 2.0, 0.0], "radius": 0.2, "kind": "stop_mocap", "at_s": 1.0}
    return {k.name: samples[k.name] for k in section.keys if k.required}


@pytest.mark.parametrize(("kind", "section", "key"), _cases(),
                         ids=lambda v: getattr(v, "name", str(v)))  # fmt: skip
def test_config_matrix_every_key_bad_values_refused_never_a_crash(
    kind: str, section: Section, key: Key
) -> None:
    path, parse = KIND_FILES[kind]
    base = read_toml(path)
    parse(copy.deepcopy(base))  # the base is valid
    for value in _bad_values(key):
        doc = copy.deepcopy(base)
        _target(doc, section)[key.name] = value
        _, error = key.check(value)
        try:
            parse(doc)
        except ConfigError as exc:
            assert str(exc), value
            if error is not None:
                assert key.name in str(exc), (key.name, value, str(exc))
            continue
        except Exception as exc:  # the bug this test exists for: a traceback
            pytest.fail(f"{kind} {section.title} {key.name} = {value!r}: {exc!r}")
        assert error is None, f"{section.title} {key.name} = {value!r} accepted ({error})"


def test_every_safety_key_refuses_inf_nan_negative_and_absurd() -> None:
    checked = 0
    for _, section, key in _cases():
        if not key.safety:
            continue
        n = key.length or 1
        listed = key.kind in ("floats", "ints")
        for value in (math.inf, math.nan, -1.0, 1e9):
            given = [value] * n if listed else value
            assert key.check(given)[1] is not None, (section.title, key.name, value)
        assert key.lo is not None and key.hi is not None, key.name  # a documented range
        checked += 1
    assert checked >= 30


@pytest.mark.parametrize(
    ("path", "table", "key", "value"),
    [  # the values of issue 12 item 5, each refused with file, key, value and range
        ("coordinator.toml", "coordinator", "report_timeout_ticks", math.inf),
        ("robot_a.toml", "driver", "controller_timeout_ms", 60000),
        ("robot_a.toml", "driver", "controller_timeout_ms", 0),
        ("robot_a.toml", "agent", "coordinator_timeout_s", 1e9),
        ("robot_a.toml", "agent", "max_consecutive_misses", 10**9),
        ("coordinator.toml", "coordinator", "max_pose_spread_m", math.inf),
        ("robot_a.toml", "agent", "base_velocity", [1000.0, 1000.0, 1000.0]),
        ("robot_a.toml", "agent", "tracking_gain", -5.0),
        ("robot_a.toml", "agent", "tracking_gain", math.nan),
        ("robot_a.toml", "agent", "arm_rate_hz", 1e9),
        ("robot_a.toml", "agent", "arm_rate_hz", math.inf),
        ("robot_a.toml", "agent", "id", -1),
        ("robot_a.toml", "agent", "id", 70000),
        ("robot_a.toml", "agent", "key_id", "abc"),
        ("robot_a.toml", "realtime", "priority", "high"),
        ("robot_a.toml", "realtime", "cpus", "0,1"),
        ("robot_a.toml", "agent", "freshness_window_s", math.inf),
    ],
)
def test_issue_values_refused_with_file_key_value_range(
    path: str, table: str, key: str, value: object
) -> None:
    parse = _parse_agent if path == "robot_a.toml" else _parse_coordinator
    doc = read_toml(DEPLOY / path)
    doc[table][key] = value
    with pytest.raises(ConfigProblems) as info:
        parse(doc)
    text = str(info.value)
    assert path in text and f"[{table}] {key} = " in text
    assert re.search(r"allowed|expected", text), text


def test_obstacle_center_scalar_refused() -> None:
    doc = read_toml(DEPLOY / "robot_a.toml")
    doc["agent"]["obstacle"] = [{"center": 5, "radius": 0.2}]
    with pytest.raises(ConfigError, match=r"\[\[agent.obstacle\]\] #1 center = 5: expected a list"):
        _parse_agent(doc)


def test_every_problem_is_listed_not_just_the_first() -> None:
    doc = read_toml(DEPLOY / "robot_a.toml")
    doc["agent"].update(arm_rate_hz=math.inf, tracking_gain=-5.0, key_id="abc")
    doc["driver"]["watchdog_timeout_ms"] = 0
    doc["mocap"]["stale_after"] = math.nan
    doc["realtime"]["cpus"] = "0,1"
    with pytest.raises(ConfigProblems) as info:
        _parse_agent(doc)
    keys = ("arm_rate_hz", "tracking_gain", "key_id", "watchdog_timeout_ms", "stale_after",
            "cpus")  # fmt: skip
    assert len(info.value.problems) == len(keys)
    for key in keys:
        assert sum(f" {key} = " in p for p in info.value.problems) == 1, key


# --- deploy/ and the reference ---------------------------------------------------------------
def _install(tmp_path: Path) -> Path:
    for f in DEPLOY.glob("*.toml"):
        shutil.copy(f, tmp_path / f.name)
    write_group(tmp_path, generate_group([("a", 1), ("b", 2)]))
    return tmp_path


def test_every_deploy_file_is_accepted_by_its_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = _install(tmp_path)
    commands = {"robot_a.toml": "agent", "robot_b.toml": "agent", "coordinator.toml": "coordinator"}
    # procedure.toml is read by youbot_hil.tools.procedure (tests/test_procedure.py)
    assert {p.name for p in DEPLOY.glob("*.toml")} == {*commands, "procedure.toml"}
    for name, command in commands.items():
        assert exit_code([command, "--config", str(d / name), "--check"]) == 0, name
        out = capsys.readouterr()
        assert ": OK: " in out.out, out.err
    text = (DEPLOY / "youbot-hil-agent.service").read_text(encoding="utf-8")
    assert "youbot-hil agent --config /etc/youbot-hil/robot.toml" in text


def test_check_lists_every_problem_and_the_key_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = _install(tmp_path)
    text = (d / "robot_a.toml").read_text(encoding="utf-8")
    text = text.replace("arm_rate_hz = 250.0", "arm_rate_hz = inf")
    text = text.replace("priority = 0", 'priority = "high"')
    (d / "bad.toml").write_text(text, encoding="utf-8")
    (d / "robot_a.key").chmod(0o644)  # readable by every user: refused
    assert exit_code(["agent", "--config", str(d / "bad.toml"), "--check"]) == 2
    err = capsys.readouterr().err
    assert "3 problem(s)" in err
    assert "[agent] arm_rate_hz = inf" in err and "[realtime] priority = 'high'" in err
    assert "robot_a.key" in err
    assert "Traceback" not in err


def test_check_of_a_file_whose_key_is_not_made_yet(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The deploy/ examples as shipped: the file is valid, its key comes with keygen. A
    missing key file is a note (exit 0); the agent itself refuses to start without it."""
    for name, command in (("robot_a.toml", "agent"), ("coordinator.toml", "coordinator")):
        assert exit_code([command, "--config", str(DEPLOY / name), "--check"]) == 0
        out = capsys.readouterr()
        assert "key not checked" in out.out and "does not exist yet" in out.err
    d = _install(tmp_path)
    (d / "robot_a.key").unlink()
    bad = (d / "robot_a.toml").read_text(encoding="utf-8").replace("250.0", "1e9", 1)
    (d / "bad.toml").write_text(bad, encoding="utf-8")
    assert exit_code(["agent", "--config", str(d / "bad.toml"), "--check"]) == 2


def test_check_refuses_the_partners_key_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = _install(tmp_path)
    text = (d / "robot_a.toml").read_text(encoding="utf-8").replace("robot_a.key", "robot_b.key")
    (d / "a_with_b.toml").write_text(text, encoding="utf-8")
    assert exit_code(["agent", "--config", str(d / "a_with_b.toml"), "--check"]) == 2
    assert "robot_b.key" in capsys.readouterr().err


def test_reference_is_generated_from_the_schema() -> None:
    text = REFERENCE.read_text(encoding="utf-8")
    assert config_reference.generated() in text, (
        "docs/config-reference.md is stale: python -m youbot_hil.tools.config_reference "
        "docs/config-reference.md"
    )


def test_reference_tables_list_exactly_the_keys_the_readers_accept() -> None:
    text = REFERENCE.read_text(encoding="utf-8")
    tables = re.split(r"^#### `(\[\[?[\w.]+\]\]?)`.*$", text, flags=re.MULTILINE)
    documented = {tables[i]: set(re.findall(r"^\| `(\w+)` \|", tables[i + 1], re.MULTILINE))
                  for i in range(1, len(tables), 2)}  # fmt: skip
    for kind in config_reference.KINDS:
        for sec in kind.sections:
            assert documented.get(sec.title) == sec.names(), sec.title


# --- any input: a ConfigError or a config, never another exception ---------------------------

_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**63), st.floats(), st.text(max_size=8)
)
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(_cases()), _values)
def test_any_value_anywhere_is_a_config_error_or_accepted(
    case: tuple[str, Section, Key], value: object
) -> None:
    kind, section, key = case
    path, parse = KIND_FILES[kind]
    doc = read_toml(path)
    _target(doc, section)[key.name] = value
    with contextlib.suppress(ConfigError):  # any other exception fails the test
        parse(doc)
