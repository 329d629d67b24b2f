"""``youbot-hil rehearse``: the documented deployment on this machine, out of namespaces.

Built on the process demo (tools/demo/processes/run.py: its configs, results merging, truth
channel and clean-up) with three differences:

- each host of the plan (tools/rehearse/plan.py: coordinator, Motive, one per robot) is a
  network namespace on a private bridge (tools/rehearse/netns.py), and each of its commands
  runs there under ``unshare --time`` on the host's own monotonic clock;
- the addresses are the hosts' LAN addresses and the documented ports; MoCap frames go out
  as NatNet multicast on the bridge (never on a real interface);
- before its agent starts, each robot host runs ``youbot-hil calibrate grasp`` (the object
  held, MoCap tracking its base and the object's rigid body), which writes ``tool_offset``
  into the robot's TOML: the agents use no hand-computed offset.

Every namespace and process made here is removed at the end, on Ctrl-C, on SIGTERM and on a
failure; namespaces left by a rehearsal whose process died are removed at the next start.
Results are the demo's keys plus ``hosts`` (name, role, netns, address, clock offset [s],
the commands run there and the ``ip netns exec ... unshare --time ...`` prefix they ran
under) and ``calibration`` (the tool offset each robot host wrote, beside the scenario's).
A ``restart_agent`` fault restarts the agent on its host; its relay runs on that host too
(its namespace address), so the replayed datagram comes from the robot's host.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.toml import read_toml
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.processes.run import (
    MAX_CONSECUTIVE_MISSES,
    ProcessDemo,
    ProcessDemoError,
    read_json,
)
from youbot_hil.tools.demo.scenario import Scenario
from youbot_hil.tools.rehearse import netns
from youbot_hil.tools.rehearse.plan import (
    AGENT_PORT,
    BASE_CAN_GROUP,
    BASE_CAN_URL,
    BODY_PORT,
    CAN_GROUP,
    CAN_URL,
    COORDINATOR_PORT,
    EMULATOR_IF,
    ETHERCAT_RT_PRIORITY,
    MASTER_IF,
    OBJECT_RIGID_BODY_ID,
    TRUTH_PORT,
    HostPlan,
    clock_offsets,
    deployment,
    has_body,
)

CALIBRATION_TIMEOUT_S = 60.0  # `calibrate grasp` on one host finishes within this [s]
MULTICAST_GROUP = "239.255.42.99"  # Motive's default data group (bridge only)


class Rehearsal(ProcessDemo):
    """One rehearsal of ``scenario`` (see the module docstring).

    Args:
        scenario: the scenario; seed: the simulators' and MoCap's noise.
        skew_s: the clock skew [s] spread over the hosts (plan.clock_offsets).
        lan: the namespaces (opened by the caller; closed by the caller).
        progress, workdir, max_consecutive_misses: as ProcessDemo (the process demo's
            deadline budget by default).
        robot_bus: each robot host's internal bus (plan.ROBOT_BUSES, plan.deployment): its
            emulated EtherCAT chain, its CAN bus (udp_multicast on the host's loopback), or
            the simulated robot inside the agent's process (the default).
        profile_phases: the robots' agents time their ticks phase by phase
            (``youbot-hil agent --profile-phases``; with a robot body only, ``ethercat`` or
            ``can``, where each robot runs the deployment's own agent command); the figures
            are in ``results()``.
    """

    def __init__(
        self,
        scenario: Scenario,
        lan: netns.Lan,
        skew_s: float = 0.0,
        seed: int = 0,
        progress: TextIO | None = None,
        workdir: Path | None = None,
        max_consecutive_misses: int = MAX_CONSECUTIVE_MISSES,
        robot_bus: str = "in-process",
        profile_phases: bool = False,
    ) -> None:
        self.plan: list[HostPlan] = deployment(scenario, skew_s, robot_bus)
        _check_robot_bus(scenario, robot_bus, profile_phases)  # before anything is made
        super().__init__(scenario, seed=seed, progress=progress, workdir=workdir,
                         max_consecutive_misses=max_consecutive_misses)  # fmt: skip
        self._verbose = progress is not None
        self.lan = lan
        self.robot_bus = robot_bus
        self.ethercat = robot_bus == "ethercat"
        self.body = has_body(robot_bus)  # a body process, the robot's own agent
        self.profile_phases = profile_phases
        if self.body:
            self.backend = "ethercat" if self.ethercat else "can-udp"
        asked = clock_offsets(len(self.plan), skew_s)
        lift = self.plan[0].clock_offset_s - asked[0]
        if lift and self._verbose:
            print(f"rehearse: this machine has been up {time.monotonic():.0f} s, too short for "
                  f"a host {-min(asked):.0f} s behind it: every host's clock is raised by "
                  f"{lift:.0f} s (their differences stay as asked)", file=sys.stderr)  # fmt: skip
        self.hosts = {h.name: lan.add_host(h.name, h.clock_offset_s, h.cpus) for h in self.plan}
        for h in self.plan:
            if h.role == "robot" and self.ethercat:
                lan.add_veth(self.hosts[h.name], MASTER_IF, EMULATOR_IF)
            elif h.role == "robot" and robot_bus == "can":
                for group in (CAN_GROUP, BASE_CAN_GROUP):
                    lan.add_loopback_route(self.hosts[h.name], group)
        self._status.close()
        self._status = lan.udp_socket()
        self.ran: dict[str, list[list[str]]] = {h.name: [] for h in self.plan}
        self.calibration: dict[str, list[float]] = {}
        for h in self.plan:
            for step in h.steps:
                self.clock_offsets[step.child] = h.clock_offset_s
        self._host_of = {s.child: h.name for h in self.plan for s in h.steps}

    def _address(self, role: str) -> str:
        return next(self.hosts[h.name].address for h in self.plan if h.role == role)

    # --- commands ----------------------------------------------------------------------
    def _command(self, name: str, argv: list[str]) -> list[str]:
        host = self.hosts[self._host_of[name]]
        self.ran[host.name].append(["python3", *argv])
        return self.lan.command(host, [sys.executable, *argv])

    # --- the deployment folder -----------------------------------------------------------
    def _coordinator_toml(self) -> Path:
        path = super()._coordinator_toml()
        text = path.read_text(encoding="utf-8")
        text = text.replace('listen = "127.0.0.1"', f'listen = "{self._address("coordinator")}"')
        text = text.replace("port = 0", f"port = {COORDINATOR_PORT}")
        # the object's own rigid body: the coordinator tracks it and checks the agents
        text += (f"\n[group]\nobject_rigid_body_id = {OBJECT_RIGID_BODY_ID}\n\n[mocap]\n"
                 f'server_address = "{self._address("mocap")}"\n'
                 f'local_address = "{self._address("coordinator")}"\n'
                 f'multicast_group = "{MULTICAST_GROUP}"\n\n[mocap.transform]\n'
                 f'up = "{world.MOCAP_UP}"\n')  # fmt: skip
        path.write_text(text, encoding="utf-8")
        return path

    def _robot_toml(self, robot: Any, coordinator_port: int, mocap_port: int) -> Path:
        """The robot's TOML as a user edits it: addresses, key, rigid body id; no
        tool_offset yet (``calibrate grasp`` writes it)."""
        del coordinator_port, mocap_port
        path = super()._robot_toml(robot, COORDINATOR_PORT, 1510)
        own = self.hosts[f"robot-{robot.name}"].address
        out = []
        for text in path.read_text(encoding="utf-8").splitlines():
            if text.startswith("tool_offset"):
                continue
            line = text.replace("127.0.0.1:", f"{self._address('coordinator')}:")
            if line.startswith("coordinator ="):
                line += f'\nlisten = "{own}:{AGENT_PORT}"'
            if line.startswith("server_address"):
                line = f'server_address = "{self._address("mocap")}"'
            elif line == "unicast = true":
                line = f'local_address = "{own}"\nmulticast_group = "{MULTICAST_GROUP}"'
            elif self.ethercat and line.startswith(("transport =", "bus =")):
                line = ("" if line.startswith("bus =") else
                        f'transport = "ethercat"\ninterface = "{MASTER_IF}"\n'
                        f"rt_priority = {ETHERCAT_RT_PRIORITY}")  # fmt: skip
            elif self.body and line.startswith("bus ="):  # the robot host's own CAN buses
                line = f'bus = "{CAN_URL}"\nbase_bus = "{BASE_CAN_URL}"'
            out.append(line)
        path.write_text("\n".join(out) + "\n", encoding="utf-8")
        return path

    def _robot_spec(self, i: int, robot: Any, truth: tuple[str, int]) -> Path:
        path = super()._robot_spec(i, robot, truth)
        spec = json.loads(path.read_text(encoding="utf-8"))
        # the cameras see the object where this robot truly holds it (the scenario's grasp)
        spec["object"] = {"id": OBJECT_RIGID_BODY_ID,
                          "tool_offset": list(self.layout.tool_offsets[robot.name])}  # fmt: skip
        if self.body:  # the body process's loopback port on the robot's host
            spec["body"] = ["127.0.0.1", BODY_PORT]
        path.write_text(json.dumps(spec), encoding="utf-8")
        return path

    def _mocap_spec(self) -> Path:
        path = super()._mocap_spec()
        spec = json.loads(path.read_text(encoding="utf-8"))
        obj = [float(v) for v in self.layout.object_start_xyzquat()]
        spec["bodies"].append({"id": OBJECT_RIGID_BODY_ID, "name": "object", "pose": obj})
        spec.update(host=self._address("mocap"), command_port=1510, data_port=1511,
                    truth_port=TRUTH_PORT, multicast_group=MULTICAST_GROUP)  # fmt: skip
        path.write_text(json.dumps(spec), encoding="utf-8")
        return path

    # --- start-up ----------------------------------------------------------------------
    def start(self) -> None:
        """Keys, files and every host's commands, in the plan's order."""
        from youbot_hil.control.link.keys import generate_group, write_group

        write_group(self.dir, generate_group([(r.name, r.agent_id) for r in self.scenario.robots]))
        self._coordinator_toml()
        self._mocap_spec()
        truth = (self._address("mocap"), TRUTH_PORT)
        relayed = self._restarted() if self.REPLAY_RELAY else []
        folder = str(self.dir)
        for i, robot in enumerate(self.scenario.robots):
            toml = self._robot_toml(robot, COORDINATOR_PORT, 1510)
            self._robot_spec(i, robot, truth)
            step = next(s for h in self.plan for s in h.steps if s.child == robot.name)
            argv = step.command(folder)  # in-process: without --spec FILE (a new one each run)
            self._agent_argv[robot.name] = argv if self.body else argv[:-2]
            if self.profile_phases:
                self._agent_argv[robot.name].append("--profile-phases")
            if robot.name in relayed:  # the relay runs on the robot's host
                self._relay_toml(toml, robot.name)
        steps = [(s.phase, k, host, s) for k, host in enumerate(self.plan) for s in host.steps]
        for _, _, host, step in sorted(steps, key=lambda e: (e[0], e[1])):
            argv = step.command(folder)
            if self.profile_phases and step.child in self._agent_argv:
                argv = self._agent_argv[step.child]  # with --profile-phases
            child = self._spawn(step.child, argv)
            if step.ready:
                self._wait_line(child, step.ready)
            elif step.one_shot:
                self._wait_exit(child, CALIBRATION_TIMEOUT_S)
                if host.robot is not None:
                    self._read_calibration(host.robot)
                del self.children[step.child]  # done: not watched as a crash

    def _respawn(self, name: str) -> None:
        """As the process demo's; with a robot body (its chain or its CAN bus) the body kept
        running (the robot stands where it stopped), so the agent's own command runs again
        unchanged."""
        if not self.body:
            super()._respawn(name)
            return
        self._spawn(name, self._agent_argv[name])
        if self.watch.t0 is not None:
            self._go_realtime(only=name)

    def _relay_toml(self, toml: Path, robot: str) -> None:
        """Start robot ``robot``'s relay on its own host (namespace address) towards the
        coordinator host and point the robot's ``coordinator`` at it."""
        host = f"robot-{robot}"
        self._host_of[f"relay-{robot}"] = host
        self.clock_offsets[f"relay-{robot}"] = self.hosts[host].clock_offset_s
        upstream = f"{self._address('coordinator')}:{COORDINATOR_PORT}"
        argv = ["-m", "youbot_hil.tools.demo.processes.relay",
                "--host", self.hosts[host].address, "--upstream", upstream]  # fmt: skip
        child = self._spawn(f"relay-{robot}", argv)
        words = self._wait_line(child, "relay agent").split()
        relay_host, ctl = words[4].rsplit(":", 1)
        self._relays[robot] = (relay_host, int(ctl))
        lines = toml.read_text(encoding="utf-8").splitlines()
        lines = [f'coordinator = "{words[2]}"' if ln.startswith("coordinator =") else ln
                 for ln in lines]  # fmt: skip
        toml.write_text("\n".join(lines) + "\n", encoding="utf-8")

    def _control_socket(self) -> socket.socket:
        """The parent's socket on the rehearsal bridge (reaches every host)."""
        return self.lan.udp_socket()

    def _wait_exit(self, child: Any, timeout_s: float) -> None:
        try:
            rc = child.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            child.proc.kill()
            child.proc.wait()
            raise ProcessDemoError(f"{child.name}: not done within {timeout_s} s") from None
        if rc != 0:
            raise ProcessDemoError(child.failure("(it must exit 0)"))
        if self._verbose:
            text = child.out.read_text(encoding="utf-8", errors="replace").strip()
            print(f"{child.name}: {text}", file=sys.stderr)

    def _read_calibration(self, robot: str) -> None:
        doc = read_toml(self.dir / f"robot-{robot}.toml")
        self.calibration[robot] = [float(v) for v in doc["agent"]["tool_offset"]]

    def results(self) -> dict[str, Any]:
        """The demo's results plus ``hosts`` and ``calibration``."""
        out = super().results()
        out["run"]["mode"] = "rehearse"
        out["run"]["ethercat"] = self.ethercat
        out["run"]["robot_bus"] = self.robot_bus
        if self.body:  # each agent's link to its robot as its process saw it at the end
            summaries = {
                r.name: read_json(self.dir / f"summary-{r.name}.json") or {}
                for r in self.scenario.robots
            }
            if self.ethercat:
                out["ethercat"] = {name: doc.get("ethercat") for name, doc in summaries.items()}
            out["realtime"] = {name: doc.get("realtime") for name, doc in summaries.items()}
            if self.profile_phases:
                out["phases"] = {name: doc.get("phases") for name, doc in summaries.items()}
        coord = read_json(self.dir / "coordinator.json") or {}
        out["object_check"] = coord.get("object_check")
        out["hosts"] = [
            {"name": h.name, "role": h.role, "netns": self.hosts[h.name].netns,
             "address": self.hosts[h.name].address, "clock_offset_s": h.clock_offset_s,
             "commands": self.ran[h.name],
             "runs_under": self.lan.command(self.hosts[h.name], [])}
            for h in self.plan
        ]  # fmt: skip
        out["calibration"] = {
            name: {"tool_offset": off,
                   "reference": list(world.agent_params(self.scenario, self.layout,
                                                        self.scenario.robot(name)).tool_offset)}
            for name, off in self.calibration.items()
        }  # fmt: skip
        return out


def _check_robot_bus(scenario: Scenario, robot_bus: str, profile_phases: bool) -> None:
    """ConfigError when ``scenario`` cannot be rehearsed on ``robot_bus`` as asked."""
    body = has_body(robot_bus)
    if profile_phases and not body:
        raise ConfigError("phase profiling needs the robots' own agent command: "
                          "--robot-bus ethercat or can")  # fmt: skip
    if robot_bus == "ethercat" and world.can_faults(scenario).per_frame:
        raise ConfigError(f"scenario {scenario.name!r} drops, delays or garbles CAN frames: "
                          "the EtherCAT chain carries none; rehearse it with --robot-bus can "
                          "or in-process")  # fmt: skip
    injected = sorted({f.kind for f in scenario.faults if f.kind == "nan_report"})
    if body and injected:  # the robot's own agent command injects nothing
        raise ConfigError(f"scenario fault {injected[0]!r} is injected by the process demo's "
                          "agent process: rehearse it with --robot-bus in-process")  # fmt: skip


def run_rehearsal(scenario: Scenario, args: argparse.Namespace) -> dict[str, Any]:
    """``rehearse``: namespaces, run, always clean up, return the results.

    Raises NotPermittedError before anything is made when namespaces are not permitted."""
    netns.check_permitted()
    netns.remove_stale()
    lan = netns.Lan()
    demo: Rehearsal | None = None

    def on_term(_signum: int, _frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    ok = False
    try:
        lan.open()
        misses = getattr(args, "max_misses", None) or MAX_CONSECUTIVE_MISSES
        demo = Rehearsal(scenario, lan, skew_s=args.clock_skew, seed=args.seed,
                         progress=None if args.quiet else sys.stderr,
                         workdir=getattr(args, "workdir", None),
                         max_consecutive_misses=misses,
                         robot_bus=getattr(args, "robot_bus", "ethercat"),
                         profile_phases=getattr(args, "profile_phases", False))  # fmt: skip
        started = time.monotonic()
        demo.start()
        demo.run(args.duration)
        demo.wall_s = time.monotonic() - started
        results = demo.results()
        ok = not results["run"]["process_failures"]
        return results
    finally:
        signal.signal(signal.SIGTERM, previous)
        if demo is not None:
            demo.close(ok)
            if not ok:
                print(f"rehearse: logs kept in {demo.dir}", file=sys.stderr)
        lan.close()
