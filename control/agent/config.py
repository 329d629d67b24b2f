"""The robot's TOML config file for ``youbot-hil agent``. Unknown entries are errors.

Format (paths relative to the file)::

    [agent]
    id = 1                          # sender id (1..65535; the coordinator is 0)
    name = "a"                      # MoCap robot name (its [[mocap.bodies]] entry)
    coordinator = "10.0.0.1:47100"  # the coordinator's UDP address
    listen = "0.0.0.0:47101"        # optional: where this agent receives (default any port)
    key_file = "robot_a.key"        # this robot's own key file, from `youbot-hil keygen`
    key_id = 1                      # optional: which key of the file signs
    freshness_window_s = 0.25       # optional: largest accepted age of a command [s]
    arm_rate_hz = 250.0             # optional, and the other AgentParams fields:
    base_rate_hz = 50.0             #   coordinator_timeout_s, mocap_timeout_s,
    tool_offset = [0, 0, 0, 0, 0, 0, 1]  # startup_timeout_s, max_consecutive_misses, solver,
                                    #   tracking_gain, base_velocity
    [[agent.obstacle]]
    center = [1.6, 0.8, 0.0]
    radius = 0.2

    [driver]    # youbot_hil.driver.config.DriverConfig
    [mocap]     # youbot_hil.mocap.client_config.ClientConfig.from_mapping
    [realtime]  # priority = 0, cpus = [], gc = "default", strict = false
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.toml import read_toml
from youbot_hil.control.agent.realtime import RealtimeSettings
from youbot_hil.control.agent.runtime import AgentParams
from youbot_hil.control.link.session import DEFAULT_FRESHNESS_S
from youbot_hil.control.link.udp import Address, parse_address
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.driver.config import DriverConfig
from youbot_hil.mocap.client_config import ClientConfig

_FLOATS = (
    "arm_rate_hz",
    "base_rate_hz",
    "coordinator_timeout_s",
    "mocap_timeout_s",
    "startup_timeout_s",
    "tracking_gain",
)
_AGENT_KEYS = {
    "id", "name", "coordinator", "listen", "key_file", "key_id", "freshness_window_s",
    "obstacle",
    "tool_offset", "max_consecutive_misses", "solver", "base_velocity", *_FLOATS,
}  # fmt: skip


@dataclass(frozen=True)
class AgentConfig:
    """A loaded robot config."""

    params: AgentParams
    coordinator: Address
    listen: Address
    key_file: Path
    key_id: int | None
    freshness_window_s: float
    driver: DriverConfig
    mocap: ClientConfig
    realtime: RealtimeSettings


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    return float(value)


def _params(a: dict[str, Any], where: str) -> AgentParams:
    kwargs: dict[str, Any] = {}
    for key in _FLOATS:
        if key in a:
            kwargs[key] = _number(a[key], f"{where}.{key}")
    if "max_consecutive_misses" in a:
        kwargs["max_consecutive_misses"] = int(_number(a["max_consecutive_misses"], where))
    if "solver" in a:
        kwargs["solver"] = str(a["solver"])
    for key, n in (("tool_offset", 7), ("base_velocity", 3)):
        if key in a:
            value = a[key]
            if not isinstance(value, list) or len(value) != n:
                raise ConfigError(f"{where}.{key}: expected a list of {n} numbers")
            kwargs[key] = tuple(_number(v, f"{where}.{key}") for v in value)
    obstacles = []
    for i, ob in enumerate(a.get("obstacle", [])):
        if not isinstance(ob, dict) or set(ob) != {"center", "radius"}:
            raise ConfigError(f"{where}.obstacle #{i + 1}: needs center = [x, y, z] and radius")
        center = tuple(_number(v, f"{where}.obstacle.center") for v in ob["center"])
        if len(center) != 3:
            raise ConfigError(f"{where}.obstacle #{i + 1}: center needs 3 numbers")
        obstacles.append(
            Hemisphere((center[0], center[1], center[2]), _number(ob["radius"], where))
        )
    ident, name = a.get("id"), a.get("name")
    if isinstance(ident, bool) or not isinstance(ident, int) or not isinstance(name, str):
        raise ConfigError(f"{where}: id (integer) and name (string) are required")
    return AgentParams(agent_id=ident, name=name, obstacles=tuple(obstacles), **kwargs)


def _freshness(a: dict[str, Any], where: str) -> float:
    value = _number(a.get("freshness_window_s", DEFAULT_FRESHNESS_S), f"{where}.freshness")
    if not 0 < value <= 10:
        raise ConfigError(f"{where}.freshness_window_s {value} must be in (0, 10] s")
    return value


def parse_agent_config(
    doc: dict[str, Any], base_dir: Path, source: str = "<config>"
) -> AgentConfig:
    """Build the config from a parsed TOML document; ConfigError naming the bad entry."""
    unknown = set(doc) - {"agent", "driver", "mocap", "realtime"}
    if unknown:
        raise ConfigError(f"{source}: unknown sections {sorted(unknown)}")
    a = doc.get("agent")
    if not isinstance(a, dict):
        raise ConfigError(f"{source}: [agent] section is required")
    bad = sorted(set(a) - _AGENT_KEYS)
    if bad:
        raise ConfigError(
            f"{source}: [agent]: unknown entries {bad} (valid: {sorted(_AGENT_KEYS)})"
        )
    for key in ("coordinator", "key_file"):
        if not isinstance(a.get(key), str):
            raise ConfigError(f"{source}: [agent].{key} is required (a string)")
    rt = doc.get("realtime", {})
    if not isinstance(rt, dict) or set(rt) - {"priority", "cpus", "gc", "strict"}:
        raise ConfigError(f"{source}: [realtime] takes priority, cpus, gc, strict")
    realtime = RealtimeSettings(
        priority=int(rt.get("priority", 0)),
        cpus=tuple(int(c) for c in rt.get("cpus", [])),
        gc=str(rt.get("gc", "default")),
        strict=bool(rt.get("strict", False)),
    )
    key_id = a.get("key_id")
    return AgentConfig(
        params=_params(a, f"{source}: [agent]"),
        coordinator=parse_address(a["coordinator"]),
        listen=parse_address(a.get("listen", "127.0.0.1:0")),
        key_file=(base_dir / a["key_file"]).resolve(),
        key_id=int(key_id) if key_id is not None else None,
        freshness_window_s=_freshness(a, f"{source}: [agent]"),
        driver=DriverConfig.from_mapping(doc.get("driver", {}), f"{source}: [driver]"),
        mocap=ClientConfig.from_mapping(doc.get("mocap", {})),
        realtime=realtime,
    )


def load_agent_config(path: str | Path) -> AgentConfig:
    """Read and check a robot config file; ConfigError when missing or invalid."""
    p = Path(path)
    return parse_agent_config(read_toml(p, "robot config"), p.parent, str(p))
