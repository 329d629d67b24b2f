"""One robot's body behind its EtherCAT chain or its CAN bus: the robot of each
``youbot-hil rehearse`` robot host (``--robot-bus ethercat``, the default, or ``can``).

``python -m youbot_hil.tools.demo.processes.body --spec sim.json --interface ecat1
[--rt-priority 20]`` or ``... --spec sim.json --can udp_multicast:239.74.163.2``

The process owns the robot's SimulatedYoubot and serves its EtherCAT chain (the youBot's
slaves, sim_backend.ethercat) on ``--interface``: the chain's joint firmware *are* the
simulator's controllers (``build_chain(..., controllers=...)``), so what the agent's
EthercatTransport (pysoem, in ``youbot-hil agent`` on the other end of the veth) commands
moves the simulated robot. One thread does all of it: the serving thread answers a frame,
runs the controllers, then (``EthercatServer.after_service``) the world: it integrates the
base pose (``SimulatedYoubot.step``), sends the truth and records. No second thread shares
the interpreter lock with the one that must answer within the master's 0.5 ms; the pose
always follows the wheels the chain turned.

With ``--can URL`` the robot's motor controllers answer on that python-can bus instead (the
simulator's own CAN firmware, ``SimulatedYoubot``): in the rehearsal a udp_multicast group
routed to the robot host's loopback, so the frames never leave the host (``--base-can``:
the wheels on a second bus, as the robot config's ``base_bus``). One thread again:
it waits for a frame or a status datagram (``select``), then steps the simulator to the
wall clock (every queued frame answered, the pose integrated) and runs the world.

What the world sees comes from here, as SimHost does it in the process demo's agent process
(tools/demo/processes/agent.py: :class:`GroundTruth`): the MoCap truth datagram every IDLE_S,
where the gripper holds the object and a sample every base tick, the status datagram. The
agent's own state (for the samples and the status) comes from the agent's
``--status-to`` datagram on ``spec["body"]`` (one per base tick, tools/cli/agent.py:
``encode_status``).

Prints ``body NAME: ... ready`` once serving; SIGTERM/SIGINT stop it (samples flushed).
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

import can

from youbot_hil.common.errors import YoubotHilError
from youbot_hil.common.threads import freeze_heap, set_thread_fifo
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.mecanum import Pose2D
from youbot_hil.sim_backend.ethercat import ChainSpec, EmulatedChain, EthercatServer, build_chain
from youbot_hil.sim_backend.faults import FaultConfig
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.cli.agent import decode_status
from youbot_hil.tools.demo.processes.agent import GroundTruth

IDLE_S = 0.004  # truth period while no agent tick arrives [s] (the agent's arm period)
FLUSH_AFTER_S = 0.2  # samples are flushed after this long without an agent tick [s]


def make_sim(spec: dict[str, Any], now: float, bus: can.BusABC | None = None,
             base_bus: can.BusABC | None = None) -> SimulatedYoubot:  # fmt: skip
    """The robot of ``spec`` (base pose, arm angles, seed) on ``bus`` (and the wheels on
    ``base_bus`` when given; it owns both), its frames faulted as the spec's ``can_faults``
    say (the scenario's CAN noise); default a private virtual bus that stays unused (the
    EtherCAT chain carries the firmware, no CAN fault applies)."""
    x, y, yaw = spec["base_pose"]
    faults = FaultConfig(**spec.get("can_faults", {})) if bus is not None else None
    if bus is None:
        bus = open_bus(f"virtual:body-{spec['name']}")
    return SimulatedYoubot(bus, base_bus=base_bus, arm_angles=spec["arm"],
                           base_pose=Pose2D(x, y, yaw), seed=int(spec.get("seed", 0)),
                           faults=faults, now=now, owns_bus=True)  # fmt: skip


def chain_of(sim: SimulatedYoubot) -> EmulatedChain:
    """The youBot chain (base, one arm, power boards) whose firmware is ``sim``'s."""
    return EmulatedChain(build_chain(ChainSpec(), controllers={n: sim.controller(n)
                                                               for n in sim.nodes}))  # fmt: skip


class World:
    """The robot's world, run by the serving thread after each frame's firmware
    (:meth:`step`): the agent's status datagrams (one per arm tick) each give a truth, a
    sample on a base tick and the status; without them, the truth every IDLE_S.

    ``steps_sim``: step the simulator to ``now`` before each truth (the EtherCAT body,
    whose chain runs only the firmware); False when the caller stepped it to ``now`` just
    before (the CAN body's loop)."""

    def __init__(self, sim: SimulatedYoubot, truth: GroundTruth, views: socket.socket,
                 now: float, steps_sim: bool = True) -> None:  # fmt: skip
        self.sim = sim
        self.steps_sim = steps_sim
        self.truth = truth
        self.views = views
        self.last_view = now
        self.last_truth = now
        self.flushed = True

    def step(self, now: float) -> None:
        """Take the waiting status datagrams; the idle truth when due."""
        took = False
        while True:
            try:
                data = self.views.recv(512)
            except (BlockingIOError, InterruptedError):
                break
            try:
                view = decode_status(data)
            except ValueError:
                continue  # not the agent's status datagram: nothing recorded from it
            if self.steps_sim:
                self.sim.step(now)
            self.truth.tick(*view)
            self.last_view, self.last_truth, self.flushed, took = now, now, False, True
        if took or now - self.last_truth < IDLE_S:
            return
        if self.steps_sim:
            self.sim.step(now)
        self.truth.send_truth(now)
        self.last_truth = now
        if not self.flushed and now - self.last_view > FLUSH_AFTER_S:
            self.truth.flush()
            self.flushed = True


def _on_signals(stop: threading.Event) -> None:
    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)


def _views(spec: dict[str, Any]) -> socket.socket:
    """The socket of the agent's status datagrams (``spec["body"]``), non-blocking."""
    views = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    views.bind((str(spec["body"][0]), int(spec["body"][1])))
    views.setblocking(False)
    return views


def serve_can(spec: dict[str, Any], url: str, rt_priority: int = 0,
              base_url: str | None = None) -> int:  # fmt: skip
    """Serve the robot's controllers on the python-can bus ``url`` (the wheels on
    ``base_url`` when given) until SIGTERM/SIGINT; 2 when a bus failed, else 0."""
    now = time.monotonic()
    buses: list[can.BusABC] = []
    try:
        for where in (url,) if base_url is None else (url, base_url):
            buses.append(open_bus(where))
    except YoubotHilError as exc:  # a malformed URL, or a bus that cannot be opened
        for bus in buses:
            bus.shutdown()
        print(f"body {spec['name']}: {exc}", file=sys.stderr, flush=True)
        return 2
    sim = make_sim(spec, now, *buses)
    truth = GroundTruth(sim, spec, str(spec["name"]), int(spec["agent_id"]))
    views = _views(spec)
    world = World(sim, truth, views, now, steps_sim=False)  # the loop below steps it
    stop = threading.Event()
    _on_signals(stop)
    error: BaseException | None = None
    freeze_heap()
    try:
        set_thread_fifo(rt_priority, f"body {spec['name']}")
        waits = [*(b.fileno() for b in buses), views.fileno()]
        where = url if base_url is None else f"{url} (wheels on {base_url})"
        print(f"body {spec['name']}: CAN controllers {','.join(map(str, sim.nodes))} on "
              f"{where}; ready", flush=True)  # fmt: skip
        while not stop.is_set():
            try:
                select.select(waits, [], [], IDLE_S)
            except InterruptedError:
                continue
            now = time.monotonic()
            sim.step(now)  # every frame queued on the bus answered
            world.step(now)
    except (OSError, ValueError) as exc:  # the bus or the socket failed under us
        error = exc
    finally:
        truth.close()
        views.close()
        sim.close()
    st = sim.stats
    print(f"body {spec['name']}: stopped; frames in {st.frames_in} out {st.frames_out} "
          f"decode errors {st.decode_errors} send errors {st.send_errors}", flush=True)  # fmt: skip
    if error is not None:
        print(f"body {spec['name']}: the CAN bus failed: {error!r}", file=sys.stderr, flush=True)
    return 2 if error is not None else 0


def serve(spec: dict[str, Any], interface: str, rt_priority: int = 0) -> int:
    """Serve until SIGTERM/SIGINT; 2 when the EtherCAT server failed, else 0."""
    now = time.monotonic()
    sim = make_sim(spec, now)
    chain = chain_of(sim)
    truth = GroundTruth(sim, spec, str(spec["name"]), int(spec["agent_id"]))
    views = _views(spec)
    world = World(sim, truth, views, now)
    server = EthercatServer(interface, chain, rt_priority=rt_priority,
                            after_service=world.step)  # fmt: skip
    stop = threading.Event()
    _on_signals(stop)
    freeze_heap()  # no collection pause over the start-up objects while serving
    try:
        with server:
            server.start()
            print(f"body {spec['name']}: EtherCAT chain of {len(chain.escs)} slaves on "
                  f"{interface}; ready", flush=True)  # fmt: skip
            while not stop.is_set() and server.error is None:
                stop.wait(0.2)  # the serving thread does the work
    finally:
        truth.close()  # after the serving thread stopped (the server's exit joined it)
        views.close()
        sim.close()
    print(f"body {spec['name']}: stopped; frames {chain.stats.answered}/{chain.stats.frames} "
          f"{server.latency.describe()}", flush=True)  # fmt: skip
    if server.error is not None:
        print(f"body {spec['name']}: the serving thread failed: {server.error!r}",
              file=sys.stderr, flush=True)  # fmt: skip
    return 2 if server.error is not None else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description="one robot's body behind its EtherCAT chain "
                                             "or its CAN bus")  # fmt: skip
    ap.add_argument("--spec", type=Path, required=True, help="simulated robot spec (JSON)")
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--interface", help="serve the EtherCAT chain on this interface")
    where.add_argument("--can", metavar="URL", help="answer on this python-can bus")
    ap.add_argument("--base-can", metavar="URL", default=None,
                    help="with --can: the wheels' own bus (default: --can)")  # fmt: skip
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: none)")
    args = ap.parse_args(argv)
    spec = json.loads(args.spec.read_text(encoding="utf-8"))
    if args.can:
        return serve_can(spec, args.can, args.rt_priority, args.base_can)
    if args.base_can:
        ap.error("--base-can needs --can")
    return serve(spec, args.interface, args.rt_priority)


if __name__ == "__main__":
    raise SystemExit(main())
