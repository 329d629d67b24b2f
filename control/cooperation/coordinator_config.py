"""The coordinator's TOML config file. Unknown entries are errors (typos must not pass).

Every key, unit, default and allowed range: :data:`COORDINATOR`, :data:`MISSION`,
:data:`AGENT` (docs/config-reference.md is generated from them); every problem of a file
is listed at once.

Format (paths relative to the config file)::

    [coordinator]
    listen = "10.0.0.1"           # bind address: default 127.0.0.1 (loopback only); on a LAN
                                  # the coordinator host's LAN address (docs/bring-up.md)
    port = 47100                  # UDP port; 0 picks a free one (printed at start)
    key_file = "coordinator.key"  # the coordinator's own key file, from `youbot-hil keygen`
    key_id = 1                    # optional: which key of each agent pair signs
    id = 0                        # optional: the coordinator's sender id
    base_rate_hz = 50.0           # optional
    report_timeout_ticks = 1.5    # optional: lost after this many silent ticks
    freshness_window_s = 0.25     # optional: largest accepted age of a report [s]
    max_pose_spread_m = 0.03      # optional: agents' object positions apart [m]
    max_pose_spread_rad = 0.05    # optional: agents' object orientations apart [rad]
    mu_0 = 0.0001                 # optional
    auto_start = true             # optional
    max_ticks = 0                 # optional: stop after this many ticks (0: no limit)
    linger_after_stop_s = 0.0     # optional: keep answering the agents this long after a
                                  # coordinated stop [s] (a restarted agent is taken at once)
    max_object_error_m = 0.03     # optional: an agent's object estimate from the object's
    max_object_error_rad = 0.05   # own MoCap pose ([mocap] below) [m], [rad]
    blocked_after_s = 5.0         # optional: no progress toward the goal this long: stop

    [mission]
    goal_position = [2.0, 0.0, 0.45]       # [m], world
    goal_quaternion = [0.0, 0.0, 0.0, 1.0] # optional (x, y, z, w)
    gain_linear = 0.5                      # optional, and the other MissionConfig fields

    [[agent]]
    id = 1
    address = "127.0.0.1:47101"   # optional: else answer where its packets come from

    [group]
    object_rigid_body_id = 3      # optional: the carried object's Motive rigid body

    [mocap]                       # optional (with object_rigid_body_id): the coordinator
    server_address = "10.0.0.5"   # tracks the object itself and checks every agent's object
    local_address = "10.0.0.1"    # estimate against it (youbot_hil.mocap.client_config.SECTION,
                                  # [mocap.transform]; no [[mocap.bodies]])
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import REQUIRED, Key, Problems, Section, check_sections
from youbot_hil.common.toml import read_toml
from youbot_hil.control.cooperation.coordination import MU_0, PROJECTION_THRESHOLD
from youbot_hil.control.cooperation.coordinator import (
    GRASP_TOLERANCE_M,
    GRASP_TOLERANCE_RAD,
    AgentEndpoint,
    CoordinatorConfig,
)
from youbot_hil.control.cooperation.mission import MissionConfig
from youbot_hil.control.link.keys import MAX_KEY_ID
from youbot_hil.control.link.udp import Address, parse_address
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig

DEFAULT_LISTEN = "127.0.0.1"
"""Loopback: agents on other computers reach it only once ``listen`` is the LAN address."""
DEFAULT_PORT = 47100

COORDINATOR = Section(
    "coordinator",
    (
        Key("listen", "ipv4", DEFAULT_LISTEN,
            doc="bind address; loopback by default: set the coordinator host's LAN address"),
        Key("port", "int", DEFAULT_PORT, "", 0, 65535, doc="UDP port (0: a free one, printed)"),
        Key("key_file", "str", REQUIRED, doc="the coordinator's key file (relative to this file)"),
        Key("key_id", "int", None, "", 0, MAX_KEY_ID, doc="which key of each agent pair signs"),
        Key("id", "int", 0, "", 0, 0, doc="the coordinator's sender id (always 0)"),
        Key("base_rate_hz", "float", 50.0, "Hz", 5.0, 200.0, safety=True,
            doc="coordinator tick rate (the agents' base rate)"),
        Key("report_timeout_ticks", "float", 1.5, "ticks", 1.0, 25.0, safety=True,
            doc="an agent silent this many ticks is lost: the group stops"),
        Key("freshness_window_s", "float", 0.25, "s", 0.01, 2.0, safety=True,
            doc="largest accepted age of an agent report"),
        Key("max_pose_spread_m", "float", GRASP_TOLERANCE_M, "m", 0.001, 0.2, safety=True,
            doc="two agents' object positions further apart than this: the group stops "
                "(default: the grasp tolerance, docs/mocap-trust.md)"),
        Key("max_pose_spread_rad", "float", GRASP_TOLERANCE_RAD, "rad", 0.001, 0.5,
            safety=True,
            doc="two agents' object orientations further apart than this: the group stops"),
        Key("max_object_error_m", "float", GRASP_TOLERANCE_M, "m", 0.001, 0.2, safety=True,
            doc="with [mocap]: an agent's object position this far from the object's own "
                "MoCap pose stops the group (default: the grasp tolerance)"),
        Key("max_object_error_rad", "float", GRASP_TOLERANCE_RAD, "rad", 0.001, 0.5,
            safety=True,
            doc="with [mocap]: an agent's object orientation this far from the object's "
                "MoCap pose stops the group"),
        Key("mu_0", "float", MU_0, "m/s", 1e-9, 1.0,
            doc="floor of the weights of eq. 12 (mu_i = mu_0 + |x_d - x_t,i|)"),
        Key("projection_threshold", "float", PROJECTION_THRESHOLD, "", 1e-6, 1.0,
            doc="s_th of the feasible-space projector: a direction the agents' H differ in "
                "by this much is removed exactly, less: smoothly in part (eqs. 10-11)"),
        Key("blocked_after_s", "float", 5.0, "s", 0.0, 600.0, safety=True,
            doc="no progress toward the goal this long in TRANSPORT: BLOCKED stop (0: "
                "never)"),
        Key("blocked_progress_m", "float", 0.02, "m", 0.001, 1.0,
            doc="what counts as progress: a new best distance by this (or a tenth of it)"),
        Key("blocked_progress_rad", "float", 0.05, "rad", 0.001, 1.0,
            doc="or a new best orientation error by this (or a tenth of it)"),
        Key("desired_acceleration", "floats", [0.3, 0.6], "m/s^2, rad/s^2", 0.01, 5.0,
            length=2, safety=True,
            doc="rate limit of the desired velocity (linear, angular norms): the bases "
                "ramp up, the arms need not make up for them"),
        Key("auto_start", "bool", True, doc="start the transport once every agent is ready"),
        Key("max_ticks", "int", 0, "ticks", 0, 100_000_000, doc="stop after this many (0: none)"),
        Key("linger_after_stop_s", "float", 0.0, "s", 0.0, 86_400.0,
            doc="after a coordinated stop keep sending the stop and answering the agents "
                "(handshakes of restarted agents) this long, or until SIGTERM; 0: exit"),
    ),
    doc="the coordinator host (control/cooperation/coordinator_config.py)",
)  # fmt: skip
"""The ``[coordinator]`` table."""

MISSION = Section(
    "mission",
    (
        Key("goal_position", "floats", REQUIRED, "m", -1000.0, 1000.0, length=3,
            doc="object goal position, world"),
        Key("goal_quaternion", "floats", [0.0, 0.0, 0.0, 1.0], "", -1.0, 1.0, length=4,
            doc="object goal orientation (x, y, z, w)"),
        Key("gain_linear", "float", 0.5, "1/s", 0.0, 10.0, lo_open=True, safety=True,
            doc="desired velocity = gain * position error"),
        Key("gain_angular", "float", 0.5, "1/s", 0.0, 10.0, lo_open=True, safety=True,
            doc="desired angular velocity = gain * orientation error"),
        Key("max_linear_speed", "float", 0.1, "m/s", 0.0, 0.8, lo_open=True, safety=True,
            doc="object speed limit (the youBot base: 0.8 m/s)"),
        Key("max_angular_speed", "float", 0.2, "rad/s", 0.0, 1.5, lo_open=True, safety=True,
            doc="object angular speed limit"),
        Key("position_tolerance_m", "float", 0.01, "m", 0.001, 1.0, doc="goal reached within"),
        Key("orientation_tolerance_rad", "float", 0.02, "rad", 0.001, 1.0,
            doc="goal reached within"),
    ),
    doc="the group's goal (control/cooperation/mission.py)",
)  # fmt: skip
"""The ``[mission]`` table."""

AGENT = Section(
    "agent",
    (
        Key("id", "int", REQUIRED, "", 1, 65535, doc="the agent's id ([agent] id of its robot)"),
        Key("address", "address", None,
            doc="where it listens ([agent] listen); else answer where its packets come from"),
    ),
    array=True,
    doc="one per robot of the group",
)  # fmt: skip
"""One ``[[agent]]`` entry."""

GROUP = Section(
    "group",
    (
        Key("object_rigid_body_id", "int", None, "", 0, 65535,
            doc="Motive streaming id of the carried object (calibrate grasp --group; with "
                "[mocap], the coordinator's object cross-check)"),
    ),
    doc="the group's shared MoCap facts",
)  # fmt: skip
"""The ``[group]`` table."""

OBJECT = "object"
"""The object's name among the coordinator's MoCap bodies."""

SECTIONS = (COORDINATOR, MISSION, AGENT, GROUP)


@dataclass(frozen=True)
class CoordinatorSetup:
    """A loaded config file: the coordinator config plus where to listen and the key file."""

    config: CoordinatorConfig
    listen: Address
    key_file: Path
    max_ticks: int | None
    mocap: ClientConfig | None = None
    """The NatNet client that tracks the object (its one body: OBJECT), or None."""


_PASSED_THROUGH = (
    "base_rate_hz",
    "report_timeout_ticks",
    "freshness_window_s",
    "max_pose_spread_m",
    "max_pose_spread_rad",
    "mu_0",
    "projection_threshold",
    "auto_start",
    "linger_after_stop_s",
    "max_object_error_m",
    "max_object_error_rad",
    "blocked_after_s",
    "blocked_progress_m",
    "blocked_progress_rad",
    "desired_acceleration",
)


def _endpoint(entry: dict[str, Any], index: int, problems: Problems) -> AgentEndpoint | None:
    if "id" not in entry:
        return None  # its problem is recorded
    address = None
    if "address" in entry:
        try:
            address = parse_address(entry["address"])
        except ConfigError as exc:
            problems.add(f"[[agent]] #{index + 1} {exc}")
            return None
    return AgentEndpoint(entry["id"], address)


def parse_coordinator_config(
    doc: dict[str, Any], base_dir: Path, source: str = "coordinator config"
) -> CoordinatorSetup:
    """Build the setup from a parsed TOML document.

    Raises:
        ConfigProblems: (a ConfigError) listing every problem of the document.
    """
    problems = Problems(source)
    parts = check_sections(doc, {"coordinator": COORDINATOR, "mission": MISSION,
                                 "agent": AGENT, "group": GROUP, "mocap": None},
                           problems)  # fmt: skip
    group = GROUP.check(parts.get("group", {}), problems) or {}
    mocap = _object_tracking(parts, group, problems)
    if "coordinator" not in parts:
        problems.add("[coordinator] section is required (key_file)")
    if "mission" not in parts:
        problems.add("[mission] section is required (goal_position)")
    c = COORDINATOR.check(parts.get("coordinator", {}), problems) or {}
    m = MISSION.check(parts.get("mission", {}), problems) if "mission" in parts else None
    agents = AGENT.check_array(parts.get("agent"), problems)
    endpoints = [_endpoint(a, i, problems) for i, a in enumerate(agents)]
    problems.raise_if_any()
    config: CoordinatorConfig | None = None
    try:
        mission = MissionConfig(**(m or {}))
        config = CoordinatorConfig(
            agents=tuple(e for e in endpoints if e is not None),
            mission=mission,
            coordinator_id=c.get("id", 0),
            key_id=c.get("key_id"),
            **{k: c[k] for k in _PASSED_THROUGH if k in c},
        )
    except ConfigError as exc:
        problems.take(exc)
    problems.raise_if_any()
    if config is None:  # pragma: no cover - a problem was recorded
        raise ConfigError(f"{source}: invalid")
    max_ticks = c.get("max_ticks", 0)
    return CoordinatorSetup(
        config=config,
        listen=(c.get("listen", DEFAULT_LISTEN), c.get("port", DEFAULT_PORT)),
        key_file=(base_dir / c["key_file"]).resolve(),
        max_ticks=max_ticks if max_ticks > 0 else None,
        mocap=mocap,
    )


def _object_tracking(
    parts: dict[str, Any], group: dict[str, Any], problems: Problems
) -> ClientConfig | None:
    """The ``[mocap]`` table as the object's tracker (its body: ``[group]
    object_rigid_body_id``), None without it; problems recorded."""
    if "mocap" not in parts:
        return None
    table = parts["mocap"]
    if isinstance(table, dict) and "bodies" in table:
        problems.add("[mocap] of the coordinator tracks only the object ([group] "
                     "object_rigid_body_id): remove its [[mocap.bodies]]")  # fmt: skip
        return None
    body = group.get("object_rigid_body_id")
    if body is None:
        problems.add("[mocap] needs [group] object_rigid_body_id (the object it tracks)")
        return None
    cfg = ClientConfig.checked(table, problems)
    if cfg is None:
        return None
    return dataclasses.replace(cfg, bodies=(BodyMapping(OBJECT, rigid_body_id=int(body)),))


def load_coordinator_config(path: str | Path) -> CoordinatorSetup:
    """Read and check a coordinator config file; ConfigError (every problem) when invalid."""
    p = Path(path)
    return parse_coordinator_config(read_toml(p, "coordinator config"), p.parent, str(p))
