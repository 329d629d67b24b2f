"""One robot's body behind its EtherCAT chain: the robot of each ``youbot-hil rehearse``
robot host (``--robot-bus ethercat``, the default).

``python -m youbot_hil.tools.demo.processes.body --spec sim.json --interface ecat1
[--rt-priority 20]``

The process owns the robot's SimulatedYoubot and serves its EtherCAT chain (the youBot's
slaves, sim_backend.ethercat) on ``--interface``: the chain's joint firmware *are* the
simulator's controllers (``build_chain(..., controllers=...)``), so what the agent's
EthercatTransport (pysoem, in ``youbot-hil agent`` on the other end of the veth) commands
moves the simulated robot. One thread does all of it: the serving thread answers a frame,
runs the controllers, then (``EthercatServer.after_service``) the world: it integrates the
base pose (``SimulatedYoubot.step``), sends the truth and records. No second thread shares
the interpreter lock with the one that must answer within the master's 0.5 ms; the pose
always follows the wheels the chain turned.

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
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from youbot_hil.common.threads import freeze_heap
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.mecanum import Pose2D
from youbot_hil.sim_backend.ethercat import ChainSpec, EmulatedChain, EthercatServer, build_chain
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.cli.agent import decode_status
from youbot_hil.tools.demo.processes.agent import GroundTruth

IDLE_S = 0.004  # truth period while no agent tick arrives [s] (the agent's arm period)
FLUSH_AFTER_S = 0.2  # samples are flushed after this long without an agent tick [s]


def make_sim(spec: dict[str, Any], now: float) -> SimulatedYoubot:
    """The robot of ``spec`` (base pose, arm angles, seed); its CAN bus stays unused."""
    x, y, yaw = spec["base_pose"]
    return SimulatedYoubot(open_bus(f"virtual:body-{spec['name']}"), arm_angles=spec["arm"],
                           base_pose=Pose2D(x, y, yaw), seed=int(spec.get("seed", 0)),
                           now=now, owns_bus=True)  # fmt: skip


def chain_of(sim: SimulatedYoubot) -> EmulatedChain:
    """The youBot chain (base, one arm, power boards) whose firmware is ``sim``'s."""
    return EmulatedChain(build_chain(ChainSpec(), controllers={n: sim.controller(n)
                                                               for n in sim.nodes}))  # fmt: skip


class World:
    """The robot's world, run by the serving thread after each frame's firmware
    (:meth:`step`): the agent's status datagrams (one per arm tick) each give a truth, a
    sample on a base tick and the status; without them, the truth every IDLE_S."""

    def __init__(self, sim: SimulatedYoubot, truth: GroundTruth, views: socket.socket,
                 now: float) -> None:  # fmt: skip
        self.sim = sim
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
            self.sim.step(now)
            self.truth.tick(*view)
            self.last_view, self.last_truth, self.flushed, took = now, now, False, True
        if took or now - self.last_truth < IDLE_S:
            return
        self.sim.step(now)
        self.truth.send_truth(now)
        self.last_truth = now
        if not self.flushed and now - self.last_view > FLUSH_AFTER_S:
            self.truth.flush()
            self.flushed = True


def serve(spec: dict[str, Any], interface: str, rt_priority: int = 0) -> int:
    """Serve until SIGTERM/SIGINT; 2 when the EtherCAT server failed, else 0."""
    now = time.monotonic()
    sim = make_sim(spec, now)
    chain = chain_of(sim)
    truth = GroundTruth(sim, spec, str(spec["name"]), int(spec["agent_id"]))
    views = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    views.bind((str(spec["body"][0]), int(spec["body"][1])))
    views.setblocking(False)
    world = World(sim, truth, views, now)
    server = EthercatServer(interface, chain, rt_priority=rt_priority,
                            after_service=world.step)  # fmt: skip
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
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
    ap = argparse.ArgumentParser(description="one robot's body behind its EtherCAT chain")
    ap.add_argument("--spec", type=Path, required=True, help="simulated robot spec (JSON)")
    ap.add_argument("--interface", required=True, help="serve the chain on this interface")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: none)")
    args = ap.parse_args(argv)
    spec = json.loads(args.spec.read_text(encoding="utf-8"))
    return serve(spec, args.interface, args.rt_priority)


if __name__ == "__main__":
    raise SystemExit(main())
