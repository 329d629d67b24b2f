"""One robot's body behind its EtherCAT chain: the robot of each ``youbot-hil rehearse``
robot host (``--robot-bus ethercat``, the default).

``python -m youbot_hil.tools.demo.processes.body --spec sim.json --interface ecat1
[--rt-priority 20]``

The process owns the robot's SimulatedYoubot and serves its EtherCAT chain (the youBot's
slaves, sim_backend.ethercat) on ``--interface``: the chain's joint firmware *are* the
simulator's controllers (``build_chain(..., controllers=...)``), so what the agent's
EthercatTransport (pysoem, in ``youbot-hil agent`` on the other end of the veth) commands
moves the simulated robot. The serving thread advances the controllers; the main thread
integrates the base pose (``SimulatedYoubot.step``) and records under the same lock, so the
pose always follows the wheels the chain turned.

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
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from youbot_hil.common.threads import freeze_heap
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.mecanum import Pose2D
from youbot_hil.sim_backend.ethercat import ChainSpec, EmulatedChain, EthercatServer, build_chain
from youbot_hil.sim_backend.ethercat.youbot_slaves import BuiltChain
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.demo.processes.agent import GroundTruth

IDLE_S = 0.004  # truth period while no agent tick arrives [s] (the agent's arm period)
FLUSH_AFTER_S = 0.2  # samples are flushed after this long without an agent tick [s]


class LockedChain(EmulatedChain):
    """An emulated chain whose frames and firmware run under ``lock`` (the body's lock:
    the pose integration and the recording take it too)."""

    def __init__(self, built: BuiltChain, lock: threading.Lock) -> None:
        super().__init__(built)
        self.lock = lock

    def process(self, buf: bytearray, size: int, now: float) -> bool:
        """As EmulatedChain, under the lock."""
        with self.lock:
            return super().process(buf, size, now)

    def service(self, now: float) -> None:
        """As EmulatedChain, under the lock."""
        with self.lock:
            super().service(now)


def make_sim(spec: dict[str, Any], now: float) -> SimulatedYoubot:
    """The robot of ``spec`` (base pose, arm angles, seed); its CAN bus stays unused."""
    x, y, yaw = spec["base_pose"]
    return SimulatedYoubot(open_bus(f"virtual:body-{spec['name']}"), arm_angles=spec["arm"],
                           base_pose=Pose2D(x, y, yaw), seed=int(spec.get("seed", 0)),
                           now=now, owns_bus=True)  # fmt: skip


def chain_of(sim: SimulatedYoubot, lock: threading.Lock) -> LockedChain:
    """The youBot chain (base, one arm, power boards) whose firmware is ``sim``'s."""
    built = build_chain(ChainSpec(), controllers={n: sim.controller(n) for n in sim.nodes})
    return LockedChain(built, lock)


def serve(spec: dict[str, Any], interface: str, rt_priority: int = 0) -> int:
    """Serve until SIGTERM/SIGINT; 2 when the EtherCAT server failed, else 0."""
    lock = threading.Lock()
    sim = make_sim(spec, time.monotonic())
    chain = chain_of(sim, lock)
    server = EthercatServer(interface, chain, rt_priority=rt_priority)
    truth = GroundTruth(sim, spec, str(spec["name"]), int(spec["agent_id"]))
    views = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    views.bind((str(spec["body"][0]), int(spec["body"][1])))
    views.setblocking(False)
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
            _loop(sim, truth, views, lock, server, stop)
    finally:
        with lock:
            truth.close()
        views.close()
        sim.close()
    print(f"body {spec['name']}: stopped; frames {chain.stats.answered}/{chain.stats.frames} "
          f"{server.latency.describe()}", flush=True)  # fmt: skip
    return 2 if server.error is not None else 0


def _loop(sim: SimulatedYoubot, truth: GroundTruth, views: socket.socket,
          lock: threading.Lock, server: EthercatServer, stop: threading.Event) -> None:  # fmt: skip
    last_view = time.monotonic()
    flushed = True
    while not stop.is_set() and server.error is None:
        ready, _, _ = select.select([views], [], [], IDLE_S)
        now = time.monotonic()
        if not ready:
            with lock:
                sim.step(now)
                truth.send_truth(now)
                if not flushed and now - last_view > FLUSH_AFTER_S:
                    truth.flush()
                    flushed = True
            continue
        while True:
            try:
                data = views.recv(512)
            except BlockingIOError:
                break
            try:
                doc = json.loads(data)
                view = (float(doc["t"]), bool(doc["slow"]), str(doc["state"]),
                        float(doc["act"]), int(doc["records"]))  # fmt: skip
            except (ValueError, KeyError, TypeError):
                continue  # not the agent's status datagram: nothing recorded from it
            with lock:
                sim.step(now)
                truth.tick(*view)
            last_view, flushed = now, False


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
