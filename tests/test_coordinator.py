"""The coordinator in lockstep (VirtualClock + loopback, then real UDP) and as a process."""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from youbot_hil.common.clock import VirtualClock, WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.control.cooperation.coordination import cooperative_velocity
from youbot_hil.control.cooperation.coordinator import (
    AgentEndpoint,
    Coordinator,
    CoordinatorConfig,
    FaultCode,
)
from youbot_hil.control.cooperation.mission import MissionConfig
from youbot_hil.control.link.keys import (
    Key,
    NodeKeys,
    Peer,
    Role,
    generate_group,
    load_node_keys,
    write_group,
)
from youbot_hil.control.link.session import Session
from youbot_hil.control.link.udp import (
    DRAIN_BUDGET_S,
    Address,
    LoopbackNetwork,
    Transport,
    UdpTransport,
)
from youbot_hil.control.link.wire import (
    HEADER,
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    Heartbeat,
    Register,
    WireStats,
    encode_payload,
)

GROUP = generate_group([("a", 1), ("b", 2), ("c", 3)])
COORD_KEYS = GROUP["coordinator"]
EYE = np.eye(6)
COORD: Address = ("127.0.0.1", 47100)
START = np.array([0.0, 0.0, 0.5])
MISSION = MissionConfig(goal_position=(1.0, 0.0, 0.5), max_linear_speed=0.1)
DESIRED = np.array([0.1, 0, 0, 0, 0, 0])


class FakeAgent:
    """A test-driven agent: signs reports, verifies the commands it gets."""

    def __init__(
        self,
        transport: Transport,
        agent_id: int,
        clock: VirtualClock | WallClock,
        keys: NodeKeys | None = None,
    ) -> None:
        self.transport = transport
        self.agent_id = agent_id
        self.keys = keys if keys is not None else agent_keys(agent_id)
        self.session = Session(self.keys, clock)
        self.commands: list[CoordinatorCommand] = []
        self.sent: list[bytes] = []

    def send(self, data: bytes, to: Address = COORD) -> None:
        self.sent.append(data)
        self.transport.send(data, to)

    def report(
        self,
        tick: int,
        velocity: np.ndarray = DESIRED,
        h: np.ndarray = EYE,
        position: np.ndarray = START,
        status: AgentStatus = AgentStatus.READY,
        fault_code: int = 0,
        reason: str = "",
        to: Address = COORD,
    ) -> None:
        msg = AgentReport.from_arrays(
            tick, 0.0, velocity, h, position, [0, 0, 0, 1], status, fault_code, reason
        )
        self.send(self.sign(msg), to)

    def sign(self, msg: AgentReport | Heartbeat | Register) -> bytes:
        return self.session.seal(msg, 0)

    def receive(self) -> list[CoordinatorCommand]:
        got = []
        for data, _ in self.transport.recv():
            packet = self.session.accept(data)
            if packet is not None and isinstance(packet.message, CoordinatorCommand):
                got.append(packet.message)
        self.commands += got
        return got


def agent_keys(agent_id: int) -> NodeKeys:
    return GROUP[f"robot_{'abc'[agent_id - 1]}"]


def handshake(clock: VirtualClock, coordinator: Coordinator, agents: list[FakeAgent]) -> None:
    """One exchange of heartbeats: afterwards every packet of either side proves its age.

    The handshake's own (unproven) packets are not what the tests count: stats start at 0.
    """
    for agent in agents:
        agent.send(agent.sign(Heartbeat(0, 0.0, 0)))
    coordinator.poll(clock.now())
    for agent in agents:
        address = coordinator.agents[agent.agent_id].address
        assert address is not None
        data = coordinator.session.seal(Heartbeat(0, 0.0, 0), agent.agent_id)
        coordinator.transport.send(data, address)
        agent.receive()
    assert all(a.session.stats.accepted == 1 for a in agents)
    coordinator.session.stats = WireStats()


def config(n: int, **kw: object) -> CoordinatorConfig:
    """A group of ``n``; the desired velocity is not rate limited unless a test asks
    (the tests compare the commands with the mission law's value)."""
    kw.setdefault("desired_acceleration", (1e6, 1e6))
    agents = tuple(AgentEndpoint(i, ("127.0.0.1", 47100 + i)) for i in range(1, n + 1))
    return CoordinatorConfig(agents=agents, mission=MISSION, **kw)  # type: ignore[arg-type]


def lockstep(n: int, **kw: object) -> tuple[VirtualClock, Coordinator, list[FakeAgent]]:
    clock = VirtualClock(100.0)
    net = LoopbackNetwork()
    cfg = config(n, **kw)
    coordinator = Coordinator(cfg, COORD_KEYS, net.endpoint(COORD), clock)
    agents = [FakeAgent(net.endpoint(a.address), a.agent_id, clock) for a in cfg.agents]  # type: ignore[arg-type]
    handshake(clock, coordinator, agents)
    return clock, coordinator, agents


def tick(
    clock: VirtualClock,
    coordinator: Coordinator,
    agents: list[FakeAgent],
    silent: tuple[int, ...] = (),
    x: float | None = None,
) -> CoordinatorCommand:
    """One tick: every agent not ``silent`` reports (its object at ``x`` [m] on the line to
    the goal at x = 1, when given), the coordinator steps, the agents take its command."""
    where = {} if x is None else {"position": np.array([x, 0.0, 0.5])}
    for agent in agents:
        if agent.agent_id not in silent:
            agent.report(coordinator.tick, **where)
    command = coordinator.step()
    for agent in agents:
        agent.receive()
    clock.advance(coordinator.config.period_s)
    return command


# --- mission -----------------------------------------------------------------------------------
def test_idle_until_every_agent_is_ready_then_transport() -> None:
    clock, coordinator, agents = lockstep(2)
    agents[0].report(0)
    agents[1].report(0, status=AgentStatus.IDLE)
    assert coordinator.step().action is Action.IDLE
    clock.advance(0.02)
    command = tick(clock, coordinator, agents)
    assert command.action is Action.TRANSPORT and not command.stop
    np.testing.assert_allclose(command.desired_velocity, DESIRED, atol=1e-12)
    np.testing.assert_allclose(command.velocity, DESIRED, atol=1e-12)
    for agent in agents:  # every agent got both commands, verified and identical
        assert agent.commands == [agents[0].commands[0], command]
    assert coordinator.stats.dropped == 0 and coordinator.faults == []


def test_compromise_leans_toward_the_agent_in_trouble() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    h_a = np.diag([1.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    slow = np.array([0.02, 0.01, 0, 0, 0, 0.01])
    agents[0].report(5, velocity=slow, h=h_a)
    agents[1].report(5)
    command = coordinator.step()
    expected = cooperative_velocity(DESIRED, [slow, DESIRED], [h_a, EYE])
    np.testing.assert_allclose(command.velocity, expected.velocity, atol=1e-12)
    x = command.velocity_array()
    np.testing.assert_allclose(h_a @ x, x, atol=1e-12)  # both can produce it
    weights = coordinator.last.weights if coordinator.last else {}
    assert weights[1] > weights[2]
    assert np.linalg.norm(x - slow) < np.linalg.norm(x - DESIRED)


def test_goal_reached_is_a_clean_stop() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    for agent in agents:
        agent.report(1, position=np.array([1.0, 0.0, 0.5]))
    command = coordinator.step()
    assert command.stop and command.action is Action.STOP
    assert command.stop_code == FaultCode.GOAL_REACHED and "goal" in command.reason
    assert coordinator.finished and coordinator.faults == []


def test_no_progress_toward_the_goal_stops_the_group_blocked() -> None:
    """An object held in front of an obstacle: BLOCKED after blocked_after_s of no
    progress, with the distances in the reason; slow progress keeps it going."""
    clock, coordinator, agents = lockstep(2, blocked_after_s=2.0)
    period = coordinator.config.period_s
    x = 0.0  # the goal is at x = 1
    for _ in range(round(4.0 / period)):  # 1 cm/s: 2 cm every 2 s, just progress
        assert not tick(clock, coordinator, agents, x=x).stop
        x += 0.0101 * period
    t_held = clock.now()
    command = tick(clock, coordinator, agents, x=x)
    while not command.stop:
        command = tick(clock, coordinator, agents, x=x + 0.005)  # creeping: no progress
        assert clock.now() - t_held <= 2.0 + 2 * period  # (its first tick may still count)
    assert clock.now() - t_held >= 2.0 - period
    assert command.stop_code == FaultCode.BLOCKED and "no progress" in command.reason
    assert [f.code for f in coordinator.faults] == [FaultCode.BLOCKED]
    assert not coordinator.finished


def test_desired_velocity_ramps_at_its_acceleration() -> None:
    """The mission law starts at full speed; the command ramps at desired_acceleration,
    linear and angular norms each, then follows the law."""
    clock, coordinator, agents = lockstep(2, desired_acceleration=(0.3, 0.6))
    period = coordinator.config.period_s
    speeds = []
    for _ in range(40):
        command = tick(clock, coordinator, agents, x=0.0)
        speeds.append(float(np.linalg.norm(command.desired_velocity[:3])))
    steps = np.diff([0.0, *speeds])
    assert np.all(steps <= 0.3 * period + 1e-12) and np.all(steps >= -1e-12)
    assert speeds[0] == pytest.approx(0.3 * period)
    np.testing.assert_allclose(command.desired_velocity, DESIRED, atol=1e-12)  # reached
    with pytest.raises(ConfigError, match="desired_acceleration"):
        config(2, desired_acceleration=(0.3, 0.0))


def test_blocked_is_off_at_zero_and_config_is_checked() -> None:
    clock, coordinator, agents = lockstep(2, blocked_after_s=0.0)
    for _ in range(round(10.0 / coordinator.config.period_s)):
        assert not tick(clock, coordinator, agents, x=0.2).stop
    with pytest.raises(ConfigError, match="blocked_after_s"):
        config(2, blocked_after_s=-1.0)
    with pytest.raises(ConfigError, match="blocked_progress"):
        config(2, blocked_progress_m=0.0)
    for bad in (0.0, -0.1, 2.0, float("nan")):
        with pytest.raises(ConfigError, match="projection_threshold"):
            config(2, projection_threshold=bad)


def test_run_in_lockstep_returns_after_stop_repeats() -> None:
    clock, coordinator, _ = lockstep(2)
    coordinator.stop("test")
    assert coordinator.run(max_ticks=100) == coordinator.config.stop_repeats
    assert math.isclose(clock.now(), 100.0 + 5 * 0.02)


# --- coordinated stops -------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3])
def test_lost_agent_stops_every_agent_within_two_ticks(n: int) -> None:
    clock, coordinator, agents = lockstep(n)
    for _ in range(5):
        assert not tick(clock, coordinator, agents).stop
    lost_at = coordinator.tick + 1  # the first tick without its report
    commands = [tick(clock, coordinator, agents, silent=(2,)) for _ in range(2)]
    assert commands[-1].stop and commands[-1].action is Action.STOP
    assert commands[-1].velocity == (0.0,) * 6
    record = coordinator.faults[0]
    assert (record.agent_id, record.code) == (2, FaultCode.LOST_AGENT)
    assert record.tick <= lost_at + 1 and "lost" in record.reason
    for agent in agents:
        if agent.agent_id != 2:
            assert agent.commands[-1].stop and "agent 2: lost" in agent.commands[-1].reason


def test_nan_report_is_dropped_counted_and_stops() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    payload = bytearray(
        encode_payload(
            AgentReport.from_arrays(1, 0.0, DESIRED, EYE, START, [0, 0, 0, 1], AgentStatus.READY)
        )
    )
    payload[16:24] = struct.pack("<d", math.nan)
    b = agents[1].session
    echo = b.echo(0)
    header = HEADER.pack(b"YH", 2, 2, 1, 2, 0, len(payload), b.session_id, 1000, *echo)
    secret = agent_keys(2).coordinator.keys[0].secret
    data = header + payload + hmac.new(secret, header + payload, hashlib.sha256).digest()[:16]
    agents[0].report(1)
    agents[1].send(data)
    command = coordinator.step()
    assert command.stop and all(math.isfinite(v) for v in command.velocity)
    assert coordinator.stats.non_finite == 1
    assert (coordinator.faults[0].agent_id, coordinator.faults[0].code) == (
        2,
        FaultCode.INVALID_REPORT,
    )


def test_agent_fault_and_stale_report_stop_with_reason() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    agents[0].report(1, status=AgentStatus.FAULT, fault_code=7, reason="joint 3 limit")
    agents[1].report(1)
    command = coordinator.step()
    assert command.stop and command.stop_code == FaultCode.AGENT_FAULT
    assert "joint 3 limit" in command.reason and "agent 1" in command.reason

    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    for k in range(3):  # agent 2 stays alive with heartbeats but its report goes stale
        agents[0].report(k)
        agents[1].send(agents[1].sign(Heartbeat(k, 0.0, 1)))
        command = coordinator.step()
        clock.advance(0.02)
    assert command.stop and coordinator.faults[0].code is FaultCode.STALE_REPORT


def test_disagreeing_object_poses_stop() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    agents[0].report(1)
    agents[1].report(1, position=START + np.array([0.0, 0.3, 0.0]))
    assert coordinator.step().stop
    assert coordinator.faults[0].code is FaultCode.POSE_DISAGREEMENT


def test_both_estimates_off_the_objects_mocap_pose_stop_the_group() -> None:
    """Both agents agree with each other (the pairwise check passes) but are 0.1 m from the
    object's own MoCap pose: OBJECT_DISAGREEMENT, naming the first agent compared."""
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    off = START + np.array([0.1, 0.0, 0.0])
    coordinator.take_object_pose(START, (0.0, 0.0, 0.0, 1.0), clock.now())
    for agent in agents:
        agent.report(1, position=off)
    assert coordinator.step().stop
    fault = coordinator.faults[0]
    assert (fault.code, fault.agent_id) == (FaultCode.OBJECT_DISAGREEMENT, 1)
    assert "0.100 m" in fault.reason and "MoCap" in fault.reason


def test_estimates_near_the_objects_mocap_pose_pass_and_are_counted() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    for _ in range(5):
        coordinator.take_object_pose(START + np.array([0.01, 0.0, 0.0]), (0, 0, 0, 1),
                                     clock.now())  # fmt: skip
        tick(clock, coordinator, agents)
    assert coordinator.action is Action.TRANSPORT and not coordinator.faults
    check = coordinator.object_check
    assert check.poses == 5 and check.checks == 10  # two agents per tick
    assert check.max_error_m == pytest.approx(0.01) and check.max_error_rad == 0.0


def test_a_stale_or_broken_object_pose_is_not_compared() -> None:
    """An object pose older than the pairing window (occluded object) checks nothing and
    stops nothing; non-finite poses are not taken."""
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    coordinator.take_object_pose(START + np.array([1.0, 0.0, 0.0]), (0, 0, 0, 1), clock.now())
    coordinator.take_object_pose((math.nan, 0.0, 0.0), (0, 0, 0, 1), clock.now())
    coordinator.take_object_pose(START, (0.0, 0.0, 0.0, 0.0), clock.now())
    assert coordinator.object_check.poses == 1
    clock.advance(0.1)  # 5 base periods: far past the window
    for _ in range(3):
        tick(clock, coordinator, agents)
    assert not coordinator.faults and coordinator.object_check.checks == 0
    assert coordinator.object_check.skipped_ticks >= 1


def test_a_silent_agents_frozen_estimate_is_not_a_disagreement() -> None:
    """Agent 2 goes silent while agent 1's object estimate moves on: the stop is LOST_AGENT
    after the report timeout, never POSE_DISAGREEMENT from comparing a stale estimate."""
    clock, coordinator, agents = lockstep(2, report_timeout_ticks=10.0)
    tick(clock, coordinator, agents)
    for k in range(1, 12):  # 11 ticks: agent 1 moves 0.1 m in all, agent 2 says nothing
        agents[0].report(k, position=START + np.array([0.01 * k, 0.0, 0.0]))
        command = coordinator.step()
        for agent in agents:
            agent.receive()
        clock.advance(coordinator.config.period_s)
    assert command.stop
    assert [f.code for f in coordinator.faults] == [FaultCode.LOST_AGENT]


# --- security ----------------------------------------------------------------------------------
def test_attacks_have_no_effect_on_commands_and_are_counted() -> None:
    runs = []
    for attacked in (False, True):
        clock = VirtualClock(100.0)
        net = LoopbackNetwork()
        cfg = config(2)
        coordinator = Coordinator(cfg, COORD_KEYS, net.endpoint(COORD), clock)
        agents = [FakeAgent(net.endpoint(a.address), a.agent_id, clock) for a in cfg.agents]  # type: ignore[arg-type]
        handshake(clock, coordinator, agents)
        attacker = net.endpoint(("127.0.0.1", 666))
        coordinator_peer = agent_keys(1).coordinator
        wrong = Peer(0, "coordinator", Role.COORDINATOR, (Key(1, bytes(32)),))
        forger = Session(NodeKeys(2, "robot_b", Role.AGENT, {0: wrong}), clock)
        same_secret = Key(5, coordinator_peer.keys[0].secret)
        rekeyed = Peer(0, "coordinator", Role.COORDINATOR, (same_secret,))
        unknown_key = Session(NodeKeys(1, "robot_a", Role.AGENT, {0: rekeyed}), clock)
        commands = []
        for k in range(8):
            for agent in agents:
                agent.report(k, velocity=DESIRED * (0.5 if agent.agent_id == 1 else 1.0))
            if attacked and k >= 2:
                fake = AgentReport.from_arrays(
                    k, 0.0, -DESIRED, EYE, START, [0, 0, 0, 1], AgentStatus.FAULT
                )
                attacker.send(forger.seal(fake, 0), COORD)  # forged tag
                attacker.send(agents[0].sent[-2], COORD)  # replay of the previous report
                attacker.send(agents[1].sent[-1][:-3], COORD)  # truncated
                attacker.send(agents[1].sent[-1] + bytes(2000), COORD)  # oversized
                attacker.send(unknown_key.seal(Register("x", 1.0), 0), COORD)
            commands.append(coordinator.step())
            for agent in agents:
                agent.receive()
            clock.advance(0.02)
        runs.append((commands, coordinator))
    (clean, _), (attacked_cmds, coordinator) = runs
    assert attacked_cmds == clean
    assert not clean[-1].stop and clean[-1].action is Action.TRANSPORT
    s = coordinator.stats
    assert (s.bad_tag, s.replayed, s.truncated, s.oversized, s.unknown_key) == (6, 6, 6, 6, 6)
    assert coordinator.faults == []


def test_reordered_reports_are_dropped() -> None:
    clock, coordinator, agents = lockstep(2)
    tick(clock, coordinator, agents)
    a = agents[0]
    first = a.sign(
        AgentReport.from_arrays(1, 0.0, DESIRED, EYE, START, [0, 0, 0, 1], AgentStatus.READY)
    )
    second = a.sign(
        AgentReport.from_arrays(2, 0.0, DESIRED * 0.5, EYE, START, [0, 0, 0, 1], AgentStatus.READY)
    )
    a.send(second)
    a.send(first)
    agents[1].report(2)
    coordinator.step()
    assert coordinator.stats.reordered == 1
    report = coordinator.agents[1].report
    assert report is not None and report.tick == 2


# --- real UDP ----------------------------------------------------------------------------------
def test_lockstep_over_real_udp_sockets() -> None:
    clock = VirtualClock(100.0)
    end = UdpTransport(("127.0.0.1", 0))
    ends = [UdpTransport(("127.0.0.1", 0)) for _ in range(2)]
    try:
        agents_cfg = tuple(AgentEndpoint(i + 1) for i in range(2))  # addresses learned
        cfg = CoordinatorConfig(agents=agents_cfg, mission=MISSION)
        coordinator = Coordinator(cfg, COORD_KEYS, end, clock)
        agents = [FakeAgent(t, i + 1, clock) for i, t in enumerate(ends)]
        for k in range(5):  # the first reports are the handshake (unproven), then 4 ticks
            for agent in agents:
                agent.report(k, to=end.address)
            command = coordinator.step()
            for agent in agents:
                agent.receive()
            clock.advance(0.02)
        for agent in agents:
            assert agent.commands[-1] == command and command.action is Action.TRANSPORT
            assert agent.transport.address == coordinator.agents[agent.agent_id].address
        assert coordinator.stats.accepted == 8 and coordinator.stats.unproven == 2
    finally:
        for t in (end, *ends):
            t.close()


def test_coordinator_process_over_udp(tmp_path: Path) -> None:
    paths = write_group(tmp_path, generate_group([("a", 1), ("b", 2)]))
    ends = [UdpTransport(("127.0.0.1", 0)) for _ in range(2)]
    agent_tables = "".join(
        f'[[agent]]\nid = {i + 1}\naddress = "127.0.0.1:{t.address[1]}"\n\n'
        for i, t in enumerate(ends)
    )
    (tmp_path / "coordinator.toml").write_text(
        '[coordinator]\nport = 0\nkey_file = "coordinator.key"\n'
        "report_timeout_ticks = 25\nmax_ticks = 1500\n\n"
        "[mission]\ngoal_position = [1.0, 0.0, 0.5]\n\n" + agent_tables
    )
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "youbot_hil.tools",
            "coordinator",
            "--config",
            str(tmp_path / "coordinator.toml"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        assert line.startswith("listening on 127.0.0.1:")
        coord = ("127.0.0.1", int(line.rsplit(":", 1)[1]))
        clock = WallClock()
        agents = [
            FakeAgent(t, i + 1, clock, load_node_keys(paths[f"robot_{n}"]))
            for i, (t, n) in enumerate(zip(ends, "ab", strict=True))
        ]
        transport_seen = False
        for k in range(1000):  # report until the coordinator commands transport, then go silent
            for agent in agents:
                agent.report(k, to=coord)
            ends[0].wait(0.02)
            for agent in agents:
                agent.receive()
            if all(any(c.action is Action.TRANSPORT for c in a.commands) for a in agents):
                transport_seen = True
                break
        assert transport_seen
        a, b = agents  # robot a goes silent; robot b keeps reporting until the coordinator exits
        for k in range(1000, 4000):
            if proc.poll() is not None:
                break
            b.report(k, to=coord)
            ends[1].wait(0.02)
            a.receive()
            b.receive()
        out, err = proc.communicate(timeout=60)
        for agent in agents:
            agent.receive()
    finally:
        proc.kill()
        for t in ends:
            t.close()
    assert proc.returncode == 3, err  # a safety stop (cli.status.FAULT)
    assert "LOST_AGENT" in out + err
    assert b.commands[-1].stop and "agent 1: lost" in b.commands[-1].reason
    # The silent robot cannot be reached by a command that proves its age (it echoes the
    # silent robot's last report, long ago): refused as stale; robot a stops on its own
    # coordinator watchdog instead.
    assert not a.commands[-1].stop and a.session.stats.stale > 0
    for agent in agents:
        transport = [c for c in agent.commands if c.action is Action.TRANSPORT]
        np.testing.assert_allclose(transport[0].velocity, DESIRED, atol=1e-12)


def test_group_keeps_moving_under_a_junk_flood_on_real_udp_sockets() -> None:
    """Up to 30,000 junk datagrams per second of (virtual) time at the coordinator and at
    agent 1: up to 600 per 20 ms base tick to each, on 127.0.0.1 from another socket, ahead
    of the real packets. Nothing faults, every tick's report and command gets through, the
    junk is counted. Counts only: no wall-clock timing is asserted.

    The flood is at most half of what one drain takes on this machine now (a drain stops
    at its CPU budget, DRAIN_BUDGET_S): a flood beyond that delays the real packets behind
    it by a tick, which the coordinator must and does treat as a silent agent."""
    clock = VirtualClock(100.0)
    end = UdpTransport(("127.0.0.1", 0))
    ends = [UdpTransport(("127.0.0.1", 0)) for _ in range(2)]
    junk_end = UdpTransport(("127.0.0.1", 0))
    ticks = 100
    junk = [bytes([0x59, 0x48, 2, 2]) + os.urandom(60 + k % 400) for k in range(600)]
    probe = UdpTransport(("127.0.0.1", 0))
    try:
        for data in junk:
            junk_end.send(data, probe.address)
        drained = len(probe.recv())  # one drain of a 600-datagram backlog, at this speed
    finally:
        probe.close()
    per_tick = min(600, drained // 2)
    if per_tick < 50:
        pytest.skip(f"one {DRAIN_BUDGET_S * 1e3:.0f} ms drain takes only {drained} datagrams "
                    "on this machine now: too loaded for a flood test")  # fmt: skip
    junk = junk[:per_tick]
    try:
        cfg = CoordinatorConfig(agents=tuple(AgentEndpoint(i + 1) for i in range(2)),
                                mission=MISSION)  # fmt: skip
        coordinator = Coordinator(cfg, COORD_KEYS, end, clock)
        agents = [FakeAgent(t, i + 1, clock) for i, t in enumerate(ends)]
        for k in range(ticks):
            for data in junk:  # the flood, ahead of this tick's real packets
                junk_end.send(data, end.address)
                junk_end.send(data, ends[0].address)
            for agent in agents:
                agent.report(k, to=end.address)
            command = coordinator.step()
            for agent in agents:
                agent.receive()
            clock.advance(0.02)
            assert not coordinator.stopped, (coordinator.stop_cause, end.stats, coordinator.stats)
        # a loaded machine may cut a drain at its CPU budget (UdpTransport.DRAIN_BUDGET_S):
        # what is left waits in the socket for the next tick, so a few more ticks (no
        # flood, no new reports) must take it all, and then every count is exact
        sent = ticks * (per_tick + 2)
        for _ in range(20):
            if end.stats.received == sent:
                break
            command = coordinator.step()
            for agent in agents:
                agent.receive()
            clock.advance(0.02)
        assert command.action is Action.TRANSPORT
        for agent in agents:
            assert len(agent.commands) >= ticks - 1 and agent.commands[-1] == command
        # every report was taken: the first of each agent unproven (the handshake), or,
        # when a loaded machine cut the flooded agent's drain before the coordinator's
        # answer, its second too; none lost
        st = coordinator.stats
        assert st.accepted + st.unproven == 2 * ticks and 2 <= st.unproven <= 4
        assert end.stats.received == sent  # every junk datagram drained
        assert ends[0].stats.received >= ticks * per_tick
        assert end.stats.rcvbuf_bytes >= 2 * 1024 * 1024
    finally:
        for t in (end, *ends, junk_end):
            t.close()


def test_run_lingers_after_a_stop_until_its_time_or_should_stop() -> None:
    clock, coordinator, _ = lockstep(2, linger_after_stop_s=0.5)
    coordinator.stop("test")
    start = clock.now()
    ticks = coordinator.run(max_ticks=1000)
    period = coordinator.config.period_s
    assert 0.5 / period <= ticks <= 0.5 / period + 2  # kept ticking for the linger
    assert clock.now() - start >= 0.5
    assert coordinator.last is not None and coordinator.last.action is Action.STOP
    _, coordinator, _ = lockstep(2, linger_after_stop_s=100.0)
    coordinator.stop("test")
    assert coordinator.run(max_ticks=1000, should_stop=lambda: True) == 5  # stop_repeats
    with pytest.raises(ConfigError, match="linger_after_stop_s"):
        config(2, linger_after_stop_s=-1.0)
