"""The producer API every sink shares, its counters, and the do-nothing sink.

Producer calls only build a small immutable record (``records.py``) and hand it to
``_put``; they never validate per-sample data (a bad sample is counted as an error by the
consumer, it never raises into a control tick). Static scene calls (obstacles, goal) do
validate and raise ConfigError, as they run at start-up.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from youbot_hil.common.errors import ConfigError
from youbot_hil.tools.telemetry import paths
from youbot_hil.tools.telemetry.records import (
    Goal,
    ObjectPose,
    Obstacle,
    ObstacleSet,
    Record,
    RobotState,
    ScalarRows,
    TextEvent,
    VectorRow,
)

Vec = Sequence[float] | NDArray[np.floating[Any]]
"""A vector argument: a sequence of floats or a 1-D numpy array."""

LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
DEFAULT_OBJECT_HALF_SIZES = (0.25, 0.04, 0.04)  # [m]


@dataclass(frozen=True)
class TelemetryStats:
    """Counters of one sink.

    Attributes:
        logged: records accepted into the queue.
        dropped: records refused (queue full, or sink closed).
        written: records the consumer has processed without error.
        errors: records (or output operations) that failed in the consumer.
        decimated: robot samples skipped on purpose (closer than ``robot_period``).
        queued: records waiting in the queue now.
        last_error: text of the last consumer error, or None.
    """

    logged: int = 0
    dropped: int = 0
    written: int = 0
    errors: int = 0
    decimated: int = 0
    queued: int = 0
    last_error: str | None = None


class TelemetrySink(Protocol):
    """What the control loops call; :class:`Telemetry` and :class:`NullTelemetry` fit it."""

    @property
    def stats(self) -> TelemetryStats: ...
    def scalars(self, t: float, values: Mapping[str, float]) -> bool: ...
    def vector(
        self, t: float, path: str, values: Vec, labels: Sequence[str] | None = None
    ) -> bool: ...
    def robot(
        self,
        t: float,
        agent: str,
        base_pose: Vec,
        q_arm: Vec,
        gripper_spacing: float = 0.0,
    ) -> bool: ...
    def object_pose(
        self,
        t: float,
        position: Vec,
        quaternion_xyzw: Vec,
        half_sizes: Vec = DEFAULT_OBJECT_HALF_SIZES,
    ) -> bool: ...
    def obstacles(self, obstacles: Sequence[Obstacle]) -> bool: ...
    def goal(self, position: Vec, t: float | None = None) -> bool: ...
    def text_event(self, t: float, level: str, message: str) -> bool: ...
    def desired_velocity(self, t: float, xdot: Vec) -> bool: ...
    def cooperative_velocity(self, t: float, xdot: Vec) -> bool: ...
    def noncooperative_velocity(self, t: float, agent: str, xdot: Vec) -> bool: ...
    def avoidance(
        self,
        t: float,
        agent: str,
        activation: float | Vec,
        reference_rate: float | Vec,
    ) -> bool: ...
    def weights(self, t: float, mu: Mapping[str, float]) -> bool: ...
    def projection(self, t: float, share: float, ranks: Mapping[str, float]) -> bool: ...
    def loop_timing(self, t: float, loop: str, step_time: float, deadline_misses: int) -> bool: ...
    def flush(self, timeout: float | None = 10.0) -> bool: ...
    def close(self) -> None: ...


def _values(values: float | Vec) -> tuple[float, ...]:
    if isinstance(values, np.ndarray):
        return tuple(values.ravel().tolist())
    if isinstance(values, (int, float)):
        return (float(values),)
    return tuple(values)


class _Api:
    """The producer API, built on ``_put``; subclasses decide what ``_put`` does."""

    _enabled = True

    def _put(self, item: Record) -> bool:
        raise NotImplementedError

    def _robot_due(self, agent: str, t: float) -> bool:
        return True

    # --- generic ---------------------------------------------------------------------------
    def scalars(self, t: float, values: Mapping[str, float]) -> bool:
        """Log scalars at time ``t`` [s]: {entity path: value in the series' unit}.

        Each path is one series (e.g. ``ts/misc/battery_v``). Returns False if dropped.
        """
        if not self._enabled:
            return False
        return self._put(ScalarRows(t, tuple(values.items())))

    def vector(self, t: float, path: str, values: Vec, labels: Sequence[str] | None = None) -> bool:
        """Log a vector at time ``t`` [s] as ``len(values)`` series of one entity ``path``,
        named by ``labels`` (default ``0, 1, ...``). Returns False if dropped."""
        if not self._enabled:
            return False
        names = tuple(labels) if labels is not None else None
        return self._put(VectorRow(t, path, _values(values), names))

    def robot(
        self,
        t: float,
        agent: str,
        base_pose: Vec,
        q_arm: Vec,
        gripper_spacing: float = 0.0,
    ) -> bool:
        """Draw robot ``agent`` at time ``t`` [s]: base pose (x [m], y [m], yaw [rad]) in the
        world, the 5 arm angles [rad] (youbot_hil.control.model.youbot convention), finger spacing
        [m].

        Samples closer than the sink's ``robot_period`` to the last drawn one are skipped
        (counted as ``decimated``). Returns False if skipped or dropped."""
        if not self._enabled or not self._robot_due(agent, t):
            return False
        pose = _values(base_pose)
        state = RobotState(t, agent, pose, _values(q_arm), gripper_spacing)
        return self._put(state)

    def object_pose(
        self,
        t: float,
        position: Vec,
        quaternion_xyzw: Vec,
        half_sizes: Vec = DEFAULT_OBJECT_HALF_SIZES,
    ) -> bool:
        """Draw the carried object at time ``t`` [s]: centre [m], unit quaternion (x, y, z, w),
        box half extents [m]. Returns False if dropped."""
        if not self._enabled:
            return False
        p, q, h = _values(position), _values(quaternion_xyzw), _values(half_sizes)
        return self._put(ObjectPose(t, p, q, h))

    def obstacles(self, obstacles: Sequence[Obstacle]) -> bool:
        """Draw the obstacles once (static). Raises ConfigError on a bad radius or centre."""
        checked = []
        for ob in obstacles:
            center = tuple(float(c) for c in ob.center)
            if len(center) != 3 or not all(np.isfinite(center)) or not ob.radius > 0:
                raise ConfigError(f"telemetry obstacle needs a 3-D centre and radius > 0: {ob}")
            checked.append(Obstacle(center, float(ob.radius), bool(ob.hemisphere)))
        if not self._enabled:
            return False
        return self._put(ObstacleSet(tuple(checked)))

    def goal(self, position: Vec, t: float | None = None) -> bool:
        """Draw the object's goal [m]; static unless a time ``t`` [s] is given."""
        p = tuple(float(c) for c in position)
        if len(p) != 3 or not all(np.isfinite(p)):
            raise ConfigError(f"telemetry goal needs 3 finite coordinates [m]: {position}")
        if not self._enabled:
            return False
        return self._put(Goal(p, t))

    def text_event(self, t: float, level: str, message: str) -> bool:
        """Log a fault, record or mode change at time ``t`` [s]; level one of LEVELS."""
        if not self._enabled:
            return False
        return self._put(TextEvent(t, level, message))

    # --- the seed's Fig. 7 ---------------------------------------------------------------------
    def desired_velocity(self, t: float, xdot: Vec) -> bool:
        """Fig. 7a: desired object velocity (6) [m/s, rad/s] from the mission manager."""
        return self.vector(t, paths.DESIRED_VELOCITY, xdot, paths.TWIST_LABELS)

    def cooperative_velocity(self, t: float, xdot: Vec) -> bool:
        """Fig. 7b: feasible cooperative velocity x_tilde (6) [m/s, rad/s] (coordinator)."""
        return self.vector(t, paths.COOPERATIVE_VELOCITY, xdot, paths.TWIST_LABELS)

    def noncooperative_velocity(self, t: float, agent: str, xdot: Vec) -> bool:
        """Fig. 7c/7d: agent's non-cooperative tool velocity x_dot_t,i (6) [m/s, rad/s]."""
        return self.vector(t, paths.noncoop_path(agent), xdot, paths.TWIST_LABELS)

    def avoidance(
        self,
        t: float,
        agent: str,
        activation: float | Vec,
        reference_rate: float | Vec,
    ) -> bool:
        """Fig. 7e/7f: the agent's obstacle-avoidance activation [0..1] and reference rate
        [m/s] (one value, or one per avoidance row)."""
        if not self._enabled:
            return False
        act, ref = _values(activation), _values(reference_rate)
        a = self.vector(t, paths.activation_path(agent), act, _row_labels(act))
        r = self.vector(t, paths.reference_rate_path(agent), ref, _row_labels(ref))
        return a and r

    def weights(self, t: float, mu: Mapping[str, float]) -> bool:
        """Coordinator weights: logs mu_i / sum(mu) per agent (pass the raw mu_i of eq. 12),
        one series per agent, in sorted agent order."""
        if not self._enabled:
            return False
        names = sorted(mu)
        total = float(sum(mu.values()))
        scale = 1.0 / total if total > 0 else float("nan")
        return self.vector(t, paths.WEIGHTS, [mu[n] * scale for n in names], names)

    def projection(self, t: float, share: float, ranks: Mapping[str, float]) -> bool:
        """The coordinator's feasible-space projection at time ``t`` [s]: the share of x_hat
        it removed [-] and each agent's trace H_i (admissible tool directions, 6 = all)."""
        if not self._enabled:
            return False
        names = sorted(ranks)
        removed = self.vector(t, paths.PROJECTED, [float(share)], ["removed"])
        return removed and self.vector(t, paths.ADMISSIBLE, [ranks[n] for n in names], names)

    def loop_timing(self, t: float, loop: str, step_time: float, deadline_misses: int) -> bool:
        """Loop timing at time ``t`` [s]: one step's duration [s], cumulative misses."""
        if not self._enabled:
            return False
        rows = ((paths.step_time_path(loop), step_time), (paths.misses_path(loop), deadline_misses))
        return self._put(ScalarRows(t, rows))


def _row_labels(values: tuple[float, ...]) -> tuple[str, ...] | None:
    return None if len(values) == 1 else tuple(f"row{i}" for i in range(len(values)))


class NullTelemetry(_Api):
    """The same API, doing nothing: for runs without telemetry."""

    _enabled = False

    def _put(self, item: Record) -> bool:
        return False

    @property
    def stats(self) -> TelemetryStats:
        """All zero."""
        return TelemetryStats()

    def flush(self, timeout: float | None = 10.0) -> bool:
        """Nothing to flush: True."""
        return True

    def close(self) -> None:
        """Nothing to close."""

    def __enter__(self) -> NullTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
