"""The NatNet client: mapping, transform, tracking, latency, staleness, sockets."""

from __future__ import annotations

import math
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.clock import VirtualClock, WallClock
from youbot_hil.common.errors import ConfigError, MocapError, MocapTimeout
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
from youbot_hil.mocap.natnet import (
    ConnectRequest,
    FrameOfData,
    MessageId,
    RigidBody,
    Version,
    encode_connect,
    encode_empty,
    encode_frame_packet,
)
from youbot_hil.mocap.transform import (
    MocapTransform,
    quat_from_axis_angle,
    quat_from_yaw,
    wrap_angle,
    yaw_of,
)
from youbot_hil.sim_backend.mocap_server import (
    SimBody,
    SimMocapConfig,
    SimMocapServer,
    SimMocapSocketServer,
)

Y_AXIS = (0.0, 1.0, 0.0)


def in_process(
    bodies: tuple[BodyMapping, ...] = (BodyMapping("a", 1), BodyMapping("b", name="robot_b")),
    latency: float = 0.01,
) -> tuple[NatNetClient, SimMocapServer, VirtualClock]:
    clock = VirtualClock()
    server = SimMocapServer(
        [SimBody(1, "robot_a", (1.0, 0.2, -2.0)), SimBody(2, "robot_b", (3.0, 0.2, 0.0))],
        clock,
        SimMocapConfig(latency=latency),
    )
    config = ClientConfig(
        multicast_group=None, bodies=bodies, network_latency=0.0, transform=MocapTransform.y_up()
    )  # these tests stream Motive's own default, y up
    client = NatNetClient(config, clock)
    for reply in server.handle_command(encode_connect(ConnectRequest()), "c"):
        client.handle_datagram(reply, clock.now())
    for reply in server.handle_command(encode_empty(MessageId.REQUEST_MODELDEF), "c"):
        client.handle_datagram(reply, clock.now())
    return client, server, clock


def pump(client: NatNetClient, server: SimMocapServer, clock: VirtualClock, seconds: float) -> int:
    n = 0
    for _ in range(round(seconds / 0.001)):
        clock.advance(0.001)
        for packet in server.step():
            n += len(client.handle_datagram(packet, clock.now()))
    return n


def test_y_up_bodies_become_z_up_world_poses_by_id_and_by_name() -> None:
    client, server, clock = in_process()
    # yaw 30 degrees about Motive's up axis (y)
    server.set_pose(2, (3.0, 0.2, 0.0), quat_from_axis_angle(Y_AXIS, math.radians(30)))
    assert pump(client, server, clock, 0.1) > 0
    a, b = client.latest("a"), client.latest("b")
    assert a is not None and b is not None
    assert a.position == pytest.approx((1.0, 2.0, 0.2), abs=1e-6)
    assert a.yaw == pytest.approx(0.0, abs=1e-6)
    assert b.rigid_body_id == 2 and b.yaw == pytest.approx(math.radians(30), abs=1e-6)
    assert client.stats.per_robot["a"] == client.stats.per_robot["b"] > 5


def test_latency_and_capture_time_from_the_stamps() -> None:
    client, server, clock = in_process(latency=0.015)
    pump(client, server, clock, 0.2)
    pose = client.latest("a")
    assert pose is not None
    assert pose.latency == pytest.approx(0.015, abs=1e-6)
    assert pose.capture_time == pytest.approx(pose.received_at - 0.015)
    assert client.latency_estimate == pytest.approx(0.015, abs=1e-6)


def test_tracking_invalid_is_honoured_and_goes_stale() -> None:
    client, server, clock = in_process()
    pump(client, server, clock, 0.1)
    server.set_tracked(1, False)
    pump(client, server, clock, 0.02)  # frames captured before, still in flight, arrive
    before = client.latest("a")
    pump(client, server, clock, 0.2)
    assert client.latest("a") == before  # no update from untracked frames
    assert client.stats.untracked > 10
    status = client.status("a")
    assert status.stale and status.age is not None and status.age > 0.1
    with pytest.raises(MocapTimeout, match="stale"):
        client.fresh_pose("a")
    assert not client.status("b").stale and client.fresh_pose("b").robot == "b"


def test_never_seen_robot_is_stale_and_unknown_robot_is_an_error() -> None:
    client, *_ = in_process()
    assert client.status("a").stale and client.status("a").age is None
    with pytest.raises(MocapTimeout, match="never received"):
        client.fresh_pose("a")
    with pytest.raises(MocapError, match="unknown robot"):
        client.latest("c")


def test_frames_before_server_info_are_dropped() -> None:
    clock = VirtualClock()
    client = NatNetClient(ClientConfig(bodies=(BodyMapping("a", 1),)), clock)
    frame = FrameOfData(1, (RigidBody(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),))
    assert client.handle_datagram(encode_frame_packet(frame), 0.0) == []
    assert client.stats.dropped_before_server_info == 1
    versioned = NatNetClient(
        ClientConfig(bodies=(BodyMapping("a", 1),), natnet_version=Version(3, 1)), clock
    )
    assert len(versioned.handle_datagram(encode_frame_packet(frame, Version(3, 1)), 0.0)) == 1


def test_bad_datagrams_reorders_and_gaps_are_counted_not_raised() -> None:
    client, *_ = in_process()
    assert client.handle_datagram(b"\x07\x00\xff\xff\x00", 0.0) == []
    assert client.stats.decode_errors == 1 and "truncated" in client.stats.last_error

    def frame(n: int, q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> bytes:
        return encode_frame_packet(FrameOfData(n, (RigidBody(1, (0.0, 0.0, 0.0), q),)))

    assert len(client.handle_datagram(frame(5010), 1.0)) == 1
    assert client.handle_datagram(frame(5009), 1.0) == []
    assert client.stats.out_of_order == 1
    assert len(client.handle_datagram(frame(5015), 1.0)) == 1
    assert client.stats.missed_frames == 4
    assert client.handle_datagram(frame(5016, (math.nan, 0.0, 0.0, 1.0)), 1.0) == []
    assert client.handle_datagram(frame(5017, (0.0, 0.0, 0.0, 2.0)), 1.0) == []
    assert client.stats.invalid_poses == 2
    # far behind (Motive restarted): the new numbering is taken after RESYNC_FRAMES frames
    # and the old numbering silent (RESYNC_SILENCE)
    assert client.handle_datagram(frame(3), 2.0) == []
    assert client.handle_datagram(frame(4), 2.0) == []
    assert len(client.handle_datagram(frame(5), 2.0)) == 1
    assert client.stats.frame_jumps == 3 and client.stats.renumbered == 1


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(*[st.floats(-50, 50)] * 3),
    st.floats(-math.pi, math.pi),
    st.tuples(*[st.floats(-10, 10)] * 3),
)
def test_transform_round_trip_and_yaw(
    p: tuple[float, float, float], angle: float, t: tuple[float, float, float]
) -> None:
    transform = MocapTransform.y_up(t)
    q = quat_from_axis_angle(Y_AXIS, angle)
    world_p, world_q = transform.apply(p, q)
    assert world_p == pytest.approx((p[0] + t[0], -p[2] + t[1], p[1] + t[2]), abs=1e-9)
    assert wrap_angle(yaw_of(world_q) - angle) == pytest.approx(0.0, abs=1e-6)
    back_p, back_q = transform.inverse_apply(world_p, world_q)
    assert back_p == pytest.approx(p, abs=1e-9)
    assert abs(sum(a * b for a, b in zip(back_q, q, strict=True))) == pytest.approx(1.0)
    assert yaw_of(quat_from_yaw(angle / 2)) == pytest.approx(angle / 2, abs=1e-9)


def test_config_from_toml_table() -> None:
    config = ClientConfig.from_mapping(
        {
            "server_address": "10.0.0.5",
            "unicast": True,
            "command_port": 1610,
            "bodies": [{"robot": "youbot_a", "id": 3}, {"robot": "youbot_b", "name": "yb_b"}],
            "transform": {"up": "z", "translation": [1.0, 0.0, 0.0], "scale": 0.001},
            "natnet_version": "3.1",
        }
    )
    assert config.unicast and config.command_port == 1610 and config.data_port == 1511
    assert config.bodies[1] == BodyMapping("youbot_b", name="yb_b")
    assert config.transform.apply((1000.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))[0] == (2.0, 0.0, 0.0)
    assert config.natnet_version == Version(3, 1)
    assert ClientConfig().multicast_group == "239.255.42.99"


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"server_address": "motive"}, "IPv4"),
        ({"multicast_group": "10.0.0.1"}, "not a multicast"),
        ({"command_port": 70000}, "command_port"),
        ({"stale_after": -1.0}, "stale_after"),
        ({"bodies": [{"robot": "a"}]}, "exactly one"),
        ({"bodies": [{"robot": "a", "id": 1}, {"robot": "a", "id": 2}]}, "twice"),
        ({"transform": {"up": "x"}}, "up = 'x': expected one of"),
        ({"transform": {"rotation": [0, 0, 0, 0]}}, "no direction"),
        ({"colour": "blue"}, "unknown key 'colour'"),
    ],
)
def test_config_errors(table: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ClientConfig.from_mapping(table)


def test_unicast_over_loopback_sockets() -> None:
    server = SimMocapServer(
        [SimBody(5, "robot_a", (0.5, 0.3, -1.0))], WallClock(), SimMocapConfig(rate_hz=200.0)
    )
    with SimMocapSocketServer(server, "127.0.0.1", 0, 0) as sockets:
        _, port = sockets.command_address
        config = ClientConfig(
            multicast_group=None, command_port=port, bodies=(BodyMapping("a", name="robot_a"),),
            keepalive_period=0.05, transform=MocapTransform.y_up(),
        )  # fmt: skip
        with NatNetClient(config, WallClock()) as client:
            info = client.connect(timeout=5.0)
            assert info.natnet_version == Version(4, 1, 0, 0)
            deadline = time.monotonic() + 5.0
            while client.stats.per_robot.get("a", 0) < 20 and time.monotonic() < deadline:
                client.poll(0.05)
            pose = client.fresh_pose("a")
            assert pose.position == pytest.approx((0.5, 1.0, 0.3), abs=1e-6)
            assert pose.latency == pytest.approx(0.005 + config.network_latency)
        assert client.stats.decode_errors == 0


def test_connect_times_out_without_server() -> None:
    config = ClientConfig(multicast_group=None, command_port=9)  # discard port: no answer
    with (
        NatNetClient(config, WallClock()) as client,
        pytest.raises(MocapTimeout, match="server info"),
    ):
        client.connect(timeout=0.2)


def test_connect_repeats_its_request_until_motive_listens() -> None:
    """Motive starts after the client asked (the first NAT_CONNECT is lost on a closed
    port): the request is repeated while connect() waits, so the client connects."""
    import socket
    import threading

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    server = SimMocapServer([SimBody(5, "robot_a", (0.5, 0.3, -1.0))], WallClock())
    started: list[SimMocapSocketServer] = []
    stop = threading.Event()

    def late_motive() -> None:
        time.sleep(0.7)  # longer than one retry period: the first request found nobody
        with SimMocapSocketServer(server, "127.0.0.1", port, 0) as sockets:
            started.append(sockets)
            while not stop.is_set():
                sockets.serve_once(0.01)

    thread = threading.Thread(target=late_motive, daemon=True)
    thread.start()
    config = ClientConfig(multicast_group=None, command_port=port)
    try:
        with NatNetClient(config, WallClock()) as client:
            info = client.connect(timeout=10.0)
            assert info.natnet_version == Version(4, 1, 0, 0) and started
    finally:
        stop.set()
        thread.join(5.0)


def _connected_over_loopback(
    every_frame: bool,
) -> tuple[NatNetClient, socket.socket, tuple[str, int]]:
    """A client connected to a stand-in Motive socket in this thread (the replies of
    SimMocapServer); returns the client, the Motive socket and the client's address."""
    motive = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    motive.bind(("127.0.0.1", 0))
    server = SimMocapServer([SimBody(1, "robot_a", (0.0, 0.0, 0.0))], VirtualClock())
    config = ClientConfig(
        multicast_group=None, command_port=motive.getsockname()[1],
        bodies=(BodyMapping("a", 1),), transform=MocapTransform.y_up(),
    )  # fmt: skip
    client = NatNetClient(config, WallClock())
    client.every_frame = every_frame
    client.open()
    client.resync()  # NAT_CONNECT to the stand-in
    motive.settimeout(5.0)
    request, peer = motive.recvfrom(65536)
    for reply in server.handle_command(request, peer):
        motive.sendto(reply, peer)
    deadline = time.monotonic() + 5.0
    while client.version is None and time.monotonic() < deadline:
        client.poll(0.05)
    assert client.version is not None
    return client, motive, peer


@pytest.mark.parametrize("every_frame", [False, True])
def test_a_backlog_is_cleared_in_one_poll_decoding_only_the_newest_frame(
    every_frame: bool,
) -> None:
    """Frames that queued while the loop was busy: one poll takes them all; by default only
    the newest is decoded (its pose is the one a controller needs), the others are counted
    superseded and their numbers still checked, so no gap or reordering goes unseen."""
    client, motive, peer = _connected_over_loopback(every_frame)
    try:
        for n in range(100, 160):
            body = RigidBody(1, (0.001 * n, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            motive.sendto(encode_frame_packet(FrameOfData(n, (body,))), peer)
        time.sleep(0.05)  # all 60 datagrams are in the client's socket
        poses = client.poll(0.0)
        assert [p.frame_number for p in poses] == (list(range(100, 160)) if every_frame else [159])
        assert client.stats.superseded == (0 if every_frame else 59)
        assert client.stats.missed_frames == 0 and client.stats.decode_errors == 0
        assert client.fresh_pose("a").position[0] == pytest.approx(0.159)
        # a gap and a frame from the past, both behind a newer frame: still counted
        for n in (165, 150, 166):
            body = RigidBody(1, (0.001 * n, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            motive.sendto(encode_frame_packet(FrameOfData(n, (body,))), peer)
        time.sleep(0.05)
        assert [p.frame_number for p in client.poll(0.0)] == ([165, 166] if every_frame else [166])
        assert client.stats.missed_frames == 5 and client.stats.out_of_order == 1
    finally:
        client.close()
        motive.close()
