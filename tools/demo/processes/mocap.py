"""The simulated Motive as its own process, for ``youbot-hil demo --processes``.

``python -m youbot_hil.tools.demo.processes.mocap --spec mocap.json`` serves a SimMocapServer over
NatNet on 127.0.0.1 (unicast; command port from the spec, 0 = ephemeral) on the wall clock. The
bodies' ground truth arrives on a second UDP socket from the agent processes
(youbot_hil.tools.demo.truth: "the cameras see the robot"). Prints one line ``mocap command
HOST:PORT truth HOST:PORT`` once serving, then runs until SIGTERM/SIGINT or its parent dies.

Spec (JSON): ``bodies`` [{id, name, x, y, yaw} or {id, name, pose: world x, y, z, qx, qy,
qz, qw}], ``config`` (SimMocapConfig fields),
``command_port``, ``truth_port``; optionally ``host`` (the address both sockets bind,
default 127.0.0.1), ``multicast_group`` and ``data_port`` (frames go to that group out of
``host``'s interface instead of unicast to each client; ``youbot-hil rehearse``).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import MocapError
from youbot_hil.common.threads import freeze_heap
from youbot_hil.mocap.transform import Quat, Vec3
from youbot_hil.sim_backend.mocap_server import (
    SimBody,
    SimMocapConfig,
    SimMocapServer,
    SimMocapSocketServer,
)
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.truth import HELD_MAGIC, HeldObject, decode_held, decode_truth


class TruthInbox:
    """The latest true pose of every body, from the truth socket (drained on each capture)."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.latest: dict[int, tuple[Vec3, Quat]] = {}
        # object body id -> robot id -> where that robot holds it (world frame)
        self.held: dict[int, dict[int, tuple[Vec3, Quat]]] = {}
        self.received = 0
        self.rejected = 0

    def drain(self) -> None:
        """Take every waiting sample."""
        while True:
            try:
                data = self.sock.recv(128)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                if data[:4] == HELD_MAGIC:
                    self._take_held(decode_held(data))
                else:
                    s = decode_truth(data)
                    self.latest[s.body_id] = world.body_pose(s.x, s.y, s.yaw)
            except MocapError:
                self.rejected += 1
                continue
            self.received += 1

    def _take_held(self, h: HeldObject) -> None:
        """The object sits between the grasps: the mean of the robots' latest (Motive frame)."""
        grasps = self.held.setdefault(h.body_id, {})
        grasps[h.robot_id] = (h.position, h.quaternion)
        positions = np.array([g[0] for g in grasps.values()])
        quats = np.array([g[1] for g in grasps.values()])
        quats[np.sum(quats * quats[0], axis=1) < 0] *= -1.0  # one hemisphere
        q = quats.mean(axis=0)
        q /= np.linalg.norm(q)
        p = positions.mean(axis=0)
        self.latest[h.body_id] = world.MOCAP_TRANSFORM.inverse_apply(
            (float(p[0]), float(p[1]), float(p[2])),
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        )

    def source(self, _t: float) -> dict[int, tuple[Vec3, Quat]]:
        """The pose source of the simulated Motive."""
        self.drain()
        return dict(self.latest)


def serve(spec: dict[str, Any]) -> int:
    """Serve until signalled; returns the exit code."""
    clock = WallClock()
    bodies = []
    for b in spec["bodies"]:
        if "pose" in b:  # a full world pose (x, y, z, qx, qy, qz, qw) [m], e.g. the object
            v = [float(x) for x in b["pose"]]
            p, q = world.MOCAP_TRANSFORM.inverse_apply((v[0], v[1], v[2]), (v[3], v[4], v[5], v[6]))
        else:
            p, q = world.body_pose(b["x"], b["y"], b["yaw"])
        bodies.append(SimBody(int(b["id"]), str(b["name"]), p, q))
    address = str(spec.get("host", "127.0.0.1"))
    inbox = TruthInbox(address, int(spec.get("truth_port", 0)))
    server = SimMocapServer(
        bodies, clock, SimMocapConfig(**spec.get("config", {})), pose_source=inbox.source
    )
    group = spec.get("multicast_group")
    sock = SimMocapSocketServer(
        server,
        address,
        int(spec.get("command_port", 0)),
        int(spec.get("data_port", 0)),
        multicast_group=None if group is None else str(group),
    )
    stop: list[int] = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _f: stop.append(signum))
    parent = os.getppid()
    host, port = sock.command_address
    print(f"mocap command {host}:{port} truth {address}:{inbox.sock.getsockname()[1]}", flush=True)
    period = 1.0 / server.config.rate_hz
    freeze_heap()  # as Motive's own stream: no collection pause over the start-up objects
    try:
        while not stop and os.getppid() == parent:
            with_truth = select.select([inbox.sock], [], [], 0.0)[0]
            if with_truth:
                inbox.drain()
            sock.serve_once(min(period / 2, 0.005))
    finally:
        sock.close()
        inbox.sock.close()
    print(
        f"frames {server.frames_captured}, sent {sock.datagrams_sent}, "
        f"truth {inbox.received} (rejected {inbox.rejected})",
        flush=True,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spec", type=Path, required=True)
    args = ap.parse_args(argv)
    return serve(json.loads(args.spec.read_text(encoding="utf-8")))


if __name__ == "__main__":
    raise SystemExit(main())
