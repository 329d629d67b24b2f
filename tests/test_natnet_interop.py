"""An independent NatNet client (the ``natnet`` PyPI package) against our simulated Motive.

Unicast runs on loopback. Multicast runs only inside a private network namespace
that the test makes itself (``unshare --net``), never on the real network.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from youbot_hil.common.clock import WallClock
from youbot_hil.sim_backend.mocap_server import (
    SimBody,
    SimMocapConfig,
    SimMocapServer,
    SimMocapSocketServer,
)

natnet = pytest.importorskip("natnet")

ROOT = Path(__file__).resolve().parents[1]
BODIES = [
    SimBody(3, "youbot_a", (1.25, 0.125, -2.5), (0.0, 0.38268343, 0.0, 0.92387953)),
    SimBody(8, "youbot_b", (-0.5, 0.125, 0.75), (0.0, 0.0, 0.0, 1.0)),
]


def collect(client: object, seconds: float, want: int) -> tuple[list[object], list[object]]:
    frames: list[object] = []
    descriptions: list[object] = []
    client.on_data_frame_received_event.handlers.append(frames.append)  # type: ignore[attr-defined]
    client.on_data_description_received_event.handlers.append(descriptions.append)  # type: ignore[attr-defined]
    client.connect(timeout=5.0)  # type: ignore[attr-defined]
    client.request_modeldef()  # type: ignore[attr-defined]
    deadline = time.monotonic() + seconds
    while (len(frames) < want or not descriptions) and time.monotonic() < deadline:
        client.update_sync()  # type: ignore[attr-defined]
        time.sleep(0.005)
    return frames, descriptions


def test_natnet_package_receives_our_bodies_unicast() -> None:
    server = SimMocapServer(BODIES, WallClock(), SimMocapConfig(rate_hz=200.0))
    with SimMocapSocketServer(server, "127.0.0.1", 0, 0) as sockets:
        _, port = sockets.command_address
        client = natnet.NatNetClient(
            server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
            command_port=port, use_multicast=False,
        )  # fmt: skip
        try:
            frames, descriptions = collect(client, 10.0, 20)
            info = client.server_info
        finally:
            client.shutdown()
    assert info.application_name == "Motive"
    assert str(info.nat_net_protocol_version) == "4.1.0.0"
    assert len(frames) >= 20
    last = frames[-1]
    by_id = {rb.id_num: rb for rb in last.rigid_bodies}
    assert sorted(by_id) == [3, 8]
    for body in BODIES:
        rb = by_id[body.id]
        assert rb.pos == pytest.approx(body.position, abs=1e-6)
        assert rb.rot == pytest.approx(body.orientation, abs=1e-6)
        assert rb.tracking_valid
    numbers = [f.prefix.frame_number for f in frames]
    assert numbers == sorted(numbers)
    names = {d.name: d.id_num for d in descriptions[0].rigid_bodies}
    assert names == {"youbot_a": 3, "youbot_b": 8}


NETNS_SCRIPT = textwrap.dedent(
    """
    import json, time
    import natnet
    from youbot_hil.mocap.client import NatNetClient
    from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
    from youbot_hil.mocap.transform import MocapTransform
    from youbot_hil.sim_backend.mocap_server import (
        SimBody, SimMocapConfig, SimMocapServer, SimMocapSocketServer)
    from youbot_hil.common.clock import WallClock

    server = SimMocapServer([SimBody(3, "youbot_a", (1.25, 0.125, -2.5))], WallClock(),
                            SimMocapConfig(rate_hz=200.0))
    sockets = SimMocapSocketServer(server, "127.0.0.1", 1510, 1511, "239.255.42.99").start()
    out = {}
    y_up = MocapTransform.y_up()  # the simulated Motive streams its own default, y up
    ours = NatNetClient(ClientConfig(bodies=(BodyMapping("a", name="youbot_a"),),
                                     transform=y_up), WallClock())
    ours.connect(timeout=5.0)
    deadline = time.monotonic() + 5.0
    while ours.stats.per_robot.get("a", 0) < 20 and time.monotonic() < deadline:
        ours.poll(0.05)
    out["ours"] = list(ours.fresh_pose("a").position)
    ours.close()
    theirs = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                 use_multicast=True)
    frames = []
    theirs.on_data_frame_received_event.handlers.append(frames.append)
    theirs.connect(timeout=5.0)
    deadline = time.monotonic() + 5.0
    while len(frames) < 20 and time.monotonic() < deadline:
        theirs.update_sync()
        time.sleep(0.005)
    theirs.shutdown()
    out["theirs"] = list(frames[-1].rigid_bodies[0].pos) if frames else None
    out["frames"] = len(frames)
    sockets.stop()
    print(json.dumps(out))
    """
)


def _netns_available() -> str | None:
    if not shutil.which("unshare") or not shutil.which("ip"):
        return "needs unshare and ip (util-linux, iproute2)"
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        return f"cannot make a private network namespace: {probe.stderr.decode().strip()}"
    return None


def test_multicast_in_a_private_network_namespace() -> None:
    reason = _netns_available()
    if reason is not None:
        pytest.skip(reason)
    setup = 'ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec "$0" -c "$1"'
    result = subprocess.run(
        ["unshare", "--net", "sh", "-c", setup, sys.executable, NETNS_SCRIPT],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["ours"] == pytest.approx([1.25, 2.5, 0.125], abs=1e-6)  # y-up -> z-up world
    assert out["frames"] >= 20
    assert out["theirs"] == pytest.approx([1.25, 0.125, -2.5], abs=1e-6)  # as on the wire
