"""Entity paths of the telemetry and the panels (Fig. 7 of the seed) that show them.

One place for every path: the sink logs under them, the blueprint and the PNG plot group
them into panels. The table of paths is in the package docstring (``youbot_hil.tools.telemetry``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from youbot_hil.common.errors import ConfigError

TIMELINE = "sim_time"
TWIST_LABELS: tuple[str, ...] = ("vx", "vy", "vz", "wx", "wy", "wz")

WORLD = "world"
OBJECT = "world/object"
OBSTACLES = "world/obstacles"
GOAL = "world/goal"
ROBOTS = "world/robots"
EVENTS = "events"

TS = "ts"
DESIRED_VELOCITY = "ts/object/desired_velocity"
COOPERATIVE_VELOCITY = "ts/object/cooperative_velocity"
NONCOOP_VELOCITY = "ts/noncoop_velocity"
AVOID_ACTIVATION = "ts/avoidance/activation"
AVOID_REFERENCE_RATE = "ts/avoidance/reference_rate"
WEIGHTS = "ts/coordinator/weights"
PROJECTED = "ts/coordinator/projected_share"
ADMISSIBLE = "ts/coordinator/admissible_rank"
STEP_TIME = "ts/timing/step_time"
DEADLINE_MISSES = "ts/timing/deadline_misses"


def check_name(name: str, what: str = "name") -> str:
    """Validate one entity path part (an agent or loop name): non-empty, no '/' or spaces."""
    if not name or any(c in name for c in "/ \\\t\n*"):
        raise ConfigError(
            f"telemetry {what} {name!r} must be non-empty, without '/', '*' or spaces"
        )
    return name


def check_path(path: str) -> str:
    """Validate a relative entity path such as ``ts/misc/x`` (parts as :func:`check_name`)."""
    for part in path.split("/"):
        check_name(part, "path part")
    return path


@lru_cache(maxsize=1024)
def robot_path(agent: str, part: str) -> str:
    """``world/robots/{agent}/{part}``; parts: base, links, joints, gripper."""
    return f"{ROBOTS}/{check_name(agent, 'agent')}/{part}"


@lru_cache(maxsize=1024)
def noncoop_path(agent: str) -> str:
    """Non-cooperative tool velocity of one agent (Fig. 7c/7d)."""
    return f"{NONCOOP_VELOCITY}/{check_name(agent, 'agent')}"


@lru_cache(maxsize=1024)
def activation_path(agent: str) -> str:
    """Avoidance-task activation of one agent (Fig. 7e)."""
    return f"{AVOID_ACTIVATION}/{check_name(agent, 'agent')}"


@lru_cache(maxsize=1024)
def reference_rate_path(agent: str) -> str:
    """Avoidance-task reference rate of one agent (Fig. 7f)."""
    return f"{AVOID_REFERENCE_RATE}/{check_name(agent, 'agent')}"


@lru_cache(maxsize=1024)
def step_time_path(loop: str) -> str:
    """Step time [s] of one control loop (e.g. ``a_arm``)."""
    return f"{STEP_TIME}/{check_name(loop, 'loop')}"


@lru_cache(maxsize=1024)
def misses_path(loop: str) -> str:
    """Cumulative deadline misses of one control loop."""
    return f"{DEADLINE_MISSES}/{check_name(loop, 'loop')}"


@dataclass(frozen=True)
class Panel:
    """One time-series panel: the series under ``prefix`` (the path itself or below it).

    Attributes:
        prefix: entity path; the panel shows this entity and every entity under it.
        title: panel title.
        unit: y-axis label with units.
    """

    prefix: str
    title: str
    unit: str

    def matches(self, path: str) -> bool:
        """True if ``path`` belongs to this panel."""
        return path == self.prefix or path.startswith(self.prefix + "/")


def panels(agents: tuple[str, ...]) -> list[Panel]:
    """The Fig. 7 panels (plus coordinator weights and loop timing), in display order."""
    out = [
        Panel(DESIRED_VELOCITY, "(a) desired object velocity", "[m/s], [rad/s]"),
        Panel(COOPERATIVE_VELOCITY, "(b) cooperative velocity x~", "[m/s], [rad/s]"),
    ]
    for i, agent in enumerate(agents):
        letter = f"({'cd'[i]}) " if i < 2 else ""
        title = f"{letter}non-cooperative velocity x_t,{agent}"
        out.append(Panel(noncoop_path(agent), title, "[m/s], [rad/s]"))
    out += [
        Panel(AVOID_ACTIVATION, "(e) avoidance activation", "[-]"),
        Panel(AVOID_REFERENCE_RATE, "(f) avoidance reference rate", "[m/s]"),
        Panel(WEIGHTS, "coordinator weights mu_i / sum mu", "[-]"),
        Panel(PROJECTED, "share of x^ removed by the projection (eqs. 10-11)", "[-]"),
        Panel(ADMISSIBLE, "admissible tool directions trace H_i", "[-]"),
        Panel(STEP_TIME, "loop step time", "[s]"),
        Panel(DEADLINE_MISSES, "deadline misses", "[count]"),
    ]
    return out
