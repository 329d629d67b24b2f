"""One robot of ``youbot-hil demo --processes``: the agent with its simulated youBot, as a process.

``python -m youbot_hil.tools.demo.processes.agent --config robot.toml --spec sim.json``

The agent is composed from its robot TOML exactly as ``youbot-hil agent`` does it (driver on
the configured CAN bus, real NatNet client over UDP, signed UDP link to the coordinator). The
robot is a SimulatedYoubot on the same in-process virtual CAN bus, stepped to ``now`` before
every arm tick (the frames of one tick are answered by the next, as in lockstep). After each
step the simulator's true base pose goes to the MoCap server process (youbot_hil.tools.demo.truth:
the cameras seeing the robot); the agent itself sees its pose only through NatNet.

The control kernels are compiled/loaded (``youbot_hil.control.jit.warmup``) before the
devices are enabled and before the loop's first deadline.

Written for the parent: time-stamped ground truth at every base tick (JSON lines, ``samples``:
t [s, monotonic], q (arm 5 [rad], x, y [m], yaw [rad]), arm joint velocities [rad/s], wheel
velocities [rad/s], avoidance activation, agent state), a status datagram 10 times a second
(progress line), and a summary JSON at exit (youbot_hil.tools.demo.results.agent_summary, plus the
warm-up time). Spec (JSON): name, agent_id, base_pose, arm, can_faults, seed, truth, status,
samples, summary, nan_report_at_s (after the agent became ACTIVE, or null), linger_s, and
optionally telemetry (youbot_hil.tools.demo.processes.telemetry.PartSpec) and object_half_sizes [m].

Telemetry (when the spec has it): this agent's part of the shared Rerun recording, logged at
every base tick from ``before_tick`` (outside the timed step; the sink never blocks): its
robot in 3D, its non-cooperative velocity, avoidance activation and reference rate, both
loops' timing, state changes and stop/fault records as text events; the agent given
``object_half_sizes`` also draws the object (its true tool frame: the object frame).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import socket
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import pinocchio as pin

from youbot_hil.common.clock import WallClock
from youbot_hil.common.threads import follow_fifo
from youbot_hil.control.agent.config import load_agent_config
from youbot_hil.control.agent.realtime import apply_realtime, lock_memory
from youbot_hil.control.agent.runtime import Agent, AgentFault, AgentParams, AgentState
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.mecanum import Pose2D
from youbot_hil.sim_backend.direct import DirectTransport
from youbot_hil.sim_backend.faults import FaultConfig
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.cli.agent import RunMonitor, compose, warm_up
from youbot_hil.tools.demo.processes.telemetry import PartSpec, PartTelemetry
from youbot_hil.tools.demo.results import agent_summary
from youbot_hil.tools.demo.truth import HeldObject, TruthSample, encode_held, encode_truth

STATUS_PERIOD_S = 0.1  # between status datagrams [s] (10 Hz)
FLUSH_EVERY = 25  # samples between flushes of the samples file


EVENT_LEVELS = {AgentFault.COORDINATOR_STOP: "INFO", AgentFault.OPERATOR: "WARN"}


class AgentTelemetry:
    """This agent's part of the recording, logged once per base tick (see the docstring).

    Built before the simulator (opening the outputs and the model takes a while; the
    simulated controllers time out 100 ms after their last command); :meth:`attach` then
    gives it the agent and its simulated robot (the truth drawn in 3D).

    Args:
        part: the process's sink and time origin.
        params: the agent's parameters (its tool offset: the object frame).
        object_half_sizes: draw the object with these half extents [m] (one agent does).
    """

    def __init__(
        self,
        part: PartTelemetry,
        params: AgentParams,
        object_half_sizes: tuple[float, ...] | None = None,
    ) -> None:
        self.part = part
        self.half_sizes = object_half_sizes
        self.model = YoubotModel(tool_offset=params.tool_offset_se3())
        self.agent: Agent | None = None
        self.sim: SimulatedYoubot | None = None
        self._sample_t: float | None = None
        self._state: AgentState | None = None
        self._records = 0

    def attach(self, agent: Agent, sim: SimulatedYoubot) -> None:
        """The agent and the robot to log."""
        self.agent, self.sim = agent, sim

    def base_tick(self, now: float) -> None:
        """Log what the last slow tick computed and the robot at ``now`` [s, clock]."""
        a, sim = self.agent, self.sim
        t = self.part.time(now)
        if t is None or a is None or sim is None:
            return  # t0 not known yet: nothing of the start-up is plotted
        tel = self.part.tel
        name = a.params.name
        self._events(t, name, a)
        s = a.sample
        st = self.part.time(s.time_s)
        if s.time_s != self._sample_t and st is not None and s.time_s > 0.0:
            self._sample_t = s.time_s
            tel.noncooperative_velocity(st, name, s.tool_velocity.tolist())
            tel.avoidance(st, name, s.avoidance_activation, s.avoidance_rate)
        pose = sim.base_pose()
        q_arm = sim.joint_angles()
        tel.robot(t, name, (pose.x, pose.y, pose.yaw), q_arm)
        for timer in (a.fast_timer, a.slow_timer):
            tel.loop_timing(t, timer.name, timer.last_step_s, timer.misses)
        if self.half_sizes is not None:
            self.model.update(np.array([*q_arm, pose.x, pose.y, pose.yaw], dtype=float))
            xyzq = pin.SE3ToXYZQUAT(self.model.tool_placement())
            tel.object_pose(t, xyzq[:3].tolist(), xyzq[3:].tolist(), self.half_sizes)

    def _events(self, t: float, name: str, a: Agent) -> None:
        tel = self.part.tel
        if a.state is not self._state:
            self._state = a.state
            tel.text_event(t, "INFO", f"agent {name}: {a.state.value}")
        for r in a.records[self._records :]:
            level = EVENT_LEVELS.get(r.code, "ERROR")
            rt = self.part.time(r.time_s)
            tel.text_event(
                t if rt is None else rt, level, f"agent {name}: {r.code.name}: {r.reason}"
            )
        self._records = len(a.records)

    def close(self) -> None:
        """Log the last events, close the part (never raises)."""
        a = self.agent
        t = None if a is None else self.part.time(a.clock.now())
        if t is not None and a is not None:
            self._events(t, a.params.name, a)
        self.part.close()


class GroundTruth:
    """The robot's truth as the world sees it: the MoCap truth datagram (every arm tick),
    the samples (every base tick) and the status datagram (every STATUS_PERIOD_S).

    Shared by :class:`SimHost` (the simulator in the agent's process) and the EtherCAT body
    process (tools/demo/processes/body.py: the simulator behind the emulated chain), which
    passes the agent's state as the agent last reported it.

    Args:
        sim: the simulated youBot (read under its own lock).
        spec: the robot's spec (truth, status, samples).
        name, agent_id: the robot's.
    """

    def __init__(self, sim: SimulatedYoubot, spec: dict[str, Any], name: str,
                 agent_id: int) -> None:  # fmt: skip
        self.sim, self.name, self.agent_id = sim, name, agent_id
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.truth = (str(spec["truth"][0]), int(spec["truth"][1]))
        self.status = (str(spec["status"][0]), int(spec["status"][1]))
        # open for the whole run, closed in close()
        self.samples: TextIO = Path(spec["samples"]).open("w", encoding="utf-8")  # noqa: SIM115
        self._last_status: float | None = None
        self._rows = 0
        # spec "object" {"id", "tool_offset"}: where this robot's gripper truly holds it
        held = spec.get("object")
        self.object_id = int(held["id"]) if held else None
        self.object_model = (
            YoubotModel(tool_offset=pin.XYZQUATToSE3(np.asarray(held["tool_offset"], float)))
            if held else None
        )  # fmt: skip

    def send_truth(self, now: float) -> None:
        """The cameras see the base at ``now`` [s]."""
        pose = self.sim.base_pose()
        sample = TruthSample(self.agent_id, now, pose.x, pose.y, pose.yaw)
        self._send(encode_truth(sample), self.truth)

    def tick(self, now: float, slow: bool, state: str, activation: float, records: int) -> None:
        """One arm tick at ``now`` [s]: truth; a sample on a base tick; status every
        STATUS_PERIOD_S. ``state``, ``activation``, ``records``: the agent's."""
        self.send_truth(now)
        status_due = self._last_status is None or now - self._last_status >= STATUS_PERIOD_S
        q = self._q() if slow or status_due else []
        if slow:
            self._send_held(now, q)
            self._sample(now, q, state, activation)
        if status_due:
            self._last_status = now
            doc = {"name": self.name, "t": now, "q": q, "state": state,
                   "records": records}  # fmt: skip
            self._send(json.dumps(doc).encode(), self.status)

    def _send_held(self, now: float, q: list[float]) -> None:
        """Where the gripper holds the object at ``now`` [s] in configuration ``q`` (spec
        "object"; else nothing)."""
        if self.object_model is None or self.object_id is None:
            return
        self.object_model.update(np.asarray(q, dtype=float))
        v = pin.SE3ToXYZQUAT(self.object_model.tool_placement())
        held = HeldObject(self.object_id, self.agent_id, now, (v[0], v[1], v[2]),
                          (v[3], v[4], v[5], v[6]))  # fmt: skip
        self._send(encode_held(held), self.truth)

    def _q(self) -> list[float]:
        pose = self.sim.base_pose()
        return [*self.sim.joint_angles(), pose.x, pose.y, pose.yaw]

    def _sample(self, now: float, q: list[float], state: str, activation: float) -> None:
        row = {
            "t": now,
            "q": q,
            "qd": list(self.sim.joint_velocities()),
            "wd": list(self.sim.wheel_velocities()),
            "act": activation,
            "state": state,
        }
        self.samples.write(json.dumps(row) + "\n")
        self._rows += 1
        if self._rows % FLUSH_EVERY == 0:
            self.samples.flush()

    def flush(self) -> None:
        """Write out the samples so far."""
        self.samples.flush()

    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        # the receiver may be gone; the agent's own watchdogs decide what that means
        with contextlib.suppress(OSError):
            self.sock.sendto(data, addr)

    def close(self) -> None:
        """Flush and close (never raises)."""
        with contextlib.suppress(OSError, ValueError):
            self.samples.close()
        self.sock.close()


class SimHost:
    """Steps the simulator, sends its truth, writes samples and status (``before_tick``);
    the loop's start and ACTIVE times as ``youbot-hil agent`` records them (RunMonitor);
    the spec's NaN report once the agent has been ACTIVE ``nan_report_at_s``."""

    def __init__(
        self,
        sim: SimulatedYoubot,
        agent: Agent,
        spec: dict[str, Any],
        telemetry: AgentTelemetry | None = None,
    ) -> None:
        self.sim, self.agent = sim, agent
        self.tel = telemetry
        self.monitor = RunMonitor(agent, None)
        self.nan_at: float | None = spec.get("nan_report_at_s")
        self.truth = GroundTruth(sim, spec, agent.params.name, agent.params.agent_id)
        self.realtime: list[str] = []
        """What the host applied itself (the telemetry consumer's priority)."""
        self._follow = telemetry is not None

    def before_tick(self, now: float, slow: bool) -> None:
        """Step the robot to ``now`` [s], let the cameras see it, record."""
        self.sim.step(now)
        self.monitor.before_tick(now, slow)
        active = self.monitor.active_since_s
        if self.nan_at is not None and active is not None and now - active >= self.nan_at:
            self.agent.inject_nan_report()
            self.nan_at = None
        a = self.agent
        self.truth.tick(now, slow, a.state.value, a.sample.avoidance_activation, len(a.records))
        if slow and self.tel is not None:
            self.tel.base_tick(now)
            if self._follow:
                self._follow_loop_priority()

    def _follow_loop_priority(self) -> None:
        """Once the parent made this loop SCHED_FIFO: the telemetry consumer one below it
        (its lock must not be held by a thread any busy process can preempt)."""
        tel = self.tel
        if tel is None:
            return
        tid = tel.part.tel.consumer_thread_id
        priority = follow_fifo(tid, f"agent {self.agent.params.name} telemetry")
        if priority is None:  # not FIFO (yet): asked again at the next base tick
            return
        self._follow = False  # applied or refused: once
        if priority > 0:
            self.realtime.append(f"telemetry consumer SCHED_FIFO priority {priority}")

    def close(self) -> None:
        """Flush and close (never raises)."""
        self.truth.close()
        if self.tel is not None:
            self.tel.close()


def _sim(bus_url: str, spec: dict[str, Any], now: float) -> SimulatedYoubot:
    x, y, yaw = spec["base_pose"]
    return SimulatedYoubot(
        open_bus(bus_url),
        arm_angles=spec["arm"],
        base_pose=Pose2D(x, y, yaw),
        faults=FaultConfig(**spec.get("can_faults", {})),
        seed=int(spec.get("seed", 0)),
        now=now,
        owns_bus=True,
    )


def _telemetry(spec: dict[str, Any], params: AgentParams) -> AgentTelemetry | None:
    doc = spec.get("telemetry")
    if not doc:
        return None
    half = spec.get("object_half_sizes")
    sizes = tuple(float(h) for h in half) if half is not None else None
    return AgentTelemetry(PartTelemetry(PartSpec.from_json(doc)), params, sizes)


def run(config: Path, spec: dict[str, Any]) -> int:
    """Compose, warm up, run; write the summary. Exit 1 when the agent faulted."""
    cfg = load_agent_config(config)
    warm_s = warm_up()
    early = lock_memory(cfg.realtime)  # before the simulator's clock and the buses run
    tel = _telemetry(spec, cfg.params)
    clock = WallClock()
    sim = _sim(cfg.driver.bus, spec, clock.now())
    # The simulator lives in this process: by default the driver reaches its firmware below
    # the CAN framing (sim_backend.direct), as the lockstep demo does; "can-virtual" (or CAN
    # frame faults) puts every frame on the configured virtual bus.
    direct = spec.get("backend", "direct") == "direct"
    parts = compose(cfg, clock, transports=(DirectTransport(sim), DirectTransport(sim))
                    if direct else None)  # fmt: skip
    agent = parts.agent
    if tel is not None:
        tel.attach(agent, sim)
    host = SimHost(sim, agent, spec, tel)
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, _f: stop.append(signum))
    # the robot config's [realtime] table, as `youbot-hil agent` applies it (the start-up
    # objects frozen, memory locked where permitted); SCHED_FIFO comes from the parent
    report, gc_control = apply_realtime(cfg.realtime, early)
    for line in report.lines():
        print(f"agent {cfg.params.name}: {line}", flush=True)
    t_prepare = time.perf_counter()
    try:
        sim.start(clock, frozen=True)
        try:
            agent.prepare()
        finally:
            sim.stop()
        prepare_s = time.perf_counter() - t_prepare
        agent.run(
            should_stop=lambda: bool(stop),
            linger_s=float(spec.get("linger_s", 0.5)),
            gc_control=gc_control,
            before_tick=host.before_tick,
        )
    except KeyboardInterrupt:
        agent.stop("interrupted")
        prepare_s = time.perf_counter() - t_prepare
    finally:
        gc_control.restore()
        parts.close()
        sim.close()
        host.close()
    summary = {
        **agent_summary(agent, sim.stats.as_dict()),
        "warmup_s": warm_s,
        "prepare_s": prepare_s,
        "first_tick_s": host.monitor.first_tick_s,
        "active_since_s": host.monitor.active_since_s,
        "realtime": {"applied": report.applied + host.realtime, "refused": report.refused},
    }
    return _finish(agent, spec, summary, warm_s)


def _finish(agent: Agent, spec: dict[str, Any], summary: dict[str, Any], warm_s: float) -> int:
    out = Path(spec["summary"])
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(summary), encoding="utf-8")
    tmp.replace(out)
    print(f"agent {agent.params.name}: {agent.state.value}; warm-up {warm_s:.2f} s", flush=True)
    return 3 if agent.state is AgentState.FAULT else 0  # the exit codes of cli.status


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description="one robot of youbot-hil demo --processes")
    ap.add_argument("--config", type=Path, required=True, help="robot TOML")
    ap.add_argument("--spec", type=Path, required=True, help="simulated robot spec (JSON)")
    args = ap.parse_args(argv)
    return run(args.config, json.loads(args.spec.read_text(encoding="utf-8")))


if __name__ == "__main__":
    raise SystemExit(main())
