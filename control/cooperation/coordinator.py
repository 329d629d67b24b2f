"""The coordinator service: the group's mission manager and the cooperative policy per tick.

Every base tick (default 50 Hz) :meth:`Coordinator.step`:

1. drains the transport and verifies each packet (youbot_hil.control.link.session: the agent's own
   pair key, freshness proven by the echo of one of our recent packets, counters; drops are
   counted);
2. watches every agent: lost (no accepted packet within ``report_timeout``, on the
   coordinator's own clock: receive times, never the agents' clocks), stale report (during
   transport, the newest report received earlier than that), an agent reporting
   FAULT or STOPPED, an authenticated packet with NaN/invalid content, object
   pose estimates that disagree. Any of these latches a coordinated stop: a FaultRecord
   (time, agent, code, reason) and, from this very tick on, a stop command to every agent;
3. runs the mission: IDLE until every agent reports READY/ACTIVE, then TRANSPORT with
   x_dot_d from the object pose error (mission.py) and x_tilde from eqs. 9-12
   (coordination.py), then STOP at the goal (``finished``, not a fault);
4. sends the :class:`~youbot_hil.control.link.wire.CoordinatorCommand` to every agent, sealed per
   agent under that agent's pair key.

The object pose is the agents' own estimate, carried in each AgentReport (position and
quaternion in the world frame); the coordinator fuses them (mean) and checks they agree.
Where the object carries its own MoCap rigid body (``[group] object_rigid_body_id`` and a
``[mocap]`` table in the coordinator's file), the caller feeds its pose
(:meth:`Coordinator.take_object_pose`) and each agent's estimate is also checked against it
(OBJECT_DISAGREEMENT; docs/mocap-trust.md): the pairwise check cannot see both robots wrong
the same way, this one can.

The same class runs in lockstep (a VirtualClock and a LoopbackNetwork, the caller calling
``step()`` once per base tick after the agents' reports were sent) and as its own process
(``run()`` on the wall clock with absolute deadlines over a UdpTransport).
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.cooperation.coordination import (
    MU_0,
    PROJECTION_THRESHOLD,
    cooperative_velocity,
)
from youbot_hil.control.cooperation.mission import (
    MissionConfig,
    desired_velocity,
    goal_reached,
    mean_pose,
    pose_disagreement,
    pose_error,
)
from youbot_hil.control.link.keys import NodeKeys, Role
from youbot_hil.control.link.session import DEFAULT_FRESHNESS_S, Session
from youbot_hil.control.link.udp import Address, Transport
from youbot_hil.control.link.wire import (
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    DropReason,
    Packet,
    PacketError,
    Register,
    WireStats,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
ZERO6 = (0.0,) * 6


class FaultCode(enum.IntEnum):
    """Why the group stopped (sent as ``stop_code``)."""

    NONE = 0
    LOST_AGENT = 1
    STALE_REPORT = 2
    AGENT_FAULT = 3
    INVALID_REPORT = 4
    POSE_DISAGREEMENT = 5
    SOLVER = 6
    OPERATOR = 7
    GOAL_REACHED = 8  # not a fault: the normal end of the mission
    OBJECT_DISAGREEMENT = 9  # an agent's object estimate is far from the object's MoCap pose
    BLOCKED = 10  # no progress toward the goal for blocked_after_s: something is in the way


@dataclass(frozen=True)
class FaultRecord:
    """One reason for the coordinated stop.

    Attributes:
        time_s: coordinator time [s]; tick: coordinator tick; agent_id: the agent, or None.
    """

    time_s: float
    tick: int
    agent_id: int | None
    code: FaultCode
    reason: str


#: The grasp tolerance: the largest change of the two tool frames' relative pose the grasp
#: absorbs, position [m] and rotation [rad] (the seed run holds its grasp error to it:
#: tests/test_demo.py). The coordinator's cross-check refuses estimates further apart.
GRASP_TOLERANCE_M = 0.03
GRASP_TOLERANCE_RAD = 0.05
PAIR_WINDOW_TICKS = 1.5
"""The cross-check compares only estimates received within this many base periods of each
other (the same tick, with jitter): at the transport's top speed a 30 ms difference in age
moves the object by a few millimetres, well inside the tolerance."""


@dataclass(frozen=True)
class AgentEndpoint:
    """An agent of the group: its id (its packets' sender id) and, optionally, its address.

    Without an address the coordinator answers to where its authenticated packets come from.
    """

    agent_id: int
    address: Address | None = None


@dataclass(frozen=True)
class CoordinatorConfig:
    """Everything the coordinator needs besides keys, transport and clock.

    Attributes:
        agents: the group, at least two.
        mission: the object goal and the desired-velocity law.
        coordinator_id: sender id of the coordinator's packets (its key file's id).
        key_id: the key id to sign with (None: each agent pair's first key).
        base_rate_hz: tick rate [Hz].
        report_timeout_ticks: an agent is lost when silent for more than this many ticks.
        freshness_window_s: largest accepted age of an agent's packet, on our clock [s].
        max_pose_spread_m / max_pose_spread_rad: largest disagreement between any two
            agents' object pose estimates, position [m] / rotation angle [rad]. Defaults:
            the grasp tolerance (GRASP_TOLERANCE_M / _RAD, docs/mocap-trust.md): two estimates
            of one rigid object further apart than the grasp absorbs mean one robot drives
            its gripper that far away from the object.
        mu_0: floor of the cooperation weights (eq. 12).
        projection_threshold: s_th of the feasible-space projector (eqs. 10-11,
            ``coordination`` module docstring): a direction in which the agents' admissible
            spaces H_i differ by a singular value >= s_th is removed exactly, a smaller
            difference removes it in part, continuously.
        auto_start: begin TRANSPORT as soon as every agent reports READY.
        stop_repeats: stop commands sent before ``run`` returns (lost packets).
        max_object_error_m / max_object_error_rad: with the object's own MoCap pose
            (:meth:`Coordinator.take_object_pose`), the largest distance [m] / rotation
            angle [rad] between it and any agent's object estimate received within
            PAIR_WINDOW_TICKS of it. Defaults: the grasp tolerance: an estimate further from
            the object than the grasp absorbs means that robot's gripper is not where the
            object is (a slipped grasp, a wrong tool_offset, a base pose gone wrong).
        blocked_after_s: stop the group (BLOCKED) when the object has made no progress
            toward the goal for this long in TRANSPORT [s] (0: never): an obstacle the group
            cannot pass (the avoidance holds the object in front of it) ends the mission with
            its reason instead of pushing forever. Progress is a new best distance to the
            goal by ``blocked_progress_m`` (or a tenth of the best, nearer the goal), or a
            new best orientation error by ``blocked_progress_rad`` (or a tenth).
        blocked_progress_m / blocked_progress_rad: see ``blocked_after_s`` [m] / [rad].
        desired_acceleration: rate limit of the desired velocity x_dot_d: linear [m/s^2],
            angular [rad/s^2] (norms). The mission law starts at full speed; the bases
            cannot (their wheels slew at 1 m/s^2), so for the first ticks the arms alone
            would have to make up the difference, and a 5-DOF arm cannot in every direction.
        linger_after_stop_s: after a stop latches, ``run`` keeps ticking this long [s] on
            the coordinator's clock (at least ``stop_repeats`` ticks), sending the stop and
            answering the agents (a restarted agent's handshake; its session is recorded),
            until it ends or ``should_stop()``; 0: return after ``stop_repeats`` ticks.
    """

    agents: tuple[AgentEndpoint, ...]
    mission: MissionConfig
    coordinator_id: int = 0
    key_id: int | None = None
    base_rate_hz: float = 50.0
    report_timeout_ticks: float = 1.5
    freshness_window_s: float = DEFAULT_FRESHNESS_S
    max_pose_spread_m: float = GRASP_TOLERANCE_M
    max_pose_spread_rad: float = GRASP_TOLERANCE_RAD
    max_object_error_m: float = GRASP_TOLERANCE_M
    max_object_error_rad: float = GRASP_TOLERANCE_RAD
    mu_0: float = MU_0
    projection_threshold: float = PROJECTION_THRESHOLD
    auto_start: bool = True
    stop_repeats: int = 5
    blocked_after_s: float = 5.0
    blocked_progress_m: float = 0.02
    blocked_progress_rad: float = 0.05
    desired_acceleration: tuple[float, float] = (0.3, 0.6)
    linger_after_stop_s: float = 0.0

    def __post_init__(self) -> None:
        ids = [a.agent_id for a in self.agents]
        if len(ids) < 2:
            raise ConfigError(f"a cooperative group needs at least 2 agents, got {len(ids)}")
        if len(set(ids)) != len(ids) or self.coordinator_id in ids:
            raise ConfigError(f"agent ids {ids} must be unique and differ from the coordinator's")
        if not 0 < self.base_rate_hz <= 1000:
            raise ConfigError(f"base_rate_hz {self.base_rate_hz} must be in (0, 1000]")
        if not self.report_timeout_ticks >= 1.0:
            raise ConfigError("report_timeout_ticks must be >= 1 (one tick of slack)")
        if not 0 < self.freshness_window_s <= 10:
            raise ConfigError(f"freshness_window_s {self.freshness_window_s} must be in (0, 10]")
        spreads = (self.max_pose_spread_m, self.max_pose_spread_rad, self.max_object_error_m,
                   self.max_object_error_rad)  # fmt: skip
        if not 0.0 < self.projection_threshold <= 1.0:
            raise ConfigError(f"projection_threshold {self.projection_threshold} must be in (0, 1]")
        if not (min(spreads) > 0 and self.mu_0 > 0 and self.stop_repeats >= 1):
            raise ConfigError(
                "max_pose_spread_m/_rad, max_object_error_m/_rad and mu_0 must be > 0, "
                "stop_repeats >= 1"
            )
        if not (0.0 <= self.blocked_after_s <= 600.0 and self.blocked_progress_m > 0
                and self.blocked_progress_rad > 0):  # fmt: skip
            raise ConfigError(
                f"blocked_after_s {self.blocked_after_s} must be in [0, 600] s and "
                "blocked_progress_m/_rad > 0"
            )
        acc = tuple(float(a) for a in self.desired_acceleration)
        object.__setattr__(self, "desired_acceleration", acc)  # a TOML list -> tuple
        if len(acc) != 2 or not all(np.isfinite(a) and a > 0 for a in acc):
            raise ConfigError(f"desired_acceleration {acc} needs two values > 0 (m/s^2, rad/s^2)")
        if not 0.0 <= self.linger_after_stop_s <= 86_400.0:
            raise ConfigError(
                f"linger_after_stop_s {self.linger_after_stop_s} must be in [0, 86400] s"
            )

    @property
    def period_s(self) -> float:
        """Base tick period [s]."""
        return 1.0 / self.base_rate_hz

    @property
    def report_timeout_s(self) -> float:
        """Silence after which an agent is lost [s]."""
        return self.report_timeout_ticks * self.period_s


@dataclass
class AgentState:
    """What the coordinator knows about one agent."""

    agent_id: int
    address: Address | None
    name: str = ""
    last_heard_s: float | None = None  # our clock when its last packet was accepted [s]
    report: AgentReport | None = None
    report_stamp_s: float = -np.inf  # the same for its newest report [s]


@dataclass(frozen=True)
class SessionTicks:
    """One session of an agent as the coordinator took it (its own clock and ticks).

    Attributes:
        agent_id: the agent; session: its session id.
        first_packet_s / first_packet_tick: arrival of its first authentic packet [s].
        accepted_s / accepted_tick: its acceptance (the handshake done) [s]; None: not yet.
        first_counter / accepted_counter: the session counters of those two packets.
    """

    agent_id: int
    session: int
    first_packet_s: float
    first_packet_tick: int
    accepted_s: float | None
    accepted_tick: int | None
    first_counter: int = 0
    accepted_counter: int | None = None


@dataclass(frozen=True)
class TickRecord:
    """Telemetry of one tick (the seed's Fig. 7: x_dot_d, x_tilde, each x_dot_t,i, mu_i)."""

    tick: int
    time_s: float
    action: Action
    desired: FloatArray
    cooperative: FloatArray
    tool_velocities: Mapping[int, FloatArray]
    weights: Mapping[int, float]
    object_position: FloatArray | None
    goal_distance_m: float | None
    projected: float = 0.0
    """||x_hat - x_tilde|| / ||x_hat|| of this tick: what eqs. 10-11 removed (0: nothing)."""
    admissible_ranks: Mapping[int, float] = field(default_factory=dict)
    """trace(H_i) per agent id this tick: 6 when the agent can produce every tool direction."""


@dataclass
class ObjectCheck:
    """The cross-check of the agents' object estimates against the object's MoCap pose.

    Attributes:
        poses: object poses taken (:meth:`Coordinator.take_object_pose`).
        checks: estimate comparisons made (one per agent report compared).
        max_error_m / max_error_rad: the largest distance [m] / angle [rad] seen.
        skipped_ticks: TRANSPORT ticks without an object pose fresh enough to compare.
    """

    poses: int = 0
    checks: int = 0
    max_error_m: float = 0.0
    max_error_rad: float = 0.0
    skipped_ticks: int = 0

    def as_dict(self) -> dict[str, float | int]:
        """JSON-ready."""
        return {"poses": self.poses, "checks": self.checks, "max_error_m": self.max_error_m,
                "max_error_rad": self.max_error_rad,
                "skipped_ticks": self.skipped_ticks}  # fmt: skip


@dataclass
class Coordinator:
    """The group's coordinator. See the module docstring for one tick.

    Args:
        config: the group and mission.
        keys: the coordinator's key file (one pair key per agent; its id is the config's).
        transport: where packets come and go.
        clock: the coordinator's own clock (never compared with an agent's).
        session_id: fixed session id (tests); default random.
    """

    config: CoordinatorConfig
    keys: NodeKeys
    transport: Transport
    clock: Clock
    session_id: int | None = None
    action: Action = Action.IDLE
    tick: int = 0
    faults: list[FaultRecord] = field(default_factory=list)
    stop_cause: FaultRecord | None = None
    finished: bool = False
    last: TickRecord | None = None
    unexpected: int = 0  # authenticated packets from non-agents or of the wrong type
    object_check: ObjectCheck = field(default_factory=ObjectCheck)

    def __post_init__(self) -> None:
        cfg = self.config
        self.agents = {a.agent_id: AgentState(a.agent_id, a.address) for a in cfg.agents}
        check_group_keys(cfg, self.keys)
        self.session = Session(
            self.keys, self.clock, cfg.freshness_window_s, cfg.key_id, self.session_id
        )
        self._fault_keys: set[tuple[int | None, FaultCode]] = set()
        self._configured = {a.agent_id for a in cfg.agents if a.address is not None}
        # (agent, session) -> (tick of its first packet, tick of its acceptance or None)
        self._session_ticks: dict[tuple[int, int], tuple[int, int | None]] = {}
        # the object's MoCap pose: position [m], quaternion (x, y, z, w), our clock [s]
        self._object: tuple[FloatArray, FloatArray, float] | None = None
        # progress toward the goal: best position [m] and angle [rad] errors, and when
        # either last improved (our clock [s]); None until TRANSPORT starts
        self._progress: tuple[float, float, float] | None = None
        self._projection: tuple[float, dict[int, float]] = (0.0, {})
        self._desired = np.zeros(6)  # the last desired velocity sent, rate limited

    def take_object_pose(
        self, position: Sequence[float], quaternion: Sequence[float], now: float
    ) -> None:
        """The object's own MoCap pose (world frame: position [m], quaternion x, y, z, w),
        received at ``now`` [s, our clock]; compared with the agents' estimates at the next
        TRANSPORT tick. Non-finite values are ignored (counted as no pose)."""
        p, q = np.asarray(position, dtype=float), np.asarray(quaternion, dtype=float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and
                                                        np.all(np.isfinite(q))):  # fmt: skip
            return
        norm = float(np.linalg.norm(q))
        if norm < 0.5:
            return
        self._object = (p, q / norm, now)
        self.object_check.poses += 1

    @property
    def stats(self) -> WireStats:
        """Receive-side counters (drops per reason)."""
        return self.session.stats

    def agent_sessions(self) -> list[SessionTicks]:
        """Every agent session seen (first contact and each restart), per agent in order."""
        out = []
        for aid in self.agents:
            for r in self.session.sessions(aid):
                first, accepted = self._session_ticks.get((aid, r.session), (self.tick, None))
                out.append(SessionTicks(aid, r.session, r.first_packet_s, first, r.accepted_s,
                                        accepted, r.first_counter, r.accepted_counter))  # fmt: skip
        return out

    @property
    def stopped(self) -> bool:
        """True once a stop has latched (fault, operator, or goal)."""
        return self.action is Action.STOP

    # --- one tick -----------------------------------------------------------------------------
    def step(self) -> CoordinatorCommand:
        """One base tick at ``clock.now()``: receive, watch, decide, send; returns the command."""
        now = self.clock.now()
        self.tick += 1
        self.poll(now)
        self._watch(now)
        desired, coop, weights = self._mission(now)
        command = self._command(now, desired, coop)
        self._broadcast(command)
        self._record(now, desired, coop, weights)
        return command

    def stop(self, reason: str, code: FaultCode = FaultCode.OPERATOR) -> None:
        """Latch a coordinated stop from outside (operator, signal)."""
        self._fault(self.clock.now(), None, code, reason)

    def run(
        self,
        max_ticks: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        after_tick: Callable[[TickRecord], None] | None = None,
        before_tick: Callable[[float], None] | None = None,
    ) -> int:
        """Tick on absolute deadlines until the mission ends; returns the ticks run.

        ``after_tick(record)`` sees every tick's record (telemetry, summaries);
        ``before_tick(now)`` runs before each tick (the object's MoCap poses are taken there).

        After a stop latches (fault, goal, ``should_stop()``), sends ``stop_repeats`` more
        stop commands and, when ``linger_after_stop_s`` > 0, keeps ticking (stop commands,
        the agents' handshakes) until that long after the stop or until ``should_stop()``;
        then returns. Overrun deadlines are skipped, not caught up.
        """
        cfg = self.config
        period = cfg.period_s
        deadline = self.clock.now()
        ticks, repeats = 0, 0
        stopped_at: float | None = None
        ended = False  # should_stop() seen: end the linger
        while max_ticks is None or ticks < max_ticks:
            if should_stop is not None and should_stop():
                ended = True
                if not self.stopped:
                    self.stop("operator stop")
            if before_tick is not None:
                before_tick(self.clock.now())
            self.step()
            if after_tick is not None and self.last is not None:
                after_tick(self.last)
            ticks += 1
            if self.stopped:
                repeats += 1
                stopped_at = self.clock.now() if stopped_at is None else stopped_at
            done = (
                repeats >= cfg.stop_repeats
                and stopped_at is not None
                and (ended or self.clock.now() - stopped_at >= cfg.linger_after_stop_s)
            )
            deadline += period
            now = self.clock.now()
            if now > deadline:
                deadline += period * np.ceil((now - deadline) / period)
            self.clock.sleep_until(deadline)
            if done:
                break
        return ticks

    # --- receive ------------------------------------------------------------------------------
    def poll(self, now: float) -> None:
        """Drain the transport and take in every verified packet."""
        for data, addr in self.transport.recv():
            try:
                packet = self.session.open(data)
            except PacketError as exc:
                self._on_drop(now, exc, addr)
                self._note_session(exc.sender_id)
                continue
            self._take(now, packet, addr)
            self._note_session(packet.sender_id)

    def _note_session(self, agent_id: int | None) -> None:
        """Record this tick for a newly seen or newly accepted session of ``agent_id``."""
        if agent_id not in self.agents or agent_id is None:
            return
        log = self.session.sessions(agent_id)
        current = self.session.peer_session(agent_id)
        for r in log[-1:] + [r for r in log if r.session == current]:
            key = (agent_id, r.session)
            first, accepted = self._session_ticks.get(key, (self.tick, None))
            if accepted is None and r.accepted_s is not None:
                accepted = self.tick
            self._session_ticks[key] = (first, accepted)

    def _on_drop(self, now: float, exc: PacketError, addr: Address) -> None:
        agent = self.agents.get(exc.sender_id) if exc.sender_id is not None else None
        if agent is None:
            return
        bad_content = exc.reason in (DropReason.NON_FINITE, DropReason.BAD_VALUE)
        if bad_content:
            self._fault(now, agent.agent_id, FaultCode.INVALID_REPORT, f"invalid packet: {exc}")
        elif exc.reason is DropReason.UNPROVEN and agent.agent_id not in self._configured:
            # The handshake needs an answer: an authentic packet of a (new) session gives the
            # address, unless the accepted session of that agent is still alive.
            silent = agent.last_heard_s is None or (
                now - agent.last_heard_s > self.config.report_timeout_s
            )
            if agent.address is None or silent:
                agent.address = addr

    def _take(self, now: float, packet: Packet, addr: Address) -> None:
        agent = self.agents.get(packet.sender_id)
        msg = packet.message
        if agent is None or isinstance(msg, CoordinatorCommand):
            self.unexpected += 1  # unreachable: the session refuses both (defence in depth)
            return
        # Both watchdogs use our own clock: the packet is proven younger than the freshness
        # window, and accepted in counter order, so the newest accepted is the newest sent.
        agent.last_heard_s = now
        if agent.agent_id not in self._configured:
            agent.address = addr  # learned from an authenticated, fresh packet
        if isinstance(msg, Register):
            agent.name = msg.name
        elif isinstance(msg, AgentReport):
            agent.report = msg
            agent.report_stamp_s = now

    # --- watch --------------------------------------------------------------------------------
    def _watch(self, now: float) -> None:
        timeout = self.config.report_timeout_s
        for agent in self.agents.values():
            if agent.last_heard_s is not None and now - agent.last_heard_s > timeout:
                silent_ms = 1e3 * (now - agent.last_heard_s)
                self._fault(
                    now, agent.agent_id, FaultCode.LOST_AGENT, f"lost: silent {silent_ms:.0f} ms"
                )
            elif self.action is Action.TRANSPORT and now - agent.report_stamp_s > timeout:
                self._fault(now, agent.agent_id, FaultCode.STALE_REPORT, "stale report")
            report = agent.report
            if report is not None and report.status is AgentStatus.FAULT:
                why = f"agent fault {report.fault_code}: {report.reason}"
                self._fault(now, agent.agent_id, FaultCode.AGENT_FAULT, why)
            elif report is not None and report.status is AgentStatus.STOPPED and not self.stopped:
                self._fault(now, agent.agent_id, FaultCode.AGENT_FAULT, "agent stopped")

    def _fault(self, now: float, agent_id: int | None, code: FaultCode, reason: str) -> None:
        if (agent_id, code) in self._fault_keys:
            return
        self._fault_keys.add((agent_id, code))
        record = FaultRecord(now, self.tick, agent_id, code, reason)
        if code is not FaultCode.GOAL_REACHED:
            self.faults.append(record)
            log.error("coordinated stop: agent %s: %s", agent_id, reason)
        if self.stop_cause is None:
            self.stop_cause = record
        self.action = Action.STOP

    # --- mission ------------------------------------------------------------------------------
    def _fresh_reports(self, now: float) -> list[AgentReport] | None:
        timeout = self.config.report_timeout_s
        reports = [a.report for a in self.agents.values() if now - a.report_stamp_s <= timeout]
        full = len(reports) == len(self.agents) and all(r is not None for r in reports)
        return [r for r in reports if r is not None] if full else None

    def _disagreement(self, now: float) -> tuple[float, float]:
        """The cross-check's largest pairwise distance [m] and angle [rad] between the object
        estimates of the agents that reported within the last PAIR_WINDOW_TICKS base
        periods: estimates of (nearly) the same instant. A report older than that (an agent
        that went late or silent) is left to the report watchdog: its frozen estimate
        compared with a moving one would measure the motion, not a disagreement."""
        window = PAIR_WINDOW_TICKS / self.config.base_rate_hz
        recent = [a.report for a in self.agents.values()
                  if a.report is not None and now - a.report_stamp_s <= window]  # fmt: skip
        if len(recent) < 2:
            return 0.0, 0.0
        return pose_disagreement([r.object_position for r in recent],
                                 [r.object_quaternion for r in recent])  # fmt: skip

    def _object_disagrees(self, now: float) -> bool:
        """Compare the object's MoCap pose with every agent's estimate received within
        PAIR_WINDOW_TICKS of it (nearly the same instant); fault OBJECT_DISAGREEMENT when one
        is further than the limits. No pose that recent: nothing compared (counted)."""
        if self._object is None:
            return False
        position, quaternion, stamp = self._object
        cfg, check = self.config, self.object_check
        window = PAIR_WINDOW_TICKS / cfg.base_rate_hz
        if now - stamp > window:
            check.skipped_ticks += 1
            return False
        for agent in self.agents.values():
            r = agent.report
            if r is None or abs(agent.report_stamp_s - stamp) > window:
                continue
            apart_m, apart_rad = pose_disagreement([position, r.object_position],
                                                   [quaternion, r.object_quaternion])  # fmt: skip
            check.checks += 1
            check.max_error_m = max(check.max_error_m, apart_m)
            check.max_error_rad = max(check.max_error_rad, apart_rad)
            if apart_m > cfg.max_object_error_m or apart_rad > cfg.max_object_error_rad:
                why = (
                    f"object estimate {apart_m:.3f} m / {apart_rad:.3f} rad from the object's "
                    f"MoCap pose (limits {cfg.max_object_error_m} m / "
                    f"{cfg.max_object_error_rad} rad)"
                )
                self._fault(now, agent.agent_id, FaultCode.OBJECT_DISAGREEMENT, why)
                return True
        return False

    def _mission(self, now: float) -> tuple[FloatArray, FloatArray, dict[int, float]]:
        zero = np.zeros(6)
        reports = self._fresh_reports(now)
        if self.action is Action.IDLE and reports is not None and self.config.auto_start:
            ready = (AgentStatus.READY, AgentStatus.ACTIVE)
            if all(r.status in ready for r in reports):
                self.action = Action.TRANSPORT
        if self.action is not Action.TRANSPORT or reports is None:
            return zero, zero, {}
        try:
            return self._cooperate(now, reports)
        except CommandError as exc:
            self._fault(now, None, FaultCode.SOLVER, f"cooperative velocity: {exc}")
            return zero, zero, {}

    def _cooperate(
        self, now: float, reports: list[AgentReport]
    ) -> tuple[FloatArray, FloatArray, dict[int, float]]:
        zero = np.zeros(6)
        mission = self.config.mission
        positions = [r.object_position for r in reports]
        quaternions = [r.object_quaternion for r in reports]
        p, q, _ = mean_pose(positions, quaternions)
        apart_m, apart_rad = self._disagreement(now)
        cfg = self.config
        if apart_m > cfg.max_pose_spread_m or apart_rad > cfg.max_pose_spread_rad:
            why = (
                f"object pose estimates disagree by {apart_m:.3f} m / {apart_rad:.3f} rad "
                f"(limits {cfg.max_pose_spread_m} m / {cfg.max_pose_spread_rad} rad)"
            )
            self._fault(now, None, FaultCode.POSE_DISAGREEMENT, why)
            return zero, zero, {}
        if self._object_disagrees(now):
            return zero, zero, {}
        if goal_reached(p, q, mission):
            self._fault(now, None, FaultCode.GOAL_REACHED, "goal reached")
            self.finished = True
            return zero, zero, {}
        if self._blocked(now, p, q):
            return zero, zero, {}
        desired = self._ramped(desired_velocity(p, q, mission))
        hs = [r.admissible_matrix() for r in reports]
        sol = cooperative_velocity(
            desired,
            [r.velocity_array() for r in reports],
            hs,
            self.config.mu_0,
            self.config.projection_threshold,
        )
        if not np.all(np.isfinite(sol.velocity)):
            raise CommandError("x_tilde is not finite")
        self._projection = (
            sol.projected,
            {aid: float(np.trace(h)) for aid, h in zip(self.agents, hs, strict=True)},
        )
        weights = {aid: float(w) for aid, w in zip(self.agents, sol.weights, strict=True)}
        return desired, sol.velocity, weights

    def _ramped(self, desired: FloatArray) -> FloatArray:
        """``desired`` with its change since the last tick limited to
        ``desired_acceleration`` (linear and angular norms, each scaled on its own)."""
        dt = self.config.period_s
        last = self._desired
        step = desired - last
        for part, limit in zip((slice(0, 3), slice(3, 6)), self.config.desired_acceleration,
                               strict=True):  # fmt: skip
            norm = float(np.linalg.norm(step[part]))
            if norm > limit * dt:
                step[part] *= limit * dt / norm
        last += step
        return last.copy()

    def _blocked(self, now: float, position: FloatArray, quaternion: FloatArray) -> bool:
        """Record the progress toward the goal; True (and a BLOCKED stop) when there was
        none for ``blocked_after_s`` (see :class:`CoordinatorConfig`)."""
        cfg = self.config
        if cfg.blocked_after_s <= 0.0:
            return False
        e_pos, e_rot = pose_error(position, quaternion, cfg.mission)
        d, a = float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot))
        if self._progress is None:
            self._progress = (d, a, now)
            return False
        best_d, best_a, since = self._progress
        step_d = min(cfg.blocked_progress_m, 0.1 * best_d)
        step_a = min(cfg.blocked_progress_rad, 0.1 * best_a)
        if d < best_d - step_d or a < best_a - step_a:
            self._progress = (min(d, best_d), min(a, best_a), now)
            return False
        if now - since < cfg.blocked_after_s:
            return False
        why = (
            f"no progress toward the goal for {now - since:.1f} s (object {d:.3f} m / "
            f"{a:.3f} rad from it, best {best_d:.3f} m / {best_a:.3f} rad): something the "
            "group cannot pass is in the way"
        )
        self._fault(now, None, FaultCode.BLOCKED, why)
        return True

    # --- send ---------------------------------------------------------------------------------
    def _command(self, now: float, desired: FloatArray, coop: FloatArray) -> CoordinatorCommand:
        if not self.stopped:
            return CoordinatorCommand(
                self.tick, now, self.action, False, tuple(coop), tuple(desired)
            )
        first = self.stop_cause
        code = int(first.code) if first else int(FaultCode.OPERATOR)
        reason = first.reason if first else "stopped"
        if first is not None and first.agent_id is not None:
            reason = f"agent {first.agent_id}: {reason}"
        return CoordinatorCommand(self.tick, now, Action.STOP, True, ZERO6, ZERO6, code, reason)

    def _broadcast(self, command: CoordinatorCommand) -> None:
        for agent in self.agents.values():
            if agent.address is not None:
                self.transport.send(self.session.seal(command, agent.agent_id), agent.address)

    def _record(
        self, now: float, desired: FloatArray, coop: FloatArray, weights: dict[int, float]
    ) -> None:
        velocities = {
            a.agent_id: a.report.velocity_array() for a in self.agents.values() if a.report
        }
        reports = [a.report for a in self.agents.values() if a.report is not None]
        position: FloatArray | None = None
        distance: float | None = None
        if reports:
            position = np.mean([r.object_position for r in reports], axis=0)
            goal = np.asarray(self.config.mission.goal_position)
            distance = float(np.linalg.norm(goal - position))
        projected, ranks = self._projection
        self._projection = (0.0, {})
        self.last = TickRecord(
            self.tick, now, self.action, desired, coop, velocities, weights, position, distance,
            projected, ranks,
        )  # fmt: skip


def check_group_keys(config: CoordinatorConfig, keys: NodeKeys) -> None:
    """ConfigError unless ``keys`` is the coordinator's file for exactly this group."""
    where = f"key file {keys.source} (node {keys.name!r}, id {keys.node_id})"
    if keys.role is not Role.COORDINATOR:
        raise ConfigError(f"{where} is an agent's file, not the coordinator's")
    if keys.node_id != config.coordinator_id:
        raise ConfigError(f"{where}: the config's coordinator id is {config.coordinator_id}")
    ids = sorted(a.agent_id for a in config.agents)
    missing = sorted(set(ids) - set(keys.peers))
    if missing:
        raise ConfigError(f"{where} has no key for agent id(s) {missing} (group {ids})")
