"""Demo scenarios in TOML: robots, the carried object, obstacles, goal, rates, noise, faults.

The format is documented in ``docs/scenarios.md``; the default scenario ships with the
package (``tools/scenarios/default.toml``). Unknown sections and keys are errors (a typo must
not silently fall back to a default); every error names the file and the entry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import REQUIRED, Key, Problems, Section, check_sections
from youbot_hil.common.toml import read_toml
from youbot_hil.control.model.youbot import READY_POSE

READY_ARM: tuple[float, ...] = tuple(READY_POSE)
OBJECT_SHAPES = ("box", "capsule")
FAULT_KINDS = ("kill_coordinator", "kill_agent", "restart_agent", "stop_mocap", "nan_report")
AGENT_SPACING_M = 0.9  # lateral spacing of robots added by with_agents()
_P = "probability per frame"

SECTIONS = (
    Section("scenario", (
        Key("name", "str", None, doc="label (default: the file name)"),
        Key("duration_s", "float", 40.0, "s", 0.1, 3600.0, doc="simulated time limit"),
        Key("settle_s", "float", 0.5, "s", 0.0, 60.0, doc="simulated after the group stopped"),
        Key("avoiding_agent", "str", None, doc="the robot whose avoidance drives the weights"),
    ), doc="the run"),
    Section("rates", (
        Key("arm_hz", "float", 250.0, "Hz", 50.0, 1000.0, safety=True, doc="TPIK2 + arm frames"),
        Key("base_hz", "float", 50.0, "Hz", 5.0, 200.0, safety=True,
            doc="TPIK1 + base frames + coordinator; arm_hz an integer multiple of it"),
    ), doc="loop rates"),
    Section("robot", (
        Key("name", "str", REQUIRED, doc="MoCap body name (no '/')"),
        Key("id", "int", None, "", 1, 65535, doc="agent id (default: its position, 1..)"),
        Key("base_pose", "floats", REQUIRED, "m, m, rad", -100.0, 100.0, length=3,
            doc="start base pose (x, y, yaw), world"),
        Key("arm", "floats", list(READY_ARM), "rad", -7.0, 7.0, length=5,
            doc="start arm angles (driver convention)"),
    ), array=True, doc="two or more"),
    Section("object", (
        Key("position", "floats", None, "m", -100.0, 100.0, length=3,
            doc="object frame (default: midpoint of the grasp points)"),
        Key("quaternion", "floats", [0.0, 0.0, 0.0, 1.0], "", -1.0, 1.0, length=4,
            doc="object orientation (x, y, z, w), unit"),
        Key("half_sizes", "floats", [0.05, 0.5, 0.02], "m", 0.0, 10.0, length=3,
            doc="drawing only"),
    ), doc="the carried object"),
    Section("goal", (
        Key("offset", "floats", [2.5, 0.0, 0.0], "m", -1000.0, 1000.0, length=3,
            doc="goal from the object's start position"),
        Key("position", "floats", None, "m", -1000.0, 1000.0, length=3,
            doc="or: the goal position, world"),
        Key("rotation", "floats", [0.0, 0.0, 0.0], "rad", -3.2, 3.2, length=3,
            doc="goal orientation: roll, pitch, yaw about the object's start axes"),
        Key("max_linear_speed", "float", 0.15, "m/s", 0.0, 0.8, lo_open=True, safety=True,
            doc="object speed limit"),
        Key("max_angular_speed", "float", 0.2, "rad/s", 0.0, 1.5, lo_open=True, safety=True,
            doc="object angular speed limit"),
        Key("gain_linear", "float", 0.8, "1/s", 0.0, 10.0, lo_open=True, safety=True,
            doc="desired velocity per position error"),
        Key("gain_angular", "float", 0.5, "1/s", 0.0, 10.0, lo_open=True, safety=True,
            doc="desired angular velocity per orientation error"),
        Key("position_tolerance_m", "float", 0.02, "m", 0.0, 1.0, lo_open=True,
            doc="goal reached within"),
        Key("orientation_tolerance_rad", "float", 0.05, "rad", 0.0, 1.0, lo_open=True,
            doc="goal reached within"),
    ), doc="the mission"),
    Section("obstacle", (
        Key("center", "floats", REQUIRED, "m", -100.0, 100.0, length=3,
            doc="centre on the floor, world"),
        Key("radius", "float", REQUIRED, "m", 0.001, 10.0, doc="hemisphere radius"),
    ), array=True, doc="hemispheres"),
    Section("noise", (
        Key("mocap_rate_hz", "float", 120.0, "Hz", 0.0, 1000.0, lo_open=True,
            doc="MoCap frame rate"),
        Key("mocap_latency_s", "float", 0.005, "s", 0.0, 1.0, doc="MoCap latency"),
        Key("mocap_position_m", "float", 0.0, "m", 0.0, 1.0, doc="position noise (std)"),
        Key("mocap_orientation_rad", "float", 0.0, "rad", 0.0, 1.0,
            doc="orientation noise (std)"),
        Key("mocap_dropout", "float", 0.0, "", 0.0, 1.0, doc="probability a frame is lost"),
        Key("can_drop", "float", 0.0, "", 0.0, 1.0, doc=_P),
        Key("can_delay", "float", 0.0, "", 0.0, 1.0, doc=_P),
        Key("can_duplicate", "float", 0.0, "", 0.0, 1.0, doc=_P),
        Key("can_corrupt", "float", 0.0, "", 0.0, 1.0, doc=_P),
    ), doc="sensor and bus imperfections"),
    Section("fault", (
        Key("kind", "choice", REQUIRED, choices=FAULT_KINDS, doc="what to inject"),
        Key("at_s", "float", REQUIRED, "s", 0.0, 3600.0, doc="simulated time"),
        Key("agent", "str", None, doc="the robot (kill_agent, restart_agent, nan_report)"),
    ), array=True, doc="faults to inject"),
)  # fmt: skip
"""Every section of a scenario file (docs/scenarios.md, docs/config-reference.md)."""


def check_scenario_keys(doc: Any, source: str) -> None:
    """Every per-key problem of a scenario document at once (ConfigProblems), or nothing."""
    problems = Problems(source)
    by_name = {sec.name: sec for sec in SECTIONS}
    parts = check_sections(doc, dict.fromkeys(by_name), problems)
    for name, value in parts.items():
        sec = by_name[name]
        if sec.array:
            sec.check_array(value, problems)
        else:
            sec.check(value, problems)
    problems.raise_if_any()


@dataclass(frozen=True)
class RobotSpec:
    """One robot: name (MoCap body name), agent id, start base pose (x [m], y [m],
    yaw [rad]) in the world, start arm angles [rad] (driver convention)."""

    name: str
    agent_id: int
    base_pose: tuple[float, float, float]
    arm: tuple[float, ...] = READY_ARM


@dataclass(frozen=True)
class ObstacleSpec:
    """A hemisphere on the floor: centre [m] (world, z = 0 for the floor) and radius [m]."""

    center: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class FaultSpec:
    """A fault to inject at ``at_s`` [s] of simulated time; ``agent`` names the robot
    for ``kill_agent``, ``restart_agent`` (killed, then started again with the same config:
    process modes; lockstep treats it as ``kill_agent``) and ``nan_report``."""

    kind: str
    at_s: float
    agent: str | None = None


@dataclass(frozen=True)
class NoiseSpec:
    """Sensor and bus imperfections.

    Attributes:
        mocap_rate_hz: MoCap frame rate [Hz]; mocap_latency_s: its latency [s].
        mocap_position_m / mocap_orientation_rad: Gaussian noise std.
        mocap_dropout: probability that a MoCap frame is lost.
        can_drop / can_delay / can_duplicate / can_corrupt: per-frame probabilities on
            every robot's CAN bus (youbot_hil.sim_backend.faults.FaultConfig).
    """

    mocap_rate_hz: float = 120.0
    mocap_latency_s: float = 0.005
    mocap_position_m: float = 0.0
    mocap_orientation_rad: float = 0.0
    mocap_dropout: float = 0.0
    can_drop: float = 0.0
    can_delay: float = 0.0
    can_duplicate: float = 0.0
    can_corrupt: float = 0.0


@dataclass(frozen=True)
class MissionSpec:
    """The object's goal and the desired-velocity law
    (youbot_hil.control.cooperation.mission.MissionConfig)."""

    goal_offset: tuple[float, float, float] | None = (2.5, 0.0, 0.0)
    goal_position: tuple[float, float, float] | None = None
    goal_rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """roll, pitch, yaw [rad] of the goal orientation about the object's start axes."""
    max_linear_speed: float = 0.15
    max_angular_speed: float = 0.2
    gain_linear: float = 0.8
    gain_angular: float = 0.5
    position_tolerance_m: float = 0.02
    orientation_tolerance_rad: float = 0.05


@dataclass(frozen=True)
class Scenario:
    """A whole demo scenario (see docs/scenarios.md)."""

    name: str
    duration_s: float
    settle_s: float
    arm_rate_hz: float
    base_rate_hz: float
    robots: tuple[RobotSpec, ...]
    obstacles: tuple[ObstacleSpec, ...]
    object_position: tuple[float, float, float] | None
    object_quaternion: tuple[float, float, float, float]
    object_half_sizes: tuple[float, float, float]
    mission: MissionSpec
    noise: NoiseSpec
    faults: tuple[FaultSpec, ...]
    avoiding_agent: str | None = None
    source: str = "<scenario>"
    object_shape: str = "box"
    object_radius: float = 0.03

    def robot(self, name: str) -> RobotSpec:
        """The robot called ``name``; ConfigError when there is none."""
        for r in self.robots:
            if r.name == name:
                return r
        raise ConfigError(f"{self.source}: no robot {name!r} ({[r.name for r in self.robots]})")


# --- parsing helpers ------------------------------------------------------------------------
def _table(doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: [{key}] must be a table")
    return value


def _keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown entries {unknown} (valid: {sorted(allowed)})")


def _num(value: Any, where: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ConfigError(f"{where}: {v} outside {lo}..{hi}")
    return v


def _vec(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise ConfigError(f"{where}: expected a list of {n} numbers, got {value!r}")
    return tuple(_num(v, f"{where}[{i}]") for i, v in enumerate(value))


def _vec3(value: Any, where: str) -> tuple[float, float, float]:
    v = _vec(value, 3, where)
    return (v[0], v[1], v[2])


def _robot(item: Any, index: int, where: str) -> RobotSpec:
    w = f"{where}: [[robot]] #{index + 1}"
    if not isinstance(item, dict):
        raise ConfigError(f"{w}: must be a table")
    _keys(item, {"name", "id", "base_pose", "arm"}, w)
    name = item.get("name")
    if not isinstance(name, str) or not name or "/" in name:
        raise ConfigError(f"{w}: name must be a non-empty string without '/'")
    agent_id = item.get("id", index + 1)
    if isinstance(agent_id, bool) or not isinstance(agent_id, int) or not 1 <= agent_id <= 65535:
        raise ConfigError(f"{w}: id must be an integer 1..65535, got {agent_id!r}")
    if "base_pose" not in item:
        raise ConfigError(f"{w}: base_pose = [x, y, yaw] is required")
    arm = _vec(item.get("arm", list(READY_ARM)), 5, f"{w}.arm")
    return RobotSpec(name, agent_id, _vec3(item["base_pose"], f"{w}.base_pose"), arm)


def _obstacle(item: Any, index: int, where: str) -> ObstacleSpec:
    w = f"{where}: [[obstacle]] #{index + 1}"
    if not isinstance(item, dict):
        raise ConfigError(f"{w}: must be a table")
    _keys(item, {"center", "radius"}, w)
    if "center" not in item or "radius" not in item:
        raise ConfigError(f"{w}: center and radius are required")
    return ObstacleSpec(_vec3(item["center"], f"{w}.center"), _num(item["radius"], w, 1e-3, 10))


def _fault(item: Any, index: int, where: str, robots: set[str]) -> FaultSpec:
    w = f"{where}: [[fault]] #{index + 1}"
    if not isinstance(item, dict):
        raise ConfigError(f"{w}: must be a table")
    _keys(item, {"kind", "at_s", "agent"}, w)
    kind = item.get("kind")
    if kind not in FAULT_KINDS:
        raise ConfigError(f"{w}: kind {kind!r}: one of {FAULT_KINDS}")
    agent = item.get("agent")
    if kind in ("kill_agent", "restart_agent", "nan_report") and agent not in robots:
        raise ConfigError(f"{w}: {kind} needs agent = one of {sorted(robots)}, got {agent!r}")
    return FaultSpec(kind, _num(item.get("at_s"), f"{w}.at_s", 0.0), agent)


def _noise(table: dict[str, Any], where: str) -> NoiseSpec:
    fields = NoiseSpec.__dataclass_fields__
    _keys(table, set(fields), f"{where}: [noise]")
    values: dict[str, float] = {}
    for key, value in table.items():
        probability = key.startswith("can_") or key == "mocap_dropout"
        hi = 1.0 if probability else 1000.0
        values[key] = _num(value, f"{where}: [noise].{key}", 0.0, hi)
    if values.get("mocap_rate_hz", 1.0) <= 0:
        raise ConfigError(f"{where}: [noise].mocap_rate_hz must be > 0")
    return NoiseSpec(**values)


def _mission(table: dict[str, Any], where: str) -> MissionSpec:
    w = f"{where}: [goal]"
    allowed = set(MissionSpec.__dataclass_fields__) - {"goal_offset", "goal_position",
                                                       "goal_rotation"}  # fmt: skip
    _keys(table, allowed | {"offset", "position", "rotation"}, w)
    if "offset" in table and "position" in table:
        raise ConfigError(f"{w}: give offset or position, not both")
    values: dict[str, Any] = {k: _num(table[k], f"{w}.{k}", 1e-6) for k in allowed if k in table}
    if "position" in table:
        values["goal_position"] = _vec3(table["position"], f"{w}.position")
        values["goal_offset"] = None
    elif "offset" in table:
        values["goal_offset"] = _vec3(table["offset"], f"{w}.offset")
    if "rotation" in table:
        values["goal_rotation"] = _vec3(table["rotation"], f"{w}.rotation")
    return MissionSpec(**values)


def parse_scenario(doc: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Build and check a scenario from a parsed TOML document (every per-key problem is
    listed at once; then the checks across keys)."""
    check_scenario_keys(doc, source)
    sections = {"scenario", "rates", "robot", "object", "goal", "obstacle", "noise", "fault"}
    _keys(doc, sections, source)
    head = _table(doc, "scenario", source)
    _keys(head, {"name", "duration_s", "settle_s", "avoiding_agent"}, f"{source}: [scenario]")
    rates = _table(doc, "rates", source)
    _keys(rates, {"arm_hz", "base_hz"}, f"{source}: [rates]")
    robots_raw = doc.get("robot", [])
    if not isinstance(robots_raw, list) or len(robots_raw) < 2:
        raise ConfigError(f"{source}: at least two [[robot]] tables are needed")
    robots = tuple(_robot(r, i, source) for i, r in enumerate(robots_raw))
    names = [r.name for r in robots]
    ids = [r.agent_id for r in robots]
    if len(set(names)) != len(names) or len(set(ids)) != len(ids):
        raise ConfigError(f"{source}: robot names {names} and ids {ids} must be unique")
    obj = _table(doc, "object", source)
    _keys(obj, {"position", "quaternion", "half_sizes", "shape", "radius"}, f"{source}: [object]")
    shape = obj.get("shape", "box")
    if shape not in OBJECT_SHAPES:
        raise ConfigError(f"{source}: [object].shape {shape!r}: one of {OBJECT_SHAPES}")
    obstacles_raw = doc.get("obstacle", [])
    faults_raw = doc.get("fault", [])
    if not isinstance(obstacles_raw, list) or not isinstance(faults_raw, list):
        raise ConfigError(f"{source}: [[obstacle]] and [[fault]] must be arrays of tables")
    arm_hz = _num(rates.get("arm_hz", 250.0), f"{source}: [rates].arm_hz", 1.0, 2000.0)
    base_hz = _num(rates.get("base_hz", 50.0), f"{source}: [rates].base_hz", 1.0, 1000.0)
    ratio = arm_hz / base_hz
    if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(f"{source}: [rates] arm_hz must be an integer multiple of base_hz")
    avoiding = head.get("avoiding_agent")
    if avoiding is not None and avoiding not in names:
        raise ConfigError(f"{source}: [scenario].avoiding_agent {avoiding!r} not in {names}")
    quat = _vec(obj.get("quaternion", [0.0, 0.0, 0.0, 1.0]), 4, f"{source}: [object].quaternion")
    if not math.isclose(math.sqrt(sum(c * c for c in quat)), 1.0, abs_tol=1e-3):
        raise ConfigError(f"{source}: [object].quaternion must be a unit (x, y, z, w)")
    position = obj.get("position")
    return Scenario(
        name=str(head.get("name", Path(source).stem)),
        duration_s=_num(head.get("duration_s", 40.0), f"{source}: duration_s", 0.1, 3600.0),
        settle_s=_num(head.get("settle_s", 0.5), f"{source}: settle_s", 0.0, 60.0),
        arm_rate_hz=arm_hz,
        base_rate_hz=base_hz,
        robots=robots,
        obstacles=tuple(_obstacle(o, i, source) for i, o in enumerate(obstacles_raw)),
        object_position=None if position is None else _vec3(position, f"{source}: [object]"),
        object_quaternion=(quat[0], quat[1], quat[2], quat[3]),
        object_half_sizes=_vec3(
            obj.get("half_sizes", [0.05, 0.5, 0.02]), f"{source}: [object].half_sizes"
        ),
        mission=_mission(_table(doc, "goal", source), source),
        noise=_noise(_table(doc, "noise", source), source),
        faults=tuple(_fault(f, i, source, set(names)) for i, f in enumerate(faults_raw)),
        avoiding_agent=avoiding,
        source=source,
        object_shape=str(shape),
        object_radius=_num(obj.get("radius", 0.03), f"{source}: [object].radius", 1e-3, 1.0),
    )


def default_scenario_path() -> Path:
    """The packaged default scenario."""
    return Path(str(resources.files("youbot_hil.tools").joinpath("scenarios/default.toml")))


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read a scenario file (default: the packaged one); ConfigError naming the problem."""
    p = Path(path) if path is not None else default_scenario_path()
    return parse_scenario(read_toml(p, "scenario"), str(p))


MAX_AGENTS = 16
"""The largest cooperative group a scenario or ``demo --agents`` may hold."""


def with_agents(scenario: Scenario, n: int) -> Scenario:
    """The scenario with its first ``n`` robots, or with robots added side by side
    (``AGENT_SPACING_M`` apart, continuing the line of the last two) up to ``n``; the
    carried box is then lengthened to reach the added grasps (:func:`_lengthened`)."""
    if not 2 <= n <= MAX_AGENTS:
        raise ConfigError(f"a cooperative group has 2 to {MAX_AGENTS} agents, got {n}")
    robots = list(scenario.robots[:n])
    while len(robots) < n:
        last, prev = robots[-1], robots[-2]
        dx = last.base_pose[0] - prev.base_pose[0]
        dy = last.base_pose[1] - prev.base_pose[1]
        norm = math.hypot(dx, dy) or 1.0
        step = (AGENT_SPACING_M * dx / norm, AGENT_SPACING_M * dy / norm)
        pose = (last.base_pose[0] + step[0], last.base_pose[1] + step[1], last.base_pose[2])
        next_id = max(r.agent_id for r in robots) + 1
        robots.append(RobotSpec(_next_name(robots), next_id, pose, last.arm))
    added = replace(scenario, robots=tuple(robots))
    if len(robots) > len(scenario.robots):
        added = replace(added, object_half_sizes=_lengthened(scenario, robots))
    return added


def _lengthened(scenario: Scenario, robots: list[RobotSpec]) -> tuple[float, float, float]:
    """The object box's half sizes [m] grown along its axis closest to the robots' line, so
    that it overhangs the outermost of ``robots`` by as much as it overhung the scenario's
    own. Unchanged when the object has an explicit position (its frame does not follow the
    grasps then) or when no box axis lies within about 25 degrees of the line."""
    half = scenario.object_half_sizes
    if scenario.object_position is not None:
        return half
    x, y, z, w = scenario.object_quaternion
    axes = (  # the box axes in world coordinates (columns of the rotation), x y only
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + z * w)),
        (2.0 * (x * y - z * w), 1.0 - 2.0 * (x * x + z * z)),
        (2.0 * (x * z + y * w), 2.0 * (y * z - x * w)),
    )
    first, last = robots[0].base_pose, robots[-1].base_pose
    dx, dy = last[0] - first[0], last[1] - first[1]
    norm = math.hypot(dx, dy)
    if norm == 0.0:
        return half
    align = [abs(a[0] * dx + a[1] * dy) / norm for a in axes]
    k = max(range(3), key=lambda i: align[i])
    if align[k] < 0.9:
        return half

    def span(rs: tuple[RobotSpec, ...] | list[RobotSpec]) -> float:
        proj = [r.base_pose[0] * axes[k][0] + r.base_pose[1] * axes[k][1] for r in rs]
        return max(proj) - min(proj)

    overhang = max(0.0, half[k] - 0.5 * span(scenario.robots))
    out = list(half)
    out[k] = max(half[k], 0.5 * span(robots) + overhang)
    return (out[0], out[1], out[2])


def _next_name(robots: list[RobotSpec]) -> str:
    taken = {r.name for r in robots}
    for code in range(ord("a"), ord("z") + 1):
        if chr(code) not in taken:
            return chr(code)
    return f"r{len(robots) + 1}"
