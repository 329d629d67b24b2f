"""``youbot-hil demo --processes``: coordinator, agents and MoCap server as processes over UDP.

The parent writes one key file per node (youbot_hil.control.link.keys), a coordinator TOML, one
robot TOML and one simulated-robot spec per agent into a temporary directory, then starts, on
127.0.0.1 with ephemeral ports only (unicast; no multicast):

1. ``python -m tools coordinator --config coordinator.toml --summary ...`` (its port is read
   from its ``listening on`` line);
2. ``python -m youbot_hil.tools.demo.processes.mocap`` (the simulated Motive, NatNet over UDP);
3. per robot ``python -m youbot_hil.tools.demo.processes.agent`` (tools/demo/processes/agent.py: the
   agent with its own SimulatedYoubot on its own virtual CAN bus, its real NatNet client and
   estimator; the simulator's true base pose goes to the MoCap process over a side channel that
   stands for the cameras, tools/demo/truth.py).

Everything runs on the wall clock. t0 is when every agent reports READY or ACTIVE; the
scenario's duration and fault times count from there (``nan_report``: from the agent's
own first ACTIVE tick). Faults are injected as a real failure: ``kill_agent`` and
``kill_coordinator`` SIGKILL that process, ``stop_mocap`` SIGKILLs the MoCap server.
``restart_agent`` SIGKILLs the agent and starts it again RESTART_DELAY_S later with the same
robot TOML (its kernel cache is warm: no compile; SCHED_FIFO from its spawn when the others
have it); the coordinator then lingers after its stop (``linger_after_stop_s``) and takes the
new session. That agent talks to the coordinator through a relay (tools/demo/processes/
relay.py) that keeps its last datagram: frozen at the kill, it is replayed REPLAY_AFTER_S
after the restarted agent's first status, and must be refused. results["restarts"] has,
per restart, the kill, restart and replay times (parent's clock), the new session's first
packet and acceptance (coordinator's clock and ticks) and the refusals. At the
duration the coordinator gets SIGTERM (a coordinated stop; recorded as the run's end, not a
fault). Children are always cleaned up (SIGTERM, then SIGKILL; on Linux they also get SIGTERM
if the parent dies); a child that fails is reported with the tail of its stderr.

Telemetry (``--rerun-save/--rerun-spawn/--rerun-connect/--plot``, the .rrd next to ``--json``
by default, as in lockstep): every process logs its own part of one Rerun recording (one
recording id chosen here; tools/demo/processes/telemetry.py): the parent the scene and the faults
it injects, the coordinator the desired and cooperative velocity and the weights, each agent
its robot, non-cooperative velocity, avoidance, loop timing and records (the first agent
also the object). The parts are merged into the ``--rerun-save`` file after the run, the PNG
is drawn from every child's series; results["telemetry"] has the counters per process.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np

from youbot_hil.common.errors import YoubotHilError
from youbot_hil.control.link.keys import generate_group, write_group
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.tools.cli.coordinator import read_ticks
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.lockstep import Progress
from youbot_hil.tools.demo.processes.memory import MemoryWatch
from youbot_hil.tools.demo.processes.results import (
    load_samples,
    shift_times,
    truth_metrics,
    weights_while_avoiding,
)
from youbot_hil.tools.demo.processes.telemetry import RunTelemetry
from youbot_hil.tools.demo.results import build_results, projection_summary
from youbot_hil.tools.demo.scenario import Scenario
from youbot_hil.tools.telemetry import Obstacle, Telemetry, TelemetryOutputs, outputs_from_args

STARTUP_TIMEOUT_S = 60.0  # every child up and every agent READY within this [s]
EXIT_TIMEOUT_S = 10.0  # after the end: children exit within this, else they are killed [s]
COORDINATOR_TIMEOUT_S = 0.2  # agents: no command for this long -> LOST_COORDINATOR [s]
MOCAP_TIMEOUT_S = 0.25  # agents: no MoCap pose for this long -> LOST_MOCAP [s]
REPORT_TIMEOUT_TICKS = 10.0  # coordinator: lost after this many silent base ticks
MAX_CONSECUTIVE_MISSES = 3
"""Each agent's deadline budget, arm ticks late in a row: the agent's own default. It was
12 while the process agents ran without their real-time settings (no frozen heap) and a
telemetry consumer could hold the interpreter lock for a whole 5 ms switch interval; since,
on this 2-core VM: 10 of 10 demos at most 1 late tick in a row, 5 of 5 with a busy process
on one core at most 3, a 30-minute soak 3 (docs/scenarios.md). ``--max-misses`` raises
it (a loaded machine; the tests, which share the cores with pytest)."""
TAIL_CHARS = 1500
RESTART_DELAY_S = 0.5  # restart_agent: the new process is spawned this long after the kill [s]
REPLAY_AFTER_S = 0.5  # restart_agent: replay the old datagram this long after the new
# process's first status datagram (its link runs by then; the handshake takes 2 ticks) [s]
REPLAY_SETTLE_S = 2 * COORDINATOR_TIMEOUT_S
"""restart_agent: the run's end waits this long after the replay. A coordinator that ran
that long without an agent losing it has sent commands, so it has read its socket, the
replayed datagram in it, before it is told to stop (a loaded machine can spawn the new
process so late that the replay would otherwise fall at the end) [s]."""
REPLAY_WAIT_MAX_S = EXIT_TIMEOUT_S / 2
"""restart_agent: the end waits for a replay at most this long past the duration (a new
process that never reports status is not waited for beyond it) [s]."""


class ProcessDemoError(YoubotHilError):
    """A child process of the process demo failed."""


def _set_pdeathsig() -> None:  # pragma: no cover - runs in the child
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@dataclass
class Child:
    """One child process with its stdout/stderr files."""

    name: str
    proc: subprocess.Popen[bytes]
    out: Path
    err: Path

    def tail(self) -> str:
        """The end of its stderr (or stdout when stderr is empty)."""
        for path in (self.err, self.out):
            text = path.read_text(encoding="utf-8", errors="replace") if path.exists() else ""
            if text.strip():
                return text[-TAIL_CHARS:]
        return "(no output)"

    def failure(self, when: str) -> str:
        """A one-paragraph message: who, exit code, stderr tail."""
        return f"{self.name} exited with code {self.proc.returncode} {when}:\n{self.tail()}"


@dataclass
class Watch:
    """What the parent learned during the run."""

    status: dict[str, dict[str, Any]] = field(default_factory=dict)
    injected: list[dict[str, Any]] = field(default_factory=list)
    t0: float | None = None
    end: str = ""
    ended_by_parent: bool = False
    crashed: dict[str, tuple[float, str]] = field(default_factory=dict)  # monotonic, why
    pending_restarts: list[tuple[float, str]] = field(default_factory=list)  # (t [s], agent)
    restarts: dict[str, dict[str, Any]] = field(default_factory=dict)  # agent -> its figures


class ProcessDemo:
    """One process run of a scenario (see the module docstring).

    ``REPLAY_RELAY``: put a relay (tools/demo/processes/relay.py, on 127.0.0.1) between each
    ``restart_agent`` target and the coordinator and replay its old session's last datagram.

    Args:
        scenario: the scenario; seed: seeds the simulators' CAN faults and the MoCap noise.
        progress: where the progress line goes (None: nowhere).
        workdir: where configs, logs and summaries go (default: a fresh temporary
            directory, removed after a successful run and kept after a failure).
        telemetry: the Rerun/PNG outputs (None: no telemetry).
        max_consecutive_misses: each agent's deadline budget (arm ticks late in a row
            before a DEADLINE fault); the default allows for processes sharing the CPUs.
        rt_priority: SCHED_FIFO priority given to each agent once it is READY (its motors
            enabled) and to the coordinator and the MoCap server once all are (as on the robots,
            where the agent runs SCHED_FIFO: deploy/, docs/onboard-install.md), so that other
            load on the machine cannot starve their loops; 0: leave the scheduler alone; None
            (default): 10 where this process may use SCHED_FIFO, else 0. What was applied is in
            ``run.realtime``.
    """

    REPLAY_RELAY = True

    def __init__(
        self,
        scenario: Scenario,
        seed: int = 0,
        progress: TextIO | None = None,
        workdir: Path | None = None,
        telemetry: TelemetryOutputs | None = None,
        max_consecutive_misses: int = MAX_CONSECUTIVE_MISSES,
        rt_priority: int | None = None,
    ) -> None:
        self.scenario = scenario
        self.rt_priority = default_rt_priority() if rt_priority is None else rt_priority
        self.backend = "can-virtual" if world.can_faults(scenario).per_frame else "direct"
        """How each agent process reaches its in-process simulated firmware."""
        self.realtime: dict[str, Any] = {"priority": self.rt_priority, "applied": [],
                                         "refused": {}}  # fmt: skip
        self._realtime_pids: set[int] = set()  # processes already made SCHED_FIFO
        self.max_consecutive_misses = max_consecutive_misses
        self.seed = seed
        self.layout = world.layout(scenario)
        self.progress = Progress(progress)
        self._own_dir = workdir is None
        self.dir = Path(tempfile.mkdtemp(prefix="youbot-demo-")) if workdir is None else workdir
        self.dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self._agent_argv: dict[str, list[str]] = {}  # agent -> its argv (restarts)
        self._relays: dict[str, tuple[str, int]] = {}  # agent -> its relay's control address
        self.watch = Watch()
        self.memory = MemoryWatch()
        """Every child's resident memory, sampled while the group runs (results["memory"])."""
        self.models = {
            r.name: YoubotModel(tool_offset=world.agent_params(scenario, self.layout, r)
                                .tool_offset_se3())
            for r in scenario.robots
        }  # fmt: skip
        self._status = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._status.bind(("127.0.0.1", 0))
        self._status.setblocking(False)
        self.wall_s = 0.0
        # child name -> its monotonic clock minus ours [s] (rehearse: own clock per host);
        # used only here, to put the logs of every process on one time axis afterwards
        self.clock_offsets: dict[str, float] = {}
        names = [r.name for r in scenario.robots]
        use = telemetry is not None and telemetry.enabled
        self.tel = RunTelemetry(telemetry, self.dir, names) if use and telemetry else None

    # --- children ----------------------------------------------------------------------
    def _spawn(self, name: str, argv: list[str]) -> Child:
        out, err = self.dir / f"{name}.out", self.dir / f"{name}.err"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # preexec_fn only calls prctl; the parent starts no threads of its own
        with out.open("wb") as fo, err.open("wb") as fe:
            proc = subprocess.Popen(
                self._command(name, argv), stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                env=env, start_new_session=True, preexec_fn=_set_pdeathsig,  # noqa: PLW1509
            )  # fmt: skip
        child = Child(name, proc, out, err)
        self.children[name] = child
        return child

    def _command(self, _name: str, argv: list[str]) -> list[str]:
        """The command line of child ``_name`` running ``python argv``."""
        return [sys.executable, *argv]

    def _offset(self, name: str) -> float:
        """Child ``name``'s clock minus the parent's [s]."""
        return self.clock_offsets.get(name, 0.0)

    def _wait_line(self, child: Child, prefix: str, timeout_s: float = STARTUP_TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in child.out.read_text(encoding="utf-8", errors="replace").splitlines():
                if line.startswith(prefix):
                    return line
            if child.proc.poll() is not None:
                raise ProcessDemoError(child.failure("during start-up"))
            time.sleep(0.02)
        raise ProcessDemoError(f"{child.name}: no '{prefix}' line within {timeout_s} s")

    # --- configs -----------------------------------------------------------------------
    def _coordinator_toml(self) -> Path:
        g = self.layout.goal
        lines = [
            "[coordinator]",
            'listen = "127.0.0.1"',
            "port = 0",
            'key_file = "coordinator.key"',
            f"base_rate_hz = {self.scenario.base_rate_hz!r}",
            f"report_timeout_ticks = {REPORT_TIMEOUT_TICKS!r}",
            f"linger_after_stop_s = {self._linger_s()!r}",
            "",
            "[mission]",
            f"goal_position = {list(g.goal_position)!r}",
            f"goal_quaternion = {list(g.goal_quaternion)!r}",
        ]
        for key in ("gain_linear", "gain_angular", "max_linear_speed", "max_angular_speed",
                    "position_tolerance_m", "orientation_tolerance_rad"):  # fmt: skip
            lines.append(f"{key} = {float(getattr(g, key))!r}")
        for r in self.scenario.robots:
            lines += ["", "[[agent]]", f"id = {r.agent_id}"]
        path = self.dir / "coordinator.toml"
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path

    def _restarted(self) -> list[str]:
        """The agents a ``restart_agent`` fault restarts."""
        return sorted({str(f.agent) for f in self.scenario.faults if f.kind == "restart_agent"})

    def _linger_s(self) -> float:
        """The coordinator's linger after a stop [s]: the run's duration when an agent is
        restarted (the parent's SIGTERM at the duration ends it), else 0."""
        return float(self.scenario.duration_s) if self._restarted() else 0.0

    def _robot_toml(self, robot: Any, coordinator_port: int, mocap_port: int) -> Path:
        p = world.agent_params(self.scenario, self.layout, robot)
        lines = [
            "[agent]",
            f"id = {p.agent_id}",
            f'name = "{p.name}"',
            f'coordinator = "127.0.0.1:{coordinator_port}"',
            f'key_file = "robot_{p.name}.key"',
            f"arm_rate_hz = {p.arm_rate_hz!r}",
            f"base_rate_hz = {p.base_rate_hz!r}",
            f"coordinator_timeout_s = {COORDINATOR_TIMEOUT_S!r}",
            f"mocap_timeout_s = {MOCAP_TIMEOUT_S!r}",
            "startup_timeout_s = 10.0",
            f"max_consecutive_misses = {self.max_consecutive_misses}",
            f"tool_offset = {list(p.tool_offset)!r}",
            f"start_pose = {list(p.start_pose or ())!r}",
        ]
        for ob in p.obstacles:
            lines += ["[[agent.obstacle]]", f"center = {list(ob.center)!r}",
                      f"radius = {float(ob.radius)!r}"]  # fmt: skip
        lines += [
            "", "[driver]", 'transport = "can"', f'bus = "virtual:demo-proc-{p.name}"',
            "", "[mocap]", 'server_address = "127.0.0.1"', "unicast = true",
            f"command_port = {mocap_port}",
            f'bodies = [{{ robot = "{p.name}", id = {p.agent_id} }}]',
            "", "[mocap.transform]", f'up = "{world.MOCAP_UP}"',
            # as deploy/robot_*.toml: memory locked where permitted (SCHED_FIFO: the parent)
            "", "[realtime]", "lock_memory = true",
        ]  # fmt: skip
        path = self.dir / f"robot-{p.name}.toml"
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path

    def _robot_spec(self, i: int, robot: Any, truth: tuple[str, int]) -> Path:
        n = self.scenario.noise
        nan_at = [f.at_s for f in self.scenario.faults
                  if f.kind == "nan_report" and f.agent == robot.name]  # fmt: skip
        spec = {
            "name": robot.name,
            "agent_id": robot.agent_id,
            "backend": self.backend,
            "base_pose": list(robot.base_pose),
            "arm": list(robot.arm),
            "can_faults": {"drop": n.can_drop, "delay": n.can_delay,
                           "duplicate": n.can_duplicate, "corrupt": n.can_corrupt},
            "seed": self.seed * 101 + i,
            "truth": list(truth),
            "status": list(self._status.getsockname()[:2]),
            "samples": str(self.dir / f"samples-{robot.name}.jsonl"),
            "summary": str(self.dir / f"summary-{robot.name}.json"),
            "nan_report_at_s": nan_at[0] if nan_at else None,
            "linger_s": self.scenario.settle_s,
        }  # fmt: skip
        if self.tel is not None:
            spec["telemetry"] = self.tel.spec(robot.name).as_json()
            if i == 0:
                spec["object_half_sizes"] = list(self.scenario.object_half_sizes)
        path = self.dir / f"sim-{robot.name}.json"
        path.write_text(json.dumps(spec), encoding="utf-8")
        return path

    def _mocap_spec(self) -> Path:
        n = self.scenario.noise
        spec = {
            "bodies": [{"id": r.agent_id, "name": r.name, "x": r.base_pose[0],
                        "y": r.base_pose[1], "yaw": r.base_pose[2]} for r in self.scenario.robots],
            "config": {"rate_hz": n.mocap_rate_hz, "latency": n.mocap_latency_s,
                       "position_noise": n.mocap_position_m,
                       "orientation_noise": n.mocap_orientation_rad,
                       "dropout_probability": n.mocap_dropout, "seed": self.seed},
            "command_port": 0,
            "truth_port": 0,
        }  # fmt: skip
        path = self.dir / "mocap.json"
        path.write_text(json.dumps(spec), encoding="utf-8")
        return path

    # --- start-up ----------------------------------------------------------------------
    def start(self) -> None:
        """Key, configs, then coordinator, MoCap server and agents (each checked up)."""
        robots = [(r.name, r.agent_id) for r in self.scenario.robots]
        write_group(self.dir, generate_group(robots))
        cfg = self._coordinator_toml()
        summary = str(self.dir / "coordinator.json")
        argv = ["-m", "youbot_hil.tools", "coordinator", "--config", str(cfg), "--summary", summary]
        if self.tel is not None:
            self.tel.open(self._scene)  # a bad output fails here, before any child starts
            argv += self.tel.coordinator_args({r.agent_id: r.name for r in self.scenario.robots})
        coord = self._spawn("coordinator", argv)
        mocap = self._spawn("mocap", ["-m", "youbot_hil.tools.demo.processes.mocap", "--spec",
                                      str(self._mocap_spec())])  # fmt: skip
        coord_port = int(self._wait_line(coord, "listening on").rsplit(":", 1)[1])
        words = self._wait_line(mocap, "mocap command").split()
        mocap_port = int(words[2].rsplit(":", 1)[1])
        truth = ("127.0.0.1", int(words[4].rsplit(":", 1)[1]))
        relayed = self._restarted() if self.REPLAY_RELAY else []
        for i, robot in enumerate(self.scenario.robots):
            port = coord_port
            if robot.name in relayed:
                port = self._start_relay(robot.name, coord_port)
            toml = self._robot_toml(robot, port, mocap_port)
            spec = self._robot_spec(i, robot, truth)
            argv = ["-m", "youbot_hil.tools.demo.processes.agent", "--config", str(toml)]
            self._agent_argv[robot.name] = argv
            self._spawn(robot.name, [*argv, "--spec", str(spec)])

    def _start_relay(self, name: str, coordinator_port: int) -> int:
        """Start agent ``name``'s relay to the coordinator; the port the agent sends to."""
        argv = ["-m", "youbot_hil.tools.demo.processes.relay"]
        relay = self._spawn(f"relay-{name}", [*argv, "--upstream", f"127.0.0.1:{coordinator_port}"])
        words = self._wait_line(relay, "relay agent").split()
        host, ctl = words[4].rsplit(":", 1)
        self._relays[name] = (host, int(ctl))
        return int(words[2].rsplit(":", 1)[1])

    def _control_socket(self) -> socket.socket:
        """A UDP socket of the parent that reaches the relays (127.0.0.1 here)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        return sock

    def _relay_call(self, name: str, word: str) -> dict[str, Any]:
        """Send ``word`` to agent ``name``'s relay; its JSON answer ({} when none in 1 s)."""
        with self._control_socket() as sock:
            sock.settimeout(1.0)
            sock.sendto(word.encode("ascii"), self._relays[name])
            try:
                doc = json.loads(sock.recv(4096))
            except (OSError, ValueError):
                return {}
        return doc if isinstance(doc, dict) else {}

    def _scene(self, tel: Telemetry) -> None:
        obstacles = self.layout.obstacles
        tel.obstacles([Obstacle(o.center, o.radius, hemisphere=True) for o in obstacles])
        tel.goal(self.layout.goal.goal_position)

    # --- the run -----------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Watch until every agent and the coordinator exited (or the duration passed)."""
        wall0 = time.monotonic()
        limit = self.scenario.duration_s if duration_s is None else duration_s
        faults = sorted(self.scenario.faults, key=lambda f: f.at_s)
        faults = [f for f in faults if f.kind != "nan_report"]
        agents = [r.name for r in self.scenario.robots]
        w = self.watch
        try:
            self._watch(agents, faults, wall0, limit)
        except KeyboardInterrupt:
            if w.t0 is None:  # nothing ran yet: nothing to keep
                raise
            self._wind_down(agents)
        self.wall_s = time.monotonic() - wall0
        if w.t0 is not None:
            self.progress.update(time.monotonic() - w.t0, self._distance(), self._fault_count(),
                                 True)  # fmt: skip
        self.progress.close()

    def _wind_down(self, agents: list[str]) -> None:
        """Ctrl-C (or SIGTERM) during the run: stop the group as the duration limit does (the
        coordinator sends a stop to every agent), and let every child exit within
        EXIT_TIMEOUT_S so that each writes its summary and telemetry part."""
        w = self.watch
        w.end, w.ended_by_parent = "interrupted", True
        self._signal("coordinator", signal.SIGTERM)
        deadline = time.monotonic() + EXIT_TIMEOUT_S
        for name in ["coordinator", *agents]:
            try:
                self.children[name].proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._signal(name, signal.SIGTERM)
        self._take_status()

    def _watch(self, agents: list[str], faults: list[Any], wall0: float, limit: float) -> None:
        w = self.watch
        while True:
            now = time.monotonic()
            self._take_status()
            self._check_children(agents, w.t0 is not None)
            if w.t0 is None:
                # an agent in READY has its motors enabled: from then on a stall of its loop
                # past the controllers' command timeout faults it, so it goes SCHED_FIFO at
                # once instead of waiting for the others' start-up under the machine's load
                for name in agents:
                    if w.status.get(name, {}).get("state") in ("ready", "active"):
                        self._go_realtime(only=name)
                if self._all_ready(agents):
                    w.t0 = now
                    self._go_realtime()
                    if self.tel is not None:
                        self.tel.start(now)
                elif now - wall0 > STARTUP_TIMEOUT_S:
                    raise ProcessDemoError(f"agents not ready within {STARTUP_TIMEOUT_S} s; "
                                           f"logs in {self.dir}")  # fmt: skip
                continue
            t = now - w.t0
            self.memory.maybe_sample(now, self.children)
            while faults and faults[0].at_s <= t:
                self._inject(faults.pop(0), t)
            self._restarts(now, t)
            if t >= limit and not w.ended_by_parent and not self._replay_pending(t, limit):
                w.end, w.ended_by_parent = "duration", True
                self._signal("coordinator", signal.SIGTERM)
            exited = [self.children[n].proc.poll() is not None for n in [*agents, "coordinator"]]
            if all(exited) and not w.pending_restarts:
                w.end = w.end or "stopped"
                break
            if t >= limit + EXIT_TIMEOUT_S:
                w.end = "timeout"
                break
            if self.progress.due(t):  # the distance costs a forward kinematics per agent
                self.progress.update(t, self._distance(), self._fault_count())

    def _go_realtime(self, only: str | None = None) -> None:
        """SCHED_FIFO for every child (its main thread: the loop), after their start-up,
        each process once; ``only``: for that child alone (a restarted agent)."""
        if self.rt_priority <= 0:
            return
        for name, child in self.children.items():
            if only is not None and name != only:
                continue
            if child.proc.pid in self._realtime_pids:
                continue
            self._realtime_pids.add(child.proc.pid)
            try:
                os.sched_setscheduler(child.proc.pid, os.SCHED_FIFO,
                                      os.sched_param(self.rt_priority))  # fmt: skip
            except OSError as exc:
                self.realtime["refused"][name] = str(exc)
            else:
                self.realtime["applied"].append(name)

    def _restarts(self, now: float, t: float) -> None:
        """Spawn the agents due for a restart; replay the old datagram of those running."""
        w = self.watch
        for due, name in [p for p in w.pending_restarts if p[0] <= t]:
            w.pending_restarts.remove((due, name))
            self._respawn(name)
            w.restarts[name]["restart_s"] = time.monotonic() - (w.t0 or now)
        for name, rec in w.restarts.items():
            if "restart_s" not in rec or "replay_s" in rec or name not in self._relays:
                continue
            if "first_status_s" not in rec and name in w.status:
                rec["first_status_s"] = t
            if "first_status_s" in rec and t - rec["first_status_s"] >= REPLAY_AFTER_S:
                rec["replay_s"] = t
                rec["replay"] = self._relay_call(name, "replay")

    def _replay_pending(self, t: float, limit: float) -> bool:
        """Whether the end of the run waits for a restarted agent's replay: not yet sent,
        or sent less than REPLAY_SETTLE_S ago; never past ``limit + REPLAY_WAIT_MAX_S``, nor
        for an agent whose new process has exited. ``t``, ``limit``: from t0 [s]."""
        if t >= limit + REPLAY_WAIT_MAX_S:
            return False
        for name, rec in self.watch.restarts.items():
            if "restart_s" not in rec or name not in self._relays:
                continue
            if self.children[name].proc.poll() is not None:
                continue
            if "replay_s" not in rec or t - rec["replay_s"] < REPLAY_SETTLE_S:
                return True
        return False

    def _respawn(self, name: str) -> None:
        """Start agent ``name`` again: the same robot TOML, its own samples file, no
        telemetry part (the killed process's part up to the kill stays in the recording);
        its simulated robot stands where the last status of the killed process saw it."""
        spec_path = self.dir / f"sim-{name}.json"
        spec = json.loads(spec_path.read_text(encoding="utf-8"))
        spec.pop("telemetry", None)
        spec.pop("object_half_sizes", None)
        spec["samples"] = str(self.dir / f"samples-{name}-restarted.jsonl")
        left = self.watch.restarts.get(name, {}).get("left_q")
        if left is not None:  # the robot did not move while its process was down
            spec["arm"], spec["base_pose"] = left[:5], left[5:8]
        again = self.dir / f"sim-{name}-restarted.json"
        again.write_text(json.dumps(spec), encoding="utf-8")
        self._spawn(name, [*self._agent_argv[name], "--spec", str(again)])
        if self.watch.t0 is not None:
            self._go_realtime(only=name)  # the others run SCHED_FIFO already

    def _take_status(self) -> None:
        ready, _, _ = select.select([self._status], [], [], 0.05)
        while ready:
            try:
                data = self._status.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            try:
                doc = json.loads(data)
                self.watch.status[str(doc["name"])] = doc
            except (ValueError, KeyError, TypeError):
                pass
            ready, _, _ = select.select([self._status], [], [], 0.0)

    def _all_ready(self, agents: list[str]) -> bool:
        st = self.watch.status
        return all(st.get(n, {}).get("state") in ("ready", "active") for n in agents)

    def _check_children(self, agents: list[str], running: bool) -> None:
        killed = {i.get("agent") or i["kind"] for i in self.watch.injected}
        for name, child in self.children.items():
            rc = child.proc.poll()
            if rc is None or name in self.watch.crashed:
                continue
            expected = name in killed or (name == "mocap" and "stop_mocap" in killed)
            expected = expected or (name == "coordinator" and "kill_coordinator" in killed)
            if not running:
                raise ProcessDemoError(child.failure("during start-up") + f"\nlogs in {self.dir}")
            summary = "coordinator.json" if name == "coordinator" else f"summary-{name}.json"
            crashed = rc != 0 and not (self.dir / summary).exists()
            if not expected and (crashed or name == "mocap"):
                self.watch.crashed[name] = (time.monotonic(), child.failure("during the run"))

    def _inject(self, fault: Any, t: float) -> None:
        self.watch.injected.append({"kind": fault.kind, "at_s": t, "agent": fault.agent})
        if self.tel is not None:
            self.tel.event(t, "WARN", f"injected {fault.kind} {fault.agent or ''}".strip())
        target = {"kill_coordinator": "coordinator", "stop_mocap": "mocap"}.get(
            fault.kind, fault.agent
        )
        self._signal(str(target), signal.SIGKILL)
        if fault.kind == "restart_agent":
            name = str(fault.agent)
            last = self.watch.status.pop(name, None)  # a status from now is the new process's
            self.watch.restarts[name] = {"agent": name, "kill_s": t}
            if last is not None:  # where the robot was left: the restarted one starts there
                self.watch.restarts[name]["left_q"] = [float(v) for v in last["q"]]
            if name in self._relays:
                self.watch.restarts[name]["captured"] = self._relay_call(name, "freeze")
            self.watch.pending_restarts.append((t + RESTART_DELAY_S, name))

    def _signal(self, name: str, sig: int) -> None:
        child = self.children.get(name)
        if child is not None and child.proc.poll() is None:
            child.proc.send_signal(sig)

    def _distance(self) -> float | None:
        points = []
        for name, doc in self.watch.status.items():
            model = self.models.get(name)
            if model is not None:
                model.update(np.asarray(doc["q"], dtype=float))
                points.append(model.tool_placement().translation.copy())
        if not points:
            return None
        goal = np.asarray(self.layout.goal.goal_position)
        return float(np.linalg.norm(goal - np.mean(points, axis=0)))

    def _fault_count(self) -> int:
        return sum(1 for d in self.watch.status.values() if d.get("state") == "fault") + len(
            self.watch.crashed
        )

    # --- clean-up and results ----------------------------------------------------------
    def close(self, ok: bool = True) -> None:
        """Stop every child still running (SIGTERM, then SIGKILL); never raises."""
        order = [n for n in self.children if n not in ("coordinator", "mocap")]
        for name in ["coordinator", *order, "mocap"]:
            self._signal(name, signal.SIGTERM)
        deadline = time.monotonic() + 3.0
        for child in self.children.values():
            try:
                child.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
        self._status.close()
        if self.tel is not None:
            self.tel.close()
        if ok and self._own_dir:
            shutil.rmtree(self.dir, ignore_errors=True)
        else:  # logs are kept for a post-mortem; key material never is
            for key in self.dir.glob("*.key"):
                key.unlink(missing_ok=True)

    def results(self) -> dict[str, Any]:
        """Merge what the processes wrote into the results dict (youbot_hil.tools.demo.results)."""
        w = self.watch
        t0 = w.t0 or 0.0
        names = [r.name for r in self.scenario.robots]
        ids = {r.agent_id: r.name for r in self.scenario.robots}
        coord = read_json(self.dir / "coordinator.json")
        summaries: dict[str, dict[str, Any]] = {}
        faults: list[dict[str, Any]] = []
        for name in names:
            s = read_json(self.dir / f"summary-{name}.json")
            if s is None:
                s = _missing_summary(name)
            summaries[name] = shift_times(s, t0 + self._offset(name))
        for name, (when, why) in w.crashed.items():
            faults.append(
                {"source": name, "time_s": when - t0, "code": "PROCESS_EXIT", "reason": why}
            )
        samples = {n: load_samples(self.dir / f"samples-{n}.jsonl") for n in names}
        for n in names:  # onto the parent's clock
            samples[n].t -= self._offset(n)
        stops = {n: _abs(summaries[n].get("stop_time_s"), t0) for n in names}
        obstacles = [(np.asarray(o.center, dtype=float), o.radius) for o in self.layout.obstacles]
        models = [self.models[n] for n in names]
        metrics = truth_metrics(names, models, obstacles, samples, stops, self.layout.object_shape)
        metrics.standstill_s = {n: _rel(v, t0) for n, v in metrics.standstill_s.items()}
        avoiding = self.scenario.avoiding_agent or names[0]
        avoid_id = self.scenario.robot(avoiding).agent_id
        c_off = self._offset("coordinator")
        rows = read_ticks(self.dir / "coordinator.json") if coord else []
        ticks = [{**r, "t": float(r["t"]) - c_off} for r in rows]
        cf = _coordinator_faults(coord, ids, t0 + c_off, w.ended_by_parent)
        telemetry = self._finish_telemetry()
        restarts = self._restart_results(coord, t0 + c_off)
        return {**self._build(names, coord, summaries, metrics, cf, faults, samples, ticks,
                              avoiding, avoid_id, t0, telemetry), "restarts": restarts,
                "memory": self.memory.summary(w.t0)}  # fmt: skip

    def _restart_results(self, coord: dict[str, Any] | None, c0: float) -> list[dict[str, Any]]:
        """Per restarted agent: the parent's times (kill, restart, replay) from t0 [s], the
        coordinator's record of the new session (its clock from t0 [s] via ``c0``, its
        ticks), the acceptance delay on the coordinator's clock alone and the refusals."""
        out = []
        ids = {r.name: r.agent_id for r in self.scenario.robots}
        for name, rec in self.watch.restarts.items():
            row = dict(rec)
            per = (coord or {}).get("sessions", {}).get(str(ids[name]), {})
            sessions = per.get("sessions", [])
            row["sessions_seen"] = len(sessions)
            row["session_ids"] = [x["session"] for x in sessions]
            row["retired_refused"] = per.get("retired_refused", {})
            row["old_session_refused"] = (coord or {}).get("stats", {}).get("old_session")
            new = sessions[-1] if len(sessions) >= 2 else None
            if new is not None:
                row["first_packet_s"] = new["first_packet_s"] - c0
                acc = new["accepted_s"]
                row["accepted_s"] = None if acc is None else acc - c0
                row["accept_delay_s"] = None if acc is None else acc - new["first_packet_s"]
                tick, first_tick = new["accepted_tick"], new["first_packet_tick"]
                row["accept_delay_ticks"] = None if tick is None else tick - first_tick
                row["period_s"] = (coord or {}).get("period_s")
                row["first_counter"] = new.get("first_counter")
                row["accepted_counter"] = new.get("accepted_counter")
            out.append(row)
        return out

    def _build(
        self,
        names: list[str],
        coord: dict[str, Any] | None,
        summaries: dict[str, dict[str, Any]],
        metrics: Any,
        cf: list[dict[str, Any]],
        faults: list[dict[str, Any]],
        samples: dict[str, Any],
        ticks: list[dict[str, Any]],
        avoiding: str,
        avoid_id: int,
        t0: float,
        telemetry: dict[str, Any],
    ) -> dict[str, Any]:
        w = self.watch
        return build_results(
            goal_reached=bool(coord and coord["finished"]),
            goal=self.layout.goal.goal_position,
            metrics=metrics,
            agents=summaries,
            coordinator={**coord["stats"], "ticks": coord["tick"]} if coord else None,
            coordinator_faults_list=cf + faults,
            peak_activation={n: float(np.max(samples[n].act, initial=0.0)) for n in names},
            weights_while_avoiding=weights_while_avoiding(ticks, samples[avoiding], avoid_id),
            projection=projection_summary(
                [t for t in ticks if t.get("admissible_ranks")],
                {r.agent_id: r.name for r in self.scenario.robots},
            ),
            injected=w.injected,
            run={
                "mode": "processes",
                "backend": self.backend,
                "realtime": self.realtime,
                "scenario": self.scenario.name,
                "seed": self.seed,
                "agents": len(names),
                "sim_time_s": (max((float(s.t[-1]) for s in samples.values() if len(s)),
                                   default=t0) - t0),
                "wall_s": self.wall_s,
                "end": w.end,
                "coordinator_action": coord["action"] if coord else None,
                "warmup_s": {n: summaries[n].get("warmup_s") for n in names},
                "agent_realtime": {n: summaries[n].get("realtime") for n in names},
                "process_failures": [f["source"] for f in faults],
                "exit_codes": {n: c.proc.returncode for n, c in self.children.items()},
            },
            telemetry=telemetry,
        )  # fmt: skip

    def _finish_telemetry(self) -> dict[str, Any]:
        """Once the coordinator and the agents have exited (they write their parts and dumps
        at exit): merge the parts, draw the PNG, collect the counters."""
        if self.tel is None:
            return {}
        loggers = [self.children[n] for n in ("coordinator", *self.tel.agents)
                   if n in self.children]  # fmt: skip
        for child in loggers:
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
        for child in loggers:
            try:
                child.proc.wait(EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
        return self.tel.finish()


def _abs(v: float | None, t0: float) -> float | None:
    return None if v is None else v + t0


def _rel(v: float | None, t0: float) -> float | None:
    return None if v is None else v - t0


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object written by a child (summary), or None when missing or unreadable."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _missing_summary(name: str) -> dict[str, Any]:
    """A killed agent wrote no summary: empty counters, state unknown."""
    zero_can = {"frames_sent": 0, "frames_received": 0, "decode_errors": 0, "bus_errors": 0,
                "send_errors": 0}  # fmt: skip
    return {
        "name": name, "state": "gone", "stop_time_s": None, "records": [], "timing": {},
        "can": {"driver": zero_can, "sim": {}}, "wire": {},
        "mocap": {"fixes": 0, "frames": 0, "decode_errors": 0, "missed_frames": 0},
    }  # fmt: skip


def _coordinator_faults(
    coord: dict[str, Any] | None, ids: dict[int, str], t0: float, ended_by_parent: bool
) -> list[dict[str, Any]]:
    if coord is None:
        return []
    out = []
    for f in coord["faults"]:
        if ended_by_parent and f["code"] == "OPERATOR":
            continue  # the parent's end-of-duration stop: the run's end, not a fault
        agent = f["agent_id"]
        out.append({
            "source": "coordinator", "time_s": float(f["time_s"]) - t0, "code": f["code"],
            "agent": ids.get(agent, agent) if agent is not None else None, "reason": f["reason"],
        })  # fmt: skip
    return out


def default_rt_priority() -> int:
    """10 when this process may use SCHED_FIFO (root, CAP_SYS_NICE, an rtprio limit), else 0.

    Tried on this process and undone at once: the parent itself never runs SCHED_FIFO."""
    if not hasattr(os, "sched_setscheduler"):
        return 0
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, before[0], before[1])
    except OSError:
        return 0
    return 10


def run_processes(scenario: Scenario, args: argparse.Namespace) -> dict[str, Any]:
    """``demo --processes``: run, always clean up, return the results."""
    json_path = getattr(args, "json", None)
    default_rrd = json_path.with_suffix(".rrd") if json_path is not None else None
    outputs = outputs_from_args(args, default_rrd)
    demo = ProcessDemo(
        scenario, seed=args.seed, progress=None if args.quiet else sys.stderr,
        workdir=getattr(args, "workdir", None), telemetry=outputs,
        max_consecutive_misses=getattr(args, "max_misses", None) or MAX_CONSECUTIVE_MISSES,
    )  # fmt: skip
    results = run_to_results(demo, args.duration, "process demo")
    _print_telemetry(results["telemetry"])
    return results


def run_to_results(demo: ProcessDemo, duration_s: float | None, label: str) -> dict[str, Any]:
    """Start ``demo``, run it for ``duration_s`` [s] (None: the scenario's), return its
    results; SIGTERM stops it as Ctrl-C does; always cleans up (the work directory is kept,
    and said on stderr under ``label``, when a process failed)."""

    def on_term(_signum: int, _frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    ok = False
    try:
        demo.start()
        demo.run(duration_s)
        results = demo.results()
        ok = not results["run"]["process_failures"]
        return results
    finally:
        signal.signal(signal.SIGTERM, previous)
        demo.close(ok)
        if not ok:
            print(f"{label}: logs kept in {demo.dir}", file=sys.stderr)


def _print_telemetry(info: dict[str, Any]) -> None:
    """Say where the recording went (the results table does not show it)."""
    if info.get("rrd"):
        print(f"rerun: wrote {info['rrd']} (merged {', '.join(info['merged'])})")
    elif info.get("parts"):
        print(f"rerun: could not merge ({info['merge_error']}); open the parts together with "
              f"`{info['open_with']}`")  # fmt: skip
    if info.get("plot"):
        print(f"plot: wrote {info['plot']}")
