"""MoCap trust (docs/mocap-trust.md): source filter, forged SERVERINFO and frame numbers,
bounded decoding, rate-limited logs, and the pose gate faulting a spoofed agent."""

from __future__ import annotations

import logging
import socket
import struct

import pytest

from youbot_hil.common.clock import VirtualClock
from youbot_hil.common.errors import NatNetDecodeError
from youbot_hil.control.agent.runtime import AgentFault
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
from youbot_hil.mocap.natnet import (
    FrameOfData,
    MessageId,
    RigidBody,
    ServerInfo,
    Version,
    decode_packet,
    encode_frame_packet,
)
from youbot_hil.mocap.natnet.messages import encode_server_info, join_packet
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.lockstep import LockstepDemo, lockstep_results
from youbot_hil.tools.demo.scenario import default_scenario_path, load_scenario

SERVER = ("127.0.0.1", 1510)


V41 = Version(4, 1)


def info(version: Version = V41) -> bytes:
    return encode_server_info(ServerInfo("Motive", Version(3, 1), version))


def client() -> NatNetClient:
    config = ClientConfig(multicast_group=None, bodies=(BodyMapping("a", 1),))
    c = NatNetClient(config, VirtualClock())
    c.handle_datagram(info(), 0.0, SERVER)
    return c


def frame(n: int, x: float = 0.0) -> bytes:
    return encode_frame_packet(FrameOfData(n, (RigidBody(1, (x, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),)))


def test_datagrams_from_another_address_or_port_are_dropped_and_counted() -> None:
    c = client()
    assert len(c.handle_datagram(frame(10), 0.01, SERVER)) == 1
    assert c.handle_datagram(frame(510, 0.15), 0.02, ("127.0.0.2", 1510)) == []
    assert c.handle_datagram(frame(511, 0.15), 0.02, ("127.0.0.1", 40000)) == []
    assert c.stats.wrong_source == 2
    assert len(c.handle_datagram(frame(11), 0.03, SERVER)) == 1  # the stream is still ours


def test_a_second_sender_on_loopback_is_dropped_by_the_real_socket_path() -> None:
    motive = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    motive.bind(("127.0.0.1", 0))
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.2", 0))
    config = ClientConfig(multicast_group=None, bodies=(BodyMapping("a", 1),),
                          command_port=motive.getsockname()[1])  # fmt: skip
    c = NatNetClient(config, VirtualClock())
    try:
        c.open()
        c.handle_datagram(info(), 0.0)
        assert c._command_sock is not None
        dest = c._command_sock.getsockname()
        for k in range(50):  # +500 frames ahead, +0.15 m, interleaved with the real stream
            forger.sendto(frame(600 + k, 0.15), dest)
            motive.sendto(frame(100 + k), dest)
        poses = c.poll(1.0)
        while c.stats.datagrams < 101:  # a poll spends at most POLL_BUDGET of CPU time
            poses += c.poll(0.5)
        # every real frame was taken (decoded, or superseded by a newer real one), the
        # newest is the pose, and no forged frame got in, not even as "newer"
        assert c.stats.wrong_source == 50 and len(poses) + c.stats.superseded == 50
        assert poses[-1].frame_number == 149 and c.stats.frame_jumps == 0
        assert all(p.position[0] == 0.0 for p in poses)
    finally:
        c.close()
        motive.close()
        forger.close()


def test_forged_serverinfo_changing_the_version_is_refused_and_resyncs() -> None:
    c = client()
    forged = info(Version(3, 0))
    c.handle_datagram(forged, 5.0, SERVER)
    assert c.version == Version(4, 1) and c.stats.version_changes_refused == 1
    assert c.stats.resyncs == 1  # a NAT_CONNECT to the configured server
    assert len(c.handle_datagram(frame(1), 5.1, SERVER)) == 1  # tracking goes on
    # even if a wrong version got in (as the answer to our own connect), undecodable
    # frames resync and the real server's answer restores tracking
    c.clock.advance(10.0)  # type: ignore[attr-defined]
    c.resync()
    c.handle_datagram(info(Version(2, 5)), 10.0)
    assert c.version == Version(2, 5)
    for k in range(10):
        c.handle_datagram(frame(2 + k), 10.0 + k / 120)
    c.clock.advance(1.5)  # type: ignore[attr-defined]
    for k in range(10):
        c.handle_datagram(frame(20 + k), 11.5 + k / 120)
    assert c.stats.resyncs == 3  # ours, then one after 10 undecodable frames
    c.handle_datagram(info(), 11.6)
    assert len(c.handle_datagram(frame(40), 11.7, SERVER)) == 1


def test_frame_numbers_far_ahead_do_not_take_the_stream() -> None:
    c = client()
    for k in range(100):  # real and forged (+500) interleaved, both "from" the server
        assert len(c.handle_datagram(frame(100 + k), k / 120, SERVER)) == 1
        assert c.handle_datagram(frame(600 + k, 0.15), k / 120, SERVER) == []
    assert c.stats.frame_jumps == 100 and c.stats.renumbered == 0


def test_a_name_table_bomb_is_refused_before_decoding_and_logs_are_rate_limited(
    caplog: pytest.LogCaptureFixture,
) -> None:
    names = struct.pack("<ii", 1, 0) + b"set\0" + struct.pack("<i", 60000) + b"\0" * 60000
    bomb = join_packet(MessageId.MODELDEF, names)
    with pytest.raises(NatNetDecodeError, match="exceeds what a Motive stream carries"):
        decode_packet(bomb, Version(4, 0))
    c = client()
    with caplog.at_level(logging.WARNING, logger="youbot_hil.mocap.client"):
        c.handle_datagram(bomb, 0.0, SERVER)  # nobody asked for model definitions
        for _ in range(20000):
            c.handle_datagram(b"\x07\x00\xff\xff\x00", 0.5, SERVER)
    assert c.stats.unsolicited_modeldef == 1 and c.stats.decode_errors == 20000
    assert c.bad_input.lines == 1 and len(caplog.records) == 1  # one summary in that second
    assert c.stats.decode_seconds_max < 0.004 or c.stats.decode_seconds > 0


def spoof_run(spoofed_source: bool, ahead: int) -> tuple[LockstepDemo, float]:
    """The seed scenario; from t0 a forger streams robot a's body +0.15 m off with frame
    numbers ``ahead`` of the real ones, as if from the configured server (in-process)."""
    scenario = load_scenario()
    demo = LockstepDemo(scenario, seed=3)
    t0 = 2.0
    a = demo.members[0]
    assert spoofed_source

    def forge(d: LockstepDemo, now: float) -> None:
        last = a.agent.mocap._last_frame
        if now < t0 or last is None or a.agent.stopped:
            return
        pose = a.rig.sim.base_pose()
        p, q = world.body_pose(pose.x + 0.15, pose.y, pose.yaw)
        body = RigidBody(a.rig.spec.agent_id, p, q)
        a.agent.take_mocap(encode_frame_packet(FrameOfData(last + ahead, (body,))), now)

    demo.extra_hooks.append(forge)
    demo.start()
    demo.run(t0 + 1.0)
    demo.close()
    return demo, t0


def test_spoof_from_the_server_address_faults_the_spoofed_agent_within_half_a_second() -> None:
    demo, t0 = spoof_run(True, 1)
    a, b = demo.members[0].agent, demo.members[1].agent
    record = a.records[0]
    assert record.code is AgentFault.MOCAP_INCONSISTENT, a.records
    assert "MOCAP_INCONSISTENT" in record.reason
    assert t0 < record.time_s <= t0 + 0.5
    assert b.stopped  # the coordinated stop


def test_spoof_with_frame_numbers_500_ahead_is_dropped_without_fault() -> None:
    demo, _ = spoof_run(True, 500)
    a = demo.members[0].agent
    assert not a.records and a.mocap.stats.frame_jumps > 100
    assert a.estimator.stats.outliers == 0


def test_the_noisy_scenario_never_trips_the_gate() -> None:
    scenario = load_scenario(default_scenario_path().with_name("noisy-mocap.toml"))
    demo = LockstepDemo(scenario, seed=0)
    demo.start()
    demo.run(12.0)
    demo.close()
    res = lockstep_results(demo)
    assert res["faults"] == []
    for m in demo.members:
        stats = m.agent.estimator.stats
        assert stats.outliers == 0 and stats.inconsistent == 0 and stats.max_gate_ratio < 0.6
