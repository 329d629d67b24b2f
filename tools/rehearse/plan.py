"""The deployment that ``youbot-hil rehearse`` builds: hosts, their commands and their files.

This is the one table of the rehearsal. Every host, the clock offset it runs on, the files
of the deployment folder it reads and the commands it runs (in order; each one's ``ready``
line or its exit says it is done) come from :func:`deployment`. The runner
(tools/rehearse/run.py) only materialises the files and starts the commands; the JSON's
``hosts`` is this table as it ran. When deploy/ and its machine-readable procedure give the
commands, this function reads them instead of the literals below.

Ports are the documented ones (each host has its own network namespace, so they never
collide): the coordinator listens on 47100, each agent on 47101, Motive's NatNet
command/data ports are 1510/1511 with frames on the multicast group 239.255.42.99 (on the
rehearsal bridge only).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

from youbot_hil.common.errors import ConfigError
from youbot_hil.tools.demo.scenario import Scenario

COORDINATOR_PORT = 47100  # docs: [agent] coordinator = "HOST:47100"
AGENT_PORT = 47101  # docs: [agent] listen = "0.0.0.0:47101" (here: the host's LAN address)
TRUTH_PORT = 47200  # the simulated cameras: simulator truth -> simulated Motive (no real twin)
OBJECT_RIGID_BODY_ID = 100  # Motive rigid body "object" ([group] object_rigid_body_id)
CALIBRATION_SAMPLES = 50  # MoCap frames averaged by `calibrate grasp` in the rehearsal
BODY_PORT = 47300  # ethercat: the body hears its agent's --status-to here (loopback)
MASTER_IF = "ecat0"  # --ethercat: the agent's EtherCAT NIC on its robot host
EMULATOR_IF = "ecat1"  # --ethercat: the emulated chain's end of the robot host's veth pair
ETHERCAT_RT_PRIORITY = 20  # SCHED_FIFO of the EtherCAT master thread and of the robot's body


@dataclass(frozen=True)
class Step:
    """One command on one host.

    Attributes:
        child: the process's name in logs and results.
        argv: ``python`` arguments; ``{dir}`` is the deployment folder.
        files: the deployment folder's files this command reads.
        ready: the stdout line prefix that says the process is up; "" for a command that
            runs to completion (it must exit 0), or for an agent (it reports READY).
        one_shot: the command runs to completion before the next step starts.
        phase: steps start phase by phase (0 services, 1 calibration, 2 agents), in host
            order within a phase.
    """

    child: str
    argv: tuple[str, ...]
    files: tuple[str, ...]
    ready: str = ""
    one_shot: bool = False
    phase: int = 0

    def command(self, folder: str) -> list[str]:
        """``argv`` with the deployment folder filled in."""
        return [a.replace("{dir}", folder) for a in self.argv]


@dataclass(frozen=True)
class HostPlan:
    """One computer of the deployment.

    Attributes:
        name: host name ("coordinator", "motive", "robot-a", ...).
        role: "coordinator", "mocap" or "robot".
        robot: the robot's name (robot hosts), else None.
        clock_offset_s: its monotonic (and boot) clock minus the machine's [s].
        steps: its commands, in order.
        cpus: the CPUs its processes run on (empty: any; see :func:`robot_cpus`).
    """

    name: str
    role: str
    robot: str | None
    clock_offset_s: float
    steps: tuple[Step, ...]
    cpus: tuple[int, ...] = ()


#: The least a host's monotonic clock may read when its processes start [s]: the kernel
#: refuses a time namespace whose clock would be negative (``unshare``: "Numerical result out
#: of range"), and a real computer's monotonic clock starts at zero at boot.
MIN_HOST_CLOCK_S = 10.0


def clock_offsets(n: int, skew_s: float) -> list[float]:
    """Host k of n runs ``skew_s * (k + 1) / n`` ahead of the machine, rounded to whole
    seconds (what ``unshare --monotonic`` takes) [s]: every host on its own clock, the last
    one ``skew_s`` off (negative: behind). :func:`bootable` makes them possible here."""
    if n < 1:
        raise ConfigError("a deployment needs at least one host")
    if not math.isfinite(skew_s):
        raise ConfigError(f"clock skew must be a finite number of seconds, got {skew_s}")
    return [float(round(skew_s * (k + 1) / n)) for k in range(n)]


def bootable(offsets: Sequence[float], now_s: float | None = None) -> list[float]:
    """``offsets`` [s] raised alike so that no host's clock reads below
    :data:`MIN_HOST_CLOCK_S`.

    A host cannot run further behind than the machine has been up: its clock would read
    less than zero. ``now_s`` is the machine's monotonic clock [s] (default: read it). When
    a negative skew would take a host below the minimum, every offset is raised by the same
    whole number of seconds: the hosts' clocks keep their differences, which is all that
    the protocol between them sees, and the slowest host starts at about
    ``MIN_HOST_CLOCK_S`` as if it had just booted."""
    now = time.monotonic() if now_s is None else now_s
    short = MIN_HOST_CLOCK_S - (now + min(offsets))
    lift = float(math.ceil(short)) if short > 0.0 else 0.0
    return [o + lift for o in offsets]


def robot_cpus(k: int, robots: int, available: Sequence[int] | None = None) -> tuple[int, ...]:
    """The CPUs of robot host ``k`` of ``robots``: with as many CPUs as robots or more, each
    robot host gets its own share (on a 2-core machine: robot a CPU 0, robot b CPU 1), as
    each real robot has its own onboard computer; its agent, its 1 kHz EtherCAT master and
    its emulated chain then compete with each other only, not with the other robot's.
    Fewer CPUs than robots: no pinning (empty). ``available``: default the CPUs this
    process may use."""
    cpus = sorted(os.sched_getaffinity(0)) if available is None else list(available)
    if robots < 1 or len(cpus) < robots:
        return ()
    share = len(cpus) // robots
    return tuple(cpus[k * share : (k + 1) * share])


ROBOT_BUSES = ("ethercat", "can", "in-process")
"""Each robot host's internal bus (``rehearse --robot-bus``): its emulated EtherCAT chain,
its CAN bus (udp_multicast on :data:`CAN_GROUP`, routed to the host's loopback), or the
simulated robot inside the agent's process."""
CAN_GROUP = "239.74.163.2"  # --robot-bus can: the arm's CAN bus (the host's loopback only)
CAN_URL = f"udp_multicast:{CAN_GROUP}"
BASE_CAN_GROUP = "239.74.163.3"  # --robot-bus can: the wheels' own CAN bus (loopback only)
BASE_CAN_URL = f"udp_multicast:{BASE_CAN_GROUP},port=43114"
"""Two buses, as a CAN robot with its arm on can0 and its wheels on can1 ([driver]
``base_bus``): udp_multicast has no kernel filter, so on one bus every process would
receive and unpack every frame of both devices (the base read would unpack five arm
ticks of traffic). Their own port too: Linux delivers a datagram to every socket bound to
its port that any socket of the host joined the group for."""


def has_body(bus: str) -> bool:
    """True when robot bus ``bus`` (:data:`ROBOT_BUSES`) puts each robot in a body process
    of its own host, driven by the robot's own agent command (``ethercat``, ``can``)."""
    return bus != "in-process"


def deployment(scenario: Scenario, skew_s: float, bus: str = "in-process") -> list[HostPlan]:
    """The hosts of ``scenario``'s deployment: coordinator, Motive, one per robot.

    ``bus`` (:data:`ROBOT_BUSES`): with ``ethercat`` each robot host first starts its body
    (the robot's emulated EtherCAT chain on its veth ``ecat1``, tools/demo/processes/body.py)
    and its agent drives it on ``ecat0``; with ``can`` the body answers on the host's CAN
    buses (:data:`CAN_URL`, the wheels on :data:`BASE_CAN_URL`) and the agent drives them
    there. Both run the robot's own agent command (``youbot-hil agent``); ``in-process``
    runs the process demo's agent process, the simulated robot inside it."""
    if bus not in ROBOT_BUSES:
        raise ConfigError(f"robot bus {bus!r}: expected one of {', '.join(ROBOT_BUSES)}")
    body = has_body(bus)
    n = 2 + len(scenario.robots)
    offsets = bootable(clock_offsets(n, skew_s))
    tools = ("-m", "youbot_hil.tools")
    hosts = [
        HostPlan("coordinator", "coordinator", None, offsets[0], (
            Step("coordinator", (*tools, "coordinator", "--config", "{dir}/coordinator.toml",
                                 "--summary", "{dir}/coordinator.json"),
                 ("coordinator.toml", "coordinator.key"), ready="listening on"),
        )),
        HostPlan("motive", "mocap", None, offsets[1], (
            Step("mocap", ("-m", "youbot_hil.tools.demo.processes.mocap", "--spec",
                           "{dir}/mocap.json"), ("mocap.json",), ready="mocap command"),
        )),
    ]  # fmt: skip
    for k, robot in enumerate(scenario.robots):
        toml = f"robot-{robot.name}.toml"
        calibrate = Step(
            f"calibrate-{robot.name}",
            (*tools, "calibrate", "grasp", "--config", f"{{dir}}/{toml}", "--object-id",
             str(OBJECT_RIGID_BODY_ID), "--samples", str(CALIBRATION_SAMPLES),
             "--joints", ",".join(f"{v!r}" for v in robot.arm), "--write"),
            (toml,), one_shot=True, phase=1,
        )  # fmt: skip
        if body:  # the robot's own command, as its systemd unit runs it
            agent = Step(
                robot.name,
                (*tools, "agent", "--config", f"{{dir}}/{toml}", "--summary",
                 f"{{dir}}/summary-{robot.name}.json", "--status-to",
                 f"127.0.0.1:{BODY_PORT}"),
                (toml, f"robot_{robot.name}.key"), phase=2,
            )  # fmt: skip
        else:  # the simulated robot inside the agent's process
            agent = Step(
                robot.name,
                ("-m", "youbot_hil.tools.demo.processes.agent", "--config", f"{{dir}}/{toml}",
                 "--spec", f"{{dir}}/sim-{robot.name}.json"),
                (toml, f"robot_{robot.name}.key", f"sim-{robot.name}.json"), phase=2,
            )  # fmt: skip
        steps: tuple[Step, ...] = (calibrate, agent)
        if body:
            # EtherCAT: the chain's serving thread above the loops (it must answer each
            # 1 kHz frame within 0.5 ms); CAN: the body's one thread at the loops' priority
            # (the parent's, as every process of the run), so it answers the agent's frames
            # when the agent's tick is done instead of preempting it at every frame
            where = (
                ("--interface", EMULATOR_IF, "--rt-priority", str(ETHERCAT_RT_PRIORITY))
                if bus == "ethercat"
                else ("--can", CAN_URL, "--base-can", BASE_CAN_URL)
            )
            body_step = Step(
                f"body-{robot.name}",
                ("-m", "youbot_hil.tools.demo.processes.body", "--spec",
                 f"{{dir}}/sim-{robot.name}.json", *where),
                (f"sim-{robot.name}.json",), ready=f"body {robot.name}:",
            )  # fmt: skip
            steps = (body_step, *steps)
        cpus = robot_cpus(k, len(scenario.robots)) if body else ()
        hosts.append(HostPlan(f"robot-{robot.name}", "robot", robot.name, offsets[2 + k],
                              steps, cpus))  # fmt: skip
    return hosts
