"""The coordinator's TOML config file. Unknown entries are errors (typos must not pass).

Format (paths relative to the config file)::

    [coordinator]
    listen = "127.0.0.1"          # bind address (default 127.0.0.1)
    port = 47100                  # UDP port; 0 picks a free one (printed at start)
    key_file = "coordinator.key"  # the coordinator's own key file, from `youbot-hil keygen`
    key_id = 1                    # optional: which key of each agent pair signs
    id = 0                        # optional: the coordinator's sender id
    base_rate_hz = 50.0           # optional
    report_timeout_ticks = 1.5    # optional: lost after this many silent ticks
    freshness_window_s = 0.25     # optional: largest accepted age of a report [s]
    max_pose_spread_m = 0.03      # optional: agents' object positions apart [m]
    max_pose_spread_rad = 0.05    # optional: agents' object orientations apart [rad]
    mu_0 = 0.001                  # optional
    auto_start = true             # optional
    max_ticks = 0                 # optional: stop after this many ticks (0: no limit)

    [mission]
    goal_position = [2.0, 0.0, 0.45]       # [m], world
    goal_quaternion = [0.0, 0.0, 0.0, 1.0] # optional (x, y, z, w)
    gain_linear = 0.5                      # optional, and the other MissionConfig fields

    [[agent]]
    id = 1
    address = "127.0.0.1:47101"   # optional: else answer where its packets come from
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.toml import read_toml
from youbot_hil.control.cooperation.coordinator import AgentEndpoint, CoordinatorConfig
from youbot_hil.control.cooperation.mission import MissionConfig
from youbot_hil.control.link.udp import Address, parse_address

_COORDINATOR_KEYS = {
    "listen": str,
    "port": int,
    "key_file": str,
    "key_id": int,
    "id": int,
    "base_rate_hz": float,
    "report_timeout_ticks": float,
    "freshness_window_s": float,
    "max_pose_spread_m": float,
    "max_pose_spread_rad": float,
    "mu_0": float,
    "auto_start": bool,
    "max_ticks": int,
}
_MISSION_KEYS = {
    "goal_position": list,
    "goal_quaternion": list,
    "gain_linear": float,
    "gain_angular": float,
    "max_linear_speed": float,
    "max_angular_speed": float,
    "position_tolerance_m": float,
    "orientation_tolerance_rad": float,
}
_PASSED_THROUGH = (
    "base_rate_hz",
    "report_timeout_ticks",
    "freshness_window_s",
    "max_pose_spread_m",
    "max_pose_spread_rad",
    "mu_0",
    "auto_start",
)


@dataclass(frozen=True)
class CoordinatorSetup:
    """A loaded config file: the coordinator config plus where to listen and the key file."""

    config: CoordinatorConfig
    listen: Address
    key_file: Path
    max_ticks: int | None


def _checked(table: Any, allowed: dict[str, type], where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    unknown = set(table) - set(allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown entries {sorted(unknown)} (valid: {sorted(allowed)})")
    return {name: _coerce(value, allowed[name], f"{where}.{name}") for name, value in table.items()}


def _coerce(value: Any, kind: type, where: str) -> Any:
    is_int = isinstance(value, int) and not isinstance(value, bool)
    if kind is float and is_int:
        return float(value)
    if isinstance(value, kind) and (kind is not int or is_int):
        return value
    raise ConfigError(f"{where}: expected {kind.__name__}, got {value!r}")


def _floats(value: list[Any], n: int, where: str) -> tuple[float, ...]:
    if len(value) != n or not all(isinstance(v, (int, float)) for v in value):
        raise ConfigError(f"{where}: expected {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _mission(table: Any) -> MissionConfig:
    m = _checked(table, _MISSION_KEYS, "[mission]")
    if "goal_position" not in m:
        raise ConfigError("[mission]: goal_position is required")
    m["goal_position"] = _floats(m["goal_position"], 3, "[mission].goal_position")
    if "goal_quaternion" in m:
        m["goal_quaternion"] = _floats(m["goal_quaternion"], 4, "[mission].goal_quaternion")
    return MissionConfig(**m)


def _agent(table: Any, index: int) -> AgentEndpoint:
    where = f"[[agent]] #{index + 1}"
    a = _checked(table, {"id": int, "address": str}, where)
    if "id" not in a:
        raise ConfigError(f"{where}: id is required")
    address = parse_address(a["address"]) if "address" in a else None
    return AgentEndpoint(a["id"], address)


def parse_coordinator_config(doc: dict[str, Any], base_dir: Path) -> CoordinatorSetup:
    """Build the setup from a parsed TOML document; ConfigError naming the bad entry."""
    unknown = set(doc) - {"coordinator", "mission", "agent"}
    if unknown:
        raise ConfigError(
            f"unknown sections {sorted(unknown)} (valid: coordinator, mission, agent)"
        )
    c = _checked(doc.get("coordinator", {}), _COORDINATOR_KEYS, "[coordinator]")
    if "key_file" not in c:
        raise ConfigError("[coordinator]: key_file is required")
    agents = doc.get("agent", [])
    if not isinstance(agents, list):
        raise ConfigError("[[agent]] must be an array of tables")
    if "mission" not in doc:
        raise ConfigError("[mission] section is required (goal_position)")
    config = CoordinatorConfig(
        agents=tuple(_agent(a, i) for i, a in enumerate(agents)),
        mission=_mission(doc["mission"]),
        coordinator_id=c.get("id", 0),
        key_id=c.get("key_id"),
        **{k: c[k] for k in _PASSED_THROUGH if k in c},
    )
    port = c.get("port", 47100)
    if not 0 <= port <= 0xFFFF:
        raise ConfigError(f"[coordinator].port {port} out of range 0..65535")
    max_ticks = c.get("max_ticks", 0)
    return CoordinatorSetup(
        config=config,
        listen=(c.get("listen", "127.0.0.1"), port),
        key_file=(base_dir / c["key_file"]).resolve(),
        max_ticks=max_ticks if max_ticks > 0 else None,
    )


def load_coordinator_config(path: str | Path) -> CoordinatorSetup:
    """Read and check a coordinator config file; ConfigError when missing or invalid."""
    p = Path(path)
    doc = read_toml(p, "coordinator config")
    try:
        return parse_coordinator_config(doc, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
