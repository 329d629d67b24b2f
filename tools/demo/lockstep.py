"""The seed experiment on one machine, in lockstep: ``youbot-hil demo`` (default mode).

One VirtualClock and a single-threaded scheduler. Every arm tick (4 ms at 250 Hz), in order:

1. every SimulatedYoubot steps to ``now`` (answers the frames the drivers sent last tick);
2. the simulated Motive captures and emits its NatNet datagrams, which go in-process, as the
   same bytes, into every agent's NatNet client;
3. every agent's fast tick (arm TPIK2, arm frames);
4. every ``arm_hz / base_hz``-th tick: every agent's slow tick (base, estimator, TPIK1,
   signed report), then the coordinator's tick (eqs. 9-12, signed command) over an
   in-memory datagram network;
5. faults due are injected; ground-truth metrics and telemetry are sampled.

A run is deterministic for a given seed (the simulators, the MoCap noise and the CAN faults
are seeded; only the CPU-time figures vary).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from youbot_hil.common.clock import Clock, VirtualClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.control import jit
from youbot_hil.control.agent.runtime import Agent, AgentState
from youbot_hil.control.cooperation.coordinator import Coordinator
from youbot_hil.control.link.agent_link import CoordinatorLink
from youbot_hil.control.link.keys import (
    COORDINATOR_NAME,
    agent_node_name,
    generate_group,
)
from youbot_hil.control.link.udp import LoopbackNetwork
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.mocap.natnet import ConnectRequest, encode_connect
from youbot_hil.sim_backend.mocap_server import SimMocapServer
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.metrics import TruthMetrics
from youbot_hil.tools.demo.scenario import FaultSpec, RobotSpec, Scenario
from youbot_hil.tools.telemetry import NullTelemetry, Obstacle, TelemetrySink

COORDINATOR_ADDR = ("127.0.0.1", world.COORDINATOR_PORT)


@dataclass
class Member:
    """One robot of the lockstep world."""

    name: str
    rig: world.RobotRig
    agent: Agent
    alive: bool = True


@dataclass
class RunLog:
    """What the scheduler saw, besides the ground-truth metrics."""

    injected: list[dict[str, Any]] = field(default_factory=list)
    weights_while_avoiding: list[float] = field(default_factory=list)
    projection: list[dict[str, Any]] = field(default_factory=list)
    """Per coordinator tick in TRANSPORT: the share eqs. 10-11 removed, each trace H_i."""
    peak_activation: dict[str, float] = field(default_factory=dict)
    ticks: int = 0
    pacing: dict[str, Any] = field(default_factory=dict)
    sim_time_s: float = 0.0
    wall_s: float = 0.0
    end_reason: str = ""


class Progress:
    """The progress line on stderr: overwritten in place on a TTY, sparse lines otherwise."""

    def __init__(self, stream: TextIO | None, period_s: float = 0.5) -> None:
        self.stream = stream
        self.tty = bool(stream is not None and stream.isatty())
        self.period_s = period_s if self.tty else 5.0
        self._next = 0.0

    def due(self, t: float) -> bool:
        """True when :meth:`update` at ``t`` [s] would print (callers skip computing the
        figures otherwise)."""
        return self.stream is not None and t >= self._next

    def update(self, t: float, distance: float | None, faults: int, force: bool = False) -> None:
        """Show time [s], distance to goal [m] and the fault count."""
        if self.stream is None or (t < self._next and not force):
            return
        self._next = t + self.period_s
        dist = "   -   " if distance is None else f"{distance:6.3f} m"
        line = f"t = {t:6.2f} s  distance to goal {dist}  faults {faults}"
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


class LockstepDemo:
    """The world of one lockstep run (see the module docstring).

    Args:
        scenario: the scenario (its robots are the agents).
        seed: seeds the simulators, the MoCap noise and the CAN faults.
        telemetry: a sink (default none).
        progress: where the progress line goes (None: nowhere).
        backend: how each driver reaches its simulated firmware (``world.BACKENDS``).
    """

    def __init__(
        self,
        scenario: Scenario,
        seed: int = 0,
        telemetry: TelemetrySink | None = None,
        progress: TextIO | None = None,
        backend: str = "auto",
    ) -> None:
        self.scenario = scenario
        self.backend = backend
        self.seed = seed
        self.tel: TelemetrySink = telemetry if telemetry is not None else NullTelemetry()
        self.progress = Progress(progress)
        self.clock = VirtualClock(0.0)
        self._ran = False
        self.layout = world.layout(scenario)
        self.network = LoopbackNetwork()
        self.keys = generate_group([(r.name, r.agent_id) for r in scenario.robots])
        self.members: list[Member] = []
        for i, robot in enumerate(scenario.robots):
            self.members.append(self._member(robot, seed * 101 + i))
        self.coordinator = Coordinator(
            world.coordinator_config(scenario, self.layout, {}),
            self.keys[COORDINATOR_NAME],
            self.network.endpoint(COORDINATOR_ADDR),
            self.clock,
        )
        self.coordinator_alive = True
        sims = {m.rig.spec.agent_id: m.rig.sim for m in self.members}
        self.mocap = SimMocapServer(
            world.mocap_bodies(scenario),
            self.clock,
            world.mocap_config(scenario, seed),
            pose_source=world.truth_source(sims),
        )
        self.metrics = TruthMetrics(
            [m.name for m in self.members],
            [YoubotModel(tool_offset=m.agent.params.tool_offset_se3()) for m in self.members],
            [(np.asarray(o.center, dtype=float), o.radius) for o in self.layout.obstacles],
            self.layout.object_shape,
        )
        self.log = RunLog()
        self._projected_tick = -1
        self._faults = sorted(scenario.faults, key=lambda f: f.at_s)
        self.extra_hooks: list[Callable[[LockstepDemo, float], None]] = []
        self._pace: Clock | None = None
        self._pace_t0 = 0.0

    def pace(self, clock: Clock) -> None:
        """Pace the run on ``clock`` (``--realtime``): each tick waits for its wall time.

        The run stays single-threaded and deterministic (the virtual clock still drives
        every part); the pacing only waits. ``log.pacing`` counts the ticks released late by
        more than a tick period and the largest lag [ms] (the CPU could not keep up).
        """
        self._pace = clock

    @property
    def paced(self) -> bool:
        """True when paced on a wall clock (``--realtime``)."""
        return self._pace is not None

    def _wait_for_wall(self, k: int, now: float, dt: float) -> None:
        pace = self._pace
        if pace is None:
            return
        if k == 0:
            self._pace_t0 = pace.now()
            self.log.pacing = {"late_ticks": 0, "max_lag_ms": 0.0}
        pace.sleep_until(self._pace_t0 + now)
        lag = pace.now() - (self._pace_t0 + now)
        p = self.log.pacing
        p["max_lag_ms"] = max(float(p["max_lag_ms"]), 1e3 * lag)
        p["late_ticks"] = int(p["late_ticks"]) + int(lag > dt)

    def _member(self, robot: RobotSpec, seed: int) -> Member:
        rig = world.robot_rig(self.scenario, robot, seed, backend=self.backend)
        params = world.agent_params(self.scenario, self.layout, robot)
        addr = ("127.0.0.1", world.COORDINATOR_PORT + robot.agent_id)
        link = CoordinatorLink(
            self.network.endpoint(addr),
            self.keys[agent_node_name(robot.name)],
            COORDINATOR_ADDR,
            self.clock,
        )
        client = world.mocap_client(robot, self.clock)
        agent = Agent(
            params,
            rig.arm,
            rig.base,
            client,
            world.estimator(self.clock, self.scenario),
            link,
            self.clock,
        )
        return Member(robot.name, rig, agent)

    # --- start-up ---------------------------------------------------------------------------
    def start(self) -> None:
        """Configure every robot's devices (mailbox served by its frozen simulator) and
        connect every MoCap client to the simulated Motive, in-process."""
        for m in self.members:
            m.rig.sim.start(self.clock, frozen=True)
            try:
                m.agent.prepare()
            finally:
                m.rig.sim.stop()
            for reply in self.mocap.handle_command(encode_connect(ConnectRequest()), m.name):
                m.agent.mocap.handle_datagram(reply, self.clock.now())
        self.tel.obstacles(
            [Obstacle(o.center, o.radius, hemisphere=True) for o in self.layout.obstacles]
        )
        self.tel.goal(self.layout.goal.goal_position)

    # --- the scheduler ----------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> RunLog:
        """Run until the group has stopped (goal or fault) and settled, or ``duration_s``
        (default: the scenario's) of simulated time has passed, or Ctrl-C (``end_reason``
        "interrupted"; the log and the metrics hold the ticks run so far).

        A demo runs once: its ticks start at t = 0 (a second call would replay the times of
        the first on devices already past them). Raises ConfigError on a second call."""
        import time

        if self._ran:
            raise ConfigError("LockstepDemo.run: a lockstep demo runs once (its ticks start "
                              "at t = 0); build a new LockstepDemo to run again")  # fmt: skip
        self._ran = True
        # Compile (first use) or load the control kernels before the first tick, as the
        # onboard agent does before it enables the motors: no tick pays for it.
        jit.warmup()
        wall0 = time.perf_counter()
        sc = self.scenario
        dt = 1.0 / sc.arm_rate_hz
        ratio = round(sc.arm_rate_hz / sc.base_rate_hz)
        limit = sc.duration_s if duration_s is None else duration_s
        stopped_at: float | None = None
        k = 0
        try:
            while True:
                now = k * dt
                self._wait_for_wall(k, now, dt)
                self.clock.sleep_until(now)
                self._tick(now, k % ratio == 0)
                if stopped_at is None and self._group_stopped():
                    stopped_at = now
                if stopped_at is not None and now - stopped_at >= sc.settle_s:
                    self.log.end_reason = "stopped"
                    break
                if now >= limit:
                    self.log.end_reason = "duration"
                    break
                k += 1
        except KeyboardInterrupt:  # Ctrl-C: the run ends here; what was done is reported
            self.log.end_reason = "interrupted"
        self.log.ticks = k + 1
        self.log.sim_time_s = self.clock.now()
        self.log.wall_s = time.perf_counter() - wall0
        self.progress.update(self.clock.now(), self._distance(), self._fault_count(), True)
        self.progress.close()
        return self.log

    def _tick(self, now: float, slow: bool) -> None:
        for m in self.members:
            m.rig.sim.step(now)
        datagrams = self.mocap.step(now)
        alive = [m for m in self.members if m.alive]
        for m in alive:
            for data in datagrams:
                m.agent.take_mocap(data, now)
        for m in alive:
            m.agent.fast_tick(now)
        if slow:
            for m in alive:
                m.agent.slow_tick(now)
            if self.coordinator_alive:
                self.coordinator.step()
            self._sample(now)
        self._inject(now)
        self._watch_standstill(now)
        for hook in self.extra_hooks:
            hook(self, now)

    def _group_stopped(self) -> bool:
        agents_done = all(m.agent.stopped or not m.alive for m in self.members)
        return agents_done and (self.coordinator.stopped or not self.coordinator_alive)

    # --- faults -----------------------------------------------------------------------------
    def _inject(self, now: float) -> None:
        while self._faults and self._faults[0].at_s <= now + 1e-9:
            self.inject(self._faults.pop(0), now)

    def inject(self, fault: FaultSpec, now: float) -> None:
        """Inject one fault now."""
        self.log.injected.append({"kind": fault.kind, "at_s": now, "agent": fault.agent})
        self.tel.text_event(now, "WARN", f"injected {fault.kind} {fault.agent or ''}".strip())
        if fault.kind == "kill_coordinator":
            self.coordinator_alive = False
        elif fault.kind == "stop_mocap":
            self.mocap.drop_between(now, math.inf)
        elif fault.kind in ("kill_agent", "restart_agent"):  # no process to start again here
            self._by_name(fault.agent).alive = False
        elif fault.kind == "nan_report":
            self._by_name(fault.agent).agent.inject_nan_report()

    def _by_name(self, name: str | None) -> Member:
        for m in self.members:
            if m.name == name:
                return m
        raise KeyError(name)

    # --- sampling ---------------------------------------------------------------------------
    def _sample(self, now: float) -> None:
        self.metrics.sample([m.rig.sim for m in self.members])
        coord = self.coordinator.last
        if coord is not None and coord.admissible_ranks and coord.tick != self._projected_tick:
            self._projected_tick = coord.tick
            self.log.projection.append(
                {"projected": coord.projected, "admissible_ranks": dict(coord.admissible_ranks)}
            )
        avoiding = self.scenario.avoiding_agent or self.members[0].name
        for m in self.members:
            s = m.agent.sample
            peak = self.log.peak_activation.get(m.name, 0.0)
            self.log.peak_activation[m.name] = max(peak, s.avoidance_activation)
        a = self._by_name(avoiding)
        if (
            coord is not None
            and coord.weights
            and a.agent.sample.avoidance_activation > 0
            and a.agent.state is AgentState.ACTIVE
        ):
            total = sum(coord.weights.values())
            self.log.weights_while_avoiding.append(coord.weights[a.rig.spec.agent_id] / total)
        self._telemetry(now)
        self.progress.update(now, self._distance(), self._fault_count())

    def _telemetry(self, now: float) -> None:
        tel = self.tel
        coord = self.coordinator.last
        if coord is not None and coord.tick > 0:
            tel.desired_velocity(now, coord.desired.tolist())
            tel.cooperative_velocity(now, coord.cooperative.tolist())
            if coord.weights:
                names = {m.rig.spec.agent_id: m.name for m in self.members}
                tel.weights(now, {names[i]: w for i, w in coord.weights.items()})
                ranks = {names[i]: r for i, r in coord.admissible_ranks.items()}
                tel.projection(now, coord.projected, ranks)
        for m in self.members:
            s = m.agent.sample
            tel.noncooperative_velocity(now, m.name, s.tool_velocity.tolist())
            tel.avoidance(now, m.name, s.avoidance_activation, s.avoidance_rate)
            pose = m.rig.sim.base_pose()
            tel.robot(now, m.name, (pose.x, pose.y, pose.yaw), m.rig.sim.joint_angles())
            tel.loop_timing(
                now, m.agent.fast_timer.name, m.agent.fast_timer.last_step_s,
                m.agent.fast_timer.misses,
            )  # fmt: skip
            tel.loop_timing(
                now, m.agent.slow_timer.name, m.agent.slow_timer.last_step_s,
                m.agent.slow_timer.misses,
            )  # fmt: skip
        tel.object_pose(
            now,
            self.metrics.object_position.tolist(),
            self.metrics.object_quaternion.tolist(),
            self.scenario.object_half_sizes,
        )

    def _watch_standstill(self, now: float) -> None:
        for m in self.members:
            if m.agent.stopped or not m.alive:
                self.metrics.watch_standstill(now, m.name, m.rig.sim)

    def _distance(self) -> float | None:
        goal = np.asarray(self.layout.goal.goal_position)
        return float(np.linalg.norm(goal - self.metrics.object_position))

    def _fault_count(self) -> int:
        return len(self.coordinator.faults) + sum(
            1 for m in self.members if m.agent.state is AgentState.FAULT
        )

    def close(self) -> None:
        """Release the buses and devices (never raises)."""
        for m in self.members:
            m.agent.close()
            for dev in (m.rig.arm, m.rig.base):
                dev.transport.close()
            m.rig.sim.close()


def _stderr() -> TextIO:
    return sys.stderr


def lockstep_results(demo: LockstepDemo, telemetry: dict[str, Any] | None = None) -> dict[str, Any]:
    """The results dict of a finished lockstep run (youbot_hil.tools.demo.results)."""
    from youbot_hil.tools.demo.results import (
        agent_summary,
        build_results,
        coordinator_faults,
        projection_summary,
    )

    names = {m.rig.spec.agent_id: m.name for m in demo.members}
    return build_results(
        goal_reached=demo.coordinator.finished,
        goal=demo.layout.goal.goal_position,
        metrics=demo.metrics,
        agents={m.name: agent_summary(m.agent, m.rig.sim.stats.as_dict()) for m in demo.members},
        coordinator={**demo.coordinator.stats.as_dict(), "ticks": demo.coordinator.tick},
        coordinator_faults_list=coordinator_faults(demo.coordinator, names),
        peak_activation=demo.log.peak_activation,
        weights_while_avoiding=demo.log.weights_while_avoiding,
        projection=projection_summary(demo.log.projection, names),
        injected=demo.log.injected,
        run={
            "mode": "realtime" if demo.paced else "lockstep",
            "backend": demo.members[0].rig.backend,
            "scenario": demo.scenario.name,
            "seed": demo.seed,
            "agents": len(demo.members),
            "sim_time_s": demo.log.sim_time_s,
            "wall_s": demo.log.wall_s,
            "ticks": demo.log.ticks,
            "end": demo.log.end_reason,
            "coordinator_action": demo.coordinator.action.name,
            **demo.log.pacing,
        },
        telemetry=telemetry,
    )
