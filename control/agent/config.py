"""The robot's TOML config file for ``youbot-hil agent``. Unknown entries are errors.

Sections (every key, unit, default and allowed range: :data:`AGENT`, :data:`OBSTACLE`, and
the tables of the other layers; docs/config-reference.md lists them all, generated from the
same objects)::

    [agent]                         # this robot's agent; paths relative to the file
    id = 1                          # sender id (1..65535; the coordinator is 0)
    name = "a"                      # MoCap robot name (its [[mocap.bodies]] entry)
    coordinator = "10.0.0.1:47100"  # the coordinator's UDP address
    listen = "10.0.0.11:47101"      # where this agent receives (default 127.0.0.1, any port)
    key_file = "robot_a.key"        # this robot's own key file, from `youbot-hil keygen`
    ...                             # rates, timeouts, gains, the pre-motion check
    [[agent.obstacle]]              # hemispheres on the floor (world frame)
    [driver]                        # youbot_hil.driver.config.SECTION
    [mocap]                         # youbot_hil.mocap.client_config.SECTION
    [mocap.transform]               # youbot_hil.mocap.transform.TRANSFORM (up axis)
    [[mocap.bodies]]                # youbot_hil.mocap.client_config.BODIES
    [realtime]                      # youbot_hil.control.agent.realtime.SECTION

Every problem of a file is listed at once (:class:`~youbot_hil.common.schema.ConfigProblems`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import REQUIRED, Key, Problems, Section, check_sections
from youbot_hil.common.toml import read_toml
from youbot_hil.control.agent.realtime import RealtimeSettings
from youbot_hil.control.agent.runtime import AgentParams
from youbot_hil.control.link.keys import MAX_KEY_ID
from youbot_hil.control.link.session import DEFAULT_FRESHNESS_S
from youbot_hil.control.link.udp import Address, parse_address
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.driver.config import DriverConfig
from youbot_hil.mocap.client_config import ClientConfig

DEFAULT_LISTEN = "127.0.0.1:0"
"""Loopback, any port: a robot on a LAN must set ``listen`` to its LAN address."""

AGENT = Section(
    "agent",
    (
        Key("id", "int", REQUIRED, "", 1, 65535, doc="sender id of this robot's packets"),
        Key("name", "str", REQUIRED, doc="robot name: its [[mocap.bodies]] robot and label"),
        Key("coordinator", "address", REQUIRED, lo=1, doc="the coordinator's UDP HOST:PORT"),
        Key("listen", "address", DEFAULT_LISTEN,
            doc="where this agent receives; loopback by default: set the robot's LAN address"),
        Key("key_file", "str", REQUIRED, doc="this robot's own key file (relative to this file)"),
        Key("key_id", "int", None, "", 0, MAX_KEY_ID, doc="which key of the file signs"),
        Key("freshness_window_s", "float", DEFAULT_FRESHNESS_S, "s", 0.01, 2.0, safety=True,
            doc="largest accepted age of a coordinator command"),
        Key("arm_rate_hz", "float", 250.0, "Hz", 50.0, 1000.0, safety=True,
            doc="arm loop (TPIK2) rate; an integer multiple of base_rate_hz"),
        Key("base_rate_hz", "float", 50.0, "Hz", 5.0, 200.0, safety=True,
            doc="base loop (TPIK1, coordinator exchange) rate"),
        Key("coordinator_timeout_s", "float", 0.05, "s", 0.01, 0.5, safety=True,
            doc="no verified command this long: LOST_COORDINATOR stop"),
        Key("mocap_timeout_s", "float", 0.1, "s", 0.01, 0.5, safety=True,
            doc="no MoCap pose of this robot this long: LOST_MOCAP stop"),
        Key("startup_timeout_s", "float", 3.0, "s", 0.5, 60.0, safety=True,
            doc="longest wait for statuses and a MoCap fix before enabling"),
        Key("max_consecutive_misses", "int", 3, "ticks", 1, 100, safety=True,
            doc="deadline misses in a row tolerated before a DEADLINE stop"),
        Key("solver", "choice", "icat", choices=("icat", "qp"), doc="TPIK solver"),
        Key("tracking_gain", "float", 2.0, "1/s", 0.0, 20.0, safety=True,
            doc="correction toward the integrated cooperative reference (0: off)"),
        Key("base_velocity", "floats", [0.3, 0.3, 0.15], "m/s, m/s, rad/s", 0.0, 0.8,
            length=3, safety=True, doc="TPIK1's hard bounds on |vx|, |vy|, |wz| (a faster "
            "turn than the arm can follow shows as grasp error: docs/object-avoidance.md)"),
        Key("detour_speed", "float", 0.15, "m/s", 0.0, 0.5,
            doc="sideways speed asked for when an obstacle stands dead ahead of the base "
            "(0: none; docs/object-avoidance.md)"),
        Key("tool_offset", "floats", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "m, quaternion",
            -2.0, 2.0, length=7, doc="object frame in the tool frame (x, y, z, qx, qy, qz, qw)"),
        Key("start_pose", "floats", None, "m, m, rad", -100.0, 100.0, length=3,
            doc="pre-motion check: where the base must stand (x, y, yaw), world"),
        Key("max_start_error_m", "float", 0.2, "m", 0.01, 1.0, safety=True,
            doc="pre-motion check: MoCap vs start_pose, and MoCap drift vs odometry"),
        Key("max_start_error_rad", "float", 0.3, "rad", 0.01, 1.0, safety=True,
            doc="pre-motion check: MoCap yaw vs start_pose yaw"),
        Key("max_tilt_rad", "float", 0.15, "rad", 0.01, 0.5, safety=True,
            doc="pre-motion check: the MoCap base must be level (a wrong up axis is not)"),
        Key("max_height_m", "float", 0.3, "m", 0.05, 2.0, safety=True,
            doc="pre-motion check: the MoCap base must be near the floor, abs(z)"),
    ),
    doc="this robot's agent (control/agent/config.py)",
    subtables=("obstacle",),
)  # fmt: skip
"""The ``[agent]`` table."""

OBSTACLE = Section(
    "agent.obstacle",
    (
        Key("center", "floats", REQUIRED, "m", -100.0, 100.0, length=3,
            doc="centre on the floor (x, y, z), world"),
        Key("radius", "float", REQUIRED, "m", 0.01, 10.0, doc="hemisphere radius"),
    ),
    array=True,
    doc="obstacles for the avoidance task",
)  # fmt: skip
"""One ``[[agent.obstacle]]`` entry."""

SECTIONS = (AGENT, OBSTACLE)
"""The agent's own sections (the file also holds [driver], [mocap], [realtime])."""
_PARAMS = {
    "arm_rate_hz", "base_rate_hz", "coordinator_timeout_s", "mocap_timeout_s",
    "startup_timeout_s", "max_consecutive_misses", "solver", "tracking_gain", "base_velocity",
    "detour_speed", "tool_offset", "start_pose", "max_start_error_m", "max_start_error_rad",
    "max_tilt_rad", "max_height_m",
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


def _address(text: str, where: str, problems: Problems) -> Address | None:
    try:
        return parse_address(text)
    except ConfigError as exc:
        problems.add(f"[agent] {where}: {exc}")
        return None


def _params(a: dict[str, Any], obstacles: list[dict[str, Any]], problems: Problems) -> Any:
    kwargs = {k: v for k, v in a.items() if k in _PARAMS}
    hemispheres = tuple(Hemisphere(o["center"], o["radius"]) for o in obstacles)
    try:
        return AgentParams(agent_id=a["id"], name=a["name"], obstacles=hemispheres, **kwargs)
    except ConfigError as exc:
        problems.add(f"[agent] {exc}")
        return None


def parse_agent_config(
    doc: dict[str, Any], base_dir: Path, source: str = "<config>"
) -> AgentConfig:
    """Build the config from a parsed TOML document.

    Raises:
        ConfigProblems: (a ConfigError) listing every problem of the document.
    """
    problems = Problems(source)
    parts = check_sections(
        doc, {"agent": AGENT, "driver": None, "mocap": None, "realtime": None}, problems
    )
    if "agent" not in parts:
        problems.add("[agent] section is required (id, name, coordinator, key_file)")
    raw = parts.get("agent", {})
    a = AGENT.check(raw, problems) or {}
    obstacles = OBSTACLE.check_array(raw.get("obstacle") if isinstance(raw, dict) else None,
                                     problems)  # fmt: skip
    driver = DriverConfig.checked(parts.get("driver", {}), problems)
    mocap = ClientConfig.checked(parts.get("mocap", {}), problems)
    realtime = RealtimeSettings.checked(parts.get("realtime", {}), problems)
    if problems:
        problems.raise_if_any()
    params = _params(a, obstacles, problems)
    coordinator = _address(a["coordinator"], "coordinator", problems)
    listen = _address(a.get("listen", DEFAULT_LISTEN), "listen", problems)
    if mocap is not None and a["name"] not in {b.robot for b in mocap.bodies}:
        problems.add(
            f"[mocap] no [[mocap.bodies]] entry for robot {a['name']!r} ([agent] name): "
            "the agent would never get a MoCap fix"
        )
    problems.raise_if_any()
    if None in (params, coordinator, listen, driver, mocap, realtime):  # pragma: no cover
        raise ConfigError(f"{source}: invalid")
    return AgentConfig(
        params=params,
        coordinator=coordinator,  # type: ignore[arg-type]
        listen=listen,  # type: ignore[arg-type]
        key_file=(base_dir / a["key_file"]).resolve(),
        key_id=a.get("key_id"),
        freshness_window_s=a.get("freshness_window_s", DEFAULT_FRESHNESS_S),
        driver=driver,  # type: ignore[arg-type]
        mocap=mocap,  # type: ignore[arg-type]
        realtime=realtime,  # type: ignore[arg-type]
    )


def load_agent_config(path: str | Path) -> AgentConfig:
    """Read and check a robot config file; ConfigError (every problem) when invalid."""
    p = Path(path)
    return parse_agent_config(read_toml(p, "robot config"), p.parent, str(p))
