"""The simulated Motive: timing, noise, dropouts, command channel, sockets and CLI."""

from __future__ import annotations

import math
import socket
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.clock import VirtualClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.mocap.natnet import (
    ConnectRequest,
    Empty,
    FrameOfData,
    MessageId,
    ModelDefinitions,
    Request,
    Response,
    ServerInfo,
    Version,
    decode_packet,
    encode_connect,
    encode_empty,
    encode_text,
)
from youbot_hil.sim_backend.mocap_server import SimBody, SimMocapConfig, SimMocapServer

ROOT = Path(__file__).resolve().parents[1]


def make(config: SimMocapConfig | None = None) -> tuple[SimMocapServer, VirtualClock]:
    clock = VirtualClock()
    bodies = [SimBody(1, "robot_a", (1.0, 0.5, -2.0)), SimBody(2, "robot_b", (0.0, 0.5, 3.0))]
    return SimMocapServer(bodies, clock, config), clock


V41 = Version(4, 1)


def frames_of(packets: list[bytes], version: Version = V41) -> list[FrameOfData]:
    out = []
    for packet in packets:
        frame = decode_packet(packet, version)
        assert isinstance(frame, FrameOfData)
        out.append(frame)
    return out


def run(
    server: SimMocapServer, clock: VirtualClock, seconds: float, dt: float = 0.002
) -> list[bytes]:
    packets: list[bytes] = []
    for _ in range(round(seconds / dt)):
        clock.advance(dt)
        packets += server.step()
    return packets


def test_streams_at_rate_with_truth_and_consecutive_numbers() -> None:
    server, clock = make(SimMocapConfig(rate_hz=120.0, latency=0.0))
    frames = frames_of(run(server, clock, 1.0))
    assert len(frames) == 121  # captures at 0, 1/120, ..., 1.0
    assert [f.frame_number for f in frames] == list(range(1, 122))
    assert frames[0].rigid_bodies[0].position == (1.0, 0.5, -2.0)
    assert all(b.tracking_valid for f in frames for b in f.rigid_bodies)
    assert frames[60].timestamp == pytest.approx(0.5)


def test_latency_holds_packets_back_and_is_in_the_stamps() -> None:
    server, _ = make(SimMocapConfig(rate_hz=100.0, latency=0.02))
    assert server.step(0.0) == []  # captured at 0, due at 0.02
    assert server.step(0.0199) == []
    (first, *_) = frames_of(server.step(0.02))
    assert first.frame_number == 1
    ticks = first.stamp_transmit - first.stamp_camera_mid_exposure
    assert ticks / server.config.clock_frequency == pytest.approx(0.02)


def test_noise_has_the_configured_spread_and_is_repeatable() -> None:
    config = SimMocapConfig(position_noise=0.002, orientation_noise=0.01, seed=7, latency=0.0)
    server, clock = make(config)
    xs = [f.rigid_bodies[0].position[0] for f in frames_of(run(server, clock, 4.0))]
    assert statistics.fmean(xs) == pytest.approx(1.0, abs=0.0005)
    assert statistics.stdev(xs) == pytest.approx(0.002, rel=0.15)
    again, clock2 = make(config)
    assert [f.rigid_bodies[0].position[0] for f in frames_of(run(again, clock2, 4.0))] == xs


def test_dropouts_leave_gaps_in_frame_numbers() -> None:
    server, clock = make(SimMocapConfig(latency=0.0))
    server.drop_between(0.5, 0.6)
    numbers = [f.frame_number for f in frames_of(run(server, clock, 1.0))]
    missing = sorted(set(range(1, 122)) - set(numbers))
    assert len(missing) == 12 and server.frames_dropped == 12
    assert missing == list(range(missing[0], missing[0] + 12))


def test_random_dropouts() -> None:
    server, clock = make(SimMocapConfig(dropout_probability=0.5, seed=3, latency=0.0))
    n = len(run(server, clock, 5.0))
    assert 0.4 * 601 < n < 0.6 * 601
    assert server.frames_dropped + n == server.frames_captured


def test_lost_body_streams_tracking_invalid() -> None:
    server, _ = make(SimMocapConfig(latency=0.0))
    server.set_tracked(2, False)
    (frame,) = frames_of(server.step(0.0))
    assert [b.tracking_valid for b in frame.rigid_bodies] == [True, False]


def test_pose_source_is_sampled_at_capture_time() -> None:
    clock = VirtualClock()
    server = SimMocapServer(
        [SimBody(1, "a")], clock, SimMocapConfig(rate_hz=10.0, latency=0.0),
        pose_source=lambda t: {1: ((t, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))},
    )  # fmt: skip
    frames = frames_of(run(server, clock, 1.0, dt=0.05))
    assert [f.rigid_bodies[0].position[0] for f in frames] == pytest.approx(
        [k / 10.0 for k in range(11)], abs=1e-6
    )


def test_command_channel_like_motive() -> None:
    server, _ = make()
    (reply,) = server.handle_command(encode_connect(ConnectRequest()), "client-a")
    info = decode_packet(reply)
    assert isinstance(info, ServerInfo)
    assert info.application_name == "Motive" and info.natnet_version == Version(4, 1, 0, 0)
    assert info.high_res_clock_frequency == server.config.clock_frequency
    assert server.live_clients() == ["client-a"]
    (reply,) = server.handle_command(encode_empty(MessageId.REQUEST_MODELDEF), "client-a")
    defs = decode_packet(reply, Version(4, 1))
    assert isinstance(defs, ModelDefinitions)
    assert defs.rigid_body_ids() == {"robot_a": 1, "robot_b": 2}
    assert server.handle_command(encode_empty(MessageId.KEEPALIVE), "client-b") == []
    assert sorted(server.live_clients()) == ["client-a", "client-b"]  # type: ignore[type-var]
    server.handle_command(encode_empty(MessageId.DISCONNECT), "client-a")
    assert server.live_clients() == ["client-b"]
    assert server.live_clients(now=100.0) == []  # no keep-alive: forgotten


def test_bitstream_requests() -> None:
    server, _ = make()
    (reply,) = server.handle_command(encode_text(MessageId.REQUEST, "Bitstream"))
    assert decode_packet(reply) == Response(text="Bitstream,4.1")
    (reply,) = server.handle_command(encode_text(MessageId.REQUEST, "Bitstream,3.1"))
    assert decode_packet(reply) == Response(code=0)
    assert server.version == Version(3, 1)
    (reply,) = server.handle_command(encode_text(MessageId.REQUEST, "Bitstream,2.9"))
    assert decode_packet(reply) == Response(code=-1)
    (reply,) = server.handle_command(encode_text(MessageId.REQUEST, "MakeCoffee"))
    assert decode_packet(reply) == Empty(MessageId.UNRECOGNIZED_REQUEST)
    assert isinstance(decode_packet(encode_text(MessageId.REQUEST, "x")), Request)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_commands_never_crash(data: bytes) -> None:
    server, _ = make()
    for reply in server.handle_command(data, "fuzzer"):
        decode_packet(reply, server.version)  # every reply is itself well formed


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="rate_hz"):
        SimMocapConfig(rate_hz=0.0)
    with pytest.raises(ConfigError, match="dropout_probability"):
        SimMocapConfig(dropout_probability=1.5)
    with pytest.raises(ConfigError, match="not supported"):
        SimMocapConfig(natnet_version=Version(2, 9))
    with pytest.raises(ConfigError, match="twice"):
        SimMocapServer([SimBody(1, "a"), SimBody(1, "b")], VirtualClock())
    assert not math.isnan(SimMocapConfig().latency)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_cli_sim_and_echo_processes() -> None:
    """``youbot-hil mocap-sim`` and ``mocap-echo`` as separate processes on loopback."""
    port = free_udp_port()
    common = ["--unicast", "127.0.0.1", "--command-port", str(port), "--data-port", str(port + 1)]
    sim = subprocess.Popen(
        [sys.executable, "-m", "youbot_hil.tools", "mocap-sim", *common, "--rate", "200",
         "--body", "4:1.5,0.25,-2", "--body", "9:0,1,0,0,0.7071068,0,0.7071068",
         "--duration", "20"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert sim.stdout is not None and "mocap-sim" in sim.stdout.readline()
        echo = subprocess.run(
            [sys.executable, "-m", "youbot_hil.tools", "mocap-echo", *common, "--count", "50",
             "--duration", "15"],
            cwd=ROOT, capture_output=True, text=True, timeout=30, check=False,
        )  # fmt: skip
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert echo.returncode == 0, echo.stderr
    assert "Motive 3.1.0.0, NatNet 4.1.0.0" in echo.stdout
    assert "id 4 pos (+1.5000, +0.2500, -2.0000)" in echo.stdout
    assert "id 9 pos (+0.0000, +1.0000, +0.0000) quat (+0.0000, +0.7071, +0.0000, +0.7071)" in (
        echo.stdout
    )
    assert " Hz" in echo.stdout
