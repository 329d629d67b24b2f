"""The simulated youBot against the real host side (CanTransport) on python-can virtual buses."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import astuple

import can
import pytest

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus, StatusFlag
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS
from youbot_hil.driver.tmcl import TmclParam, clear_timeout_flag, get_param
from youbot_hil.sim_backend.faults import FaultConfig, FaultInjector, WireFrame
from youbot_hil.sim_backend.youbot_sim import DEFAULT_ARM_ANGLES, BasePose, SimulatedYoubot

R, L, W = 0.0475, 0.47, 0.3  # YOUBOT_FACTS.md
ALL_NODES = tuple(range(1, 10))
PERIOD = 0.004  # 250 Hz
_channels = itertools.count()

Commands = Mapping[int, JointCommand]


def twist_to_wheels(vx: float, vy: float, wz: float) -> list[float]:
    """YOUBOT_FACTS.md forward kinematics, written out here as the test's oracle."""
    wx, wy, wt = vx / R, vy / R, (L + W) / (2 * R) * wz
    return [-wx + wy + wt, wx + wy + wt, -wx - wy + wt, wx - wy + wt]


def base_commands(vx: float, vy: float, wz: float) -> dict[int, JointCommand]:
    wheels = twist_to_wheels(vx, vy, wz)
    return {
        s.node: JointCommand(ControllerMode.VELOCITY, s.velocity_to_rpm(w))
        for s, w in zip(BASE_WHEELS, wheels, strict=True)
    }


def zero_arm() -> dict[int, JointCommand]:
    return {s.node: JointCommand(ControllerMode.VELOCITY, 0) for s in ARM_JOINTS}


class Rig:
    """A simulated youBot and a CanTransport on one fresh virtual channel."""

    def __init__(self, **kwargs: object) -> None:
        channel = f"sim-test-{next(_channels)}"
        self.host_bus = can.Bus(interface="virtual", channel=channel)
        self.sim_bus = can.Bus(interface="virtual", channel=channel)
        self.sim = SimulatedYoubot(self.sim_bus, **kwargs)  # type: ignore[arg-type]
        self.transport = CanTransport(self.host_bus)
        self.t = 0.0

    def cycle(self, commands: Commands) -> dict[int, JointStatus]:
        """One lockstep cycle: write(now) -> sim.step(now) -> read(now, timeout=0)."""
        self.t += PERIOD
        self.transport.send_commands(commands)
        self.sim.step(self.t)
        return self.transport.receive(expect=commands.keys(), timeout=0.0)

    def hold(self, commands: Commands, duration: float) -> list[dict[int, JointStatus]]:
        return [self.cycle(commands) for _ in range(round(duration / PERIOD))]

    def close(self) -> None:
        self.sim.close()
        self.transport.close()
        self.sim_bus.shutdown()


@pytest.fixture
def rig_factory() -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(**kwargs: object) -> Rig:
        rigs.append(Rig(**kwargs))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def test_every_node_answers_every_cycle(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory()
    assert rig.sim.nodes == ALL_NODES
    commands = {**base_commands(0.0, 0.0, 0.0), **zero_arm()}
    for statuses in rig.hold(commands, 0.2):
        assert set(statuses) == set(ALL_NODES)
    for spec, angle in zip(ARM_JOINTS, DEFAULT_ARM_ANGLES, strict=True):
        status = rig.transport.latest(spec.node)
        assert status is not None
        assert spec.ticks_to_angle(status.position) == pytest.approx(angle, abs=1e-3)
        assert status.flags & StatusFlag.VELOCITY_MODE
        assert status.flags & StatusFlag.INITIALIZED


@pytest.mark.parametrize(
    ("vx", "vy", "wz"), [(0.2, 0.0, 0.0), (0.0, -0.15, 0.0), (0.0, 0.0, 0.5), (0.1, 0.1, 0.3)]
)
def test_base_moves_as_the_mecanum_kinematics_say(
    rig_factory: Callable[..., Rig], vx: float, vy: float, wz: float
) -> None:
    rig = rig_factory(base_pose=BasePose(1.0, 2.0, 0.3))
    assert rig.sim.base_pose() == BasePose(1.0, 2.0, 0.3)
    commands = {**base_commands(vx, vy, wz), **zero_arm()}
    rig.hold(commands, 1.0)  # past the acceleration ramp
    t = rig.sim.base_twist()
    twist = (t.vx, t.vy, t.wz)
    assert twist == pytest.approx((vx, vy, wz), abs=2e-3)  # rpm rounding
    # steady state: the pose follows the exact unicycle-with-slip integral of the twist
    x0, y0, yaw0 = astuple(rig.sim.base_pose())
    rig.hold(commands, 1.0)
    x1, y1, yaw1 = astuple(rig.sim.base_pose())
    vx_s, vy_s, wz_s = twist
    assert yaw1 - yaw0 == pytest.approx(wz_s * 1.0, abs=1e-6)
    if abs(wz_s) > 1e-9:
        dx = (
            vx_s * (math.sin(yaw1) - math.sin(yaw0)) + vy_s * (math.cos(yaw1) - math.cos(yaw0))
        ) / wz_s
        dy = (
            -vx_s * (math.cos(yaw1) - math.cos(yaw0)) + vy_s * (math.sin(yaw1) - math.sin(yaw0))
        ) / wz_s
    else:
        dx = vx_s * math.cos(yaw0) - vy_s * math.sin(yaw0)
        dy = vx_s * math.sin(yaw0) + vy_s * math.cos(yaw0)
    assert (x1 - x0, y1 - y0) == pytest.approx((dx, dy), abs=1e-5)
    # the statuses the driver reads say the same as the ground truth
    for spec, truth in zip(BASE_WHEELS, rig.sim.wheel_velocities(), strict=True):
        status = rig.transport.latest(spec.node)
        assert status is not None
        assert spec.rpm_to_velocity(status.velocity) == pytest.approx(truth, abs=0.01)


def test_arm_joint_velocity_and_position_readback(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory()
    spec = ARM_JOINTS[1]
    commands = {**zero_arm(), spec.node: JointCommand(ControllerMode.VELOCITY,
                                                      spec.velocity_to_rpm(0.3))}  # fmt: skip
    start = rig.sim.joint_angles()[1]
    rig.hold(commands, 1.0)
    truth = rig.sim.joint_angles()
    assert rig.sim.joint_velocities()[1] == pytest.approx(0.3, abs=1e-3)
    # 1 s at 0.3 rad/s minus the ramp (v^2 / 2a of the firmware acceleration)
    assert truth[1] - start == pytest.approx(0.3, abs=0.05)
    status = rig.transport.latest(spec.node)
    assert status is not None
    tick = spec.gear_ratio * 2 * math.pi / spec.ticks_per_rev
    assert spec.ticks_to_angle(status.position) == pytest.approx(truth[1], abs=1.01 * tick)
    assert truth[0] == pytest.approx(DEFAULT_ARM_ANGLES[0])  # others did not move


def _record(seed: int, faults: FaultConfig) -> tuple[list[tuple[int, bytes, bool]], BasePose]:
    channel = f"sim-det-{next(_channels)}"
    host = can.Bus(interface="virtual", channel=channel)
    sim_bus = can.Bus(interface="virtual", channel=channel)
    sim = SimulatedYoubot(sim_bus, faults=faults, seed=seed)
    transport = CanTransport(host, owns_bus=False)
    frames: list[tuple[int, bytes, bool]] = []
    commands = {**base_commands(0.1, 0.05, 0.2), **zero_arm()}
    for k in range(200):
        transport.send_commands(commands)
        sim.step((k + 1) * PERIOD)
        while (msg := host.recv(0.0)) is not None:
            frames.append((msg.arbitration_id, bytes(msg.data), msg.is_error_frame))
    pose = sim.base_pose()
    sim.close()
    host.shutdown()
    sim_bus.shutdown()
    return frames, pose


def test_lockstep_runs_are_bit_for_bit_repeatable() -> None:
    faults = FaultConfig(drop=0.1, delay=0.05, duplicate=0.05, corrupt=0.05, bus_error=0.02)
    a, b, c = _record(7, faults), _record(7, faults), _record(8, faults)
    assert a == b
    assert a[0] != c[0]


def test_dropped_frames_match_the_configured_ratio(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory(faults=FaultConfig(drop=0.2), seed=3)
    commands = {**base_commands(0.0, 0.0, 0.0), **zero_arm()}
    got = sum(len(s) for s in rig.hold(commands, 2.0))
    sent = rig.sim.stats.commands
    assert sent == 9 * 500
    assert 1.0 - got / sent == pytest.approx(0.2, abs=0.03)
    counters = rig.sim.fault_counters()
    assert counters.dropped / rig.sim.stats.frames_out == pytest.approx(0.25, abs=0.04)


def test_silent_node_never_answers_and_its_motor_times_out(
    rig_factory: Callable[..., Rig],
) -> None:
    rig = rig_factory()
    commands = {**base_commands(0.2, 0.0, 0.0), **zero_arm()}
    rig.hold(commands, 0.5)
    rig.sim.set_faults(FaultConfig(silent_nodes=frozenset({2})))
    cycles = rig.hold(commands, 1.0)
    assert all(2 not in s and len(s) == 8 for s in cycles)
    wheel_rf = rig.sim.controller(2)
    assert wheel_rf.timed_out
    assert wheel_rf.velocity == 0.0
    assert rig.sim.wheel_velocities()[0] != 0.0  # the others keep going


def test_stuck_encoder_freezes_the_reported_position(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory(faults=FaultConfig(stuck_encoders=frozenset({1})))
    commands = {**base_commands(0.2, 0.0, 0.0), **zero_arm()}
    cycles = rig.hold(commands, 0.5)
    assert {s[1].position for s in cycles} == {cycles[0][1].position}
    assert {s[1].velocity for s in cycles} == {0}
    assert len({s[2].position for s in cycles}) > 10
    assert abs(rig.sim.wheel_velocities()[0]) > 1.0  # it does turn


def test_corrupted_frames_are_decode_errors_at_the_transport(
    rig_factory: Callable[..., Rig],
) -> None:
    rig = rig_factory(faults=FaultConfig(corrupt=0.1), seed=11)
    rig.hold({**base_commands(0.1, 0.0, 0.0), **zero_arm()}, 1.0)
    corrupted = rig.sim.fault_counters().corrupted
    assert corrupted > 100
    assert rig.transport.stats.decode_errors == corrupted


def test_duplicates_bus_errors_and_delays_reach_the_host(rig_factory: Callable[..., Rig]) -> None:
    faults = FaultConfig(duplicate=0.1, bus_error=0.05, delay=0.1, delay_time=0.01)
    rig = rig_factory(faults=faults, seed=5)
    commands = {**base_commands(0.0, 0.0, 0.0), **zero_arm()}
    rig.hold(commands, 1.0)
    rig.sim.set_faults(FaultConfig())
    rig.hold(commands, 0.1)  # release every held frame
    counters = rig.sim.fault_counters()
    assert counters.duplicated > 0 and counters.bus_errors > 0 and counters.delayed > 0
    stats = rig.transport.stats
    assert stats.bus_errors == counters.bus_errors
    assert stats.frames_received == rig.sim.stats.frames_out - counters.bus_errors


def test_incoming_faults_drop_commands(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory(faults=FaultConfig(drop=0.3, incoming=True), seed=2)
    rig.hold({**base_commands(0.0, 0.0, 0.0), **zero_arm()}, 1.0)
    received = rig.sim.stats.commands
    assert received / (9 * 250) == pytest.approx(0.7, abs=0.04)


def test_separate_arm_and_base_buses() -> None:
    arm_host, arm_sim = (can.Bus(interface="virtual", channel="sim-arm-x") for _ in range(2))
    base_host, base_sim = (can.Bus(interface="virtual", channel="sim-base-x") for _ in range(2))
    sim = SimulatedYoubot(arm_sim, base_bus=base_sim)
    arm_t, base_t = CanTransport(arm_host), CanTransport(base_host)
    try:
        arm_t.send_commands({**zero_arm(), 1: JointCommand(ControllerMode.VELOCITY, 0)})
        base_t.send_commands(
            {**base_commands(0.0, 0.0, 0.0), 5: JointCommand(ControllerMode.VELOCITY, 0)}
        )
        sim.step(0.004)
        assert set(arm_t.receive()) == {5, 6, 7, 8, 9}
        assert set(base_t.receive()) == {1, 2, 3, 4}
        assert sim.stats.ignored_frames == 2
    finally:
        sim.close()
        arm_t.close()
        base_t.close()
        arm_sim.shutdown()
        base_sim.shutdown()


def test_arm_only_and_base_only_variants(rig_factory: Callable[..., Rig]) -> None:
    assert rig_factory(base=False).sim.nodes == (5, 6, 7, 8, 9)
    alone = [s.with_node(i + 1) for i, s in enumerate(ARM_JOINTS)]
    assert rig_factory(base=False, arm_specs=alone).sim.nodes == (1, 2, 3, 4, 5)
    base_only = rig_factory(arm=False)
    assert base_only.sim.nodes == (1, 2, 3, 4)
    assert base_only.sim.joint_angles() == ()
    assert base_only.sim.gripper_spacing() == 0.0
    with pytest.raises(ConfigError):
        rig_factory(arm=False, base=False)


def _wait_for(predicate: Callable[[], bool], limit: float = 5.0) -> bool:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def test_real_time_mode_timeout_latch_and_mailbox_clear(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory()
    rig.sim.start()
    try:
        tr = rig.transport
        assert tr.mailbox(9, get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT), 1.0).value == 100
        statuses: dict[int, JointStatus] = {}
        commands = {**base_commands(0.1, 0.0, 0.0), **zero_arm()}
        tr.send_commands(commands)
        assert _wait_for(lambda: statuses.update(tr.receive()) or len(statuses) == 9)
        # stop commanding: every node latches its timeout and stops its motor
        assert _wait_for(lambda: all(c.timed_out for c in map(rig.sim.controller, ALL_NODES)))
        assert _wait_for(lambda: max(map(abs, rig.sim.wheel_velocities())) == 0.0)
        tr.send_commands(commands)  # ignored while latched, but answered with the flag
        assert _wait_for(lambda: statuses.update(tr.receive()) or _all_flag(tr, StatusFlag.TIMEOUT))
        for node in ALL_NODES:
            assert tr.mailbox(node, clear_timeout_flag(), 1.0).ok
        assert not any(c.timed_out for c in map(rig.sim.controller, ALL_NODES))
    finally:
        rig.sim.stop()
    assert not rig.sim.running


def _all_flag(tr: CanTransport, flag: StatusFlag) -> bool:
    latest = [tr.latest(n) for n in ALL_NODES]
    return all(s is not None and s.flags & flag for s in latest)


def test_gripper_over_the_mailbox_in_real_time(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory()
    rig.sim.start()
    try:
        from youbot_hil.driver.tmcl import MailboxRequest, TmclCommand

        for bar in (0, 1):
            rig.transport.mailbox(9, MailboxRequest(TmclCommand.MVP, 0, bar, 33000), 1.0)
        # each bar travels half of the full stroke: spacing = 2 * 0.5 * 0.0115 m
        assert _wait_for(lambda: abs(rig.sim.gripper_spacing() - 0.0115) < 1e-9)
        assert rig.transport.mailbox(9, MailboxRequest(TmclCommand.GAP, 1, 1, 0)).value == 33000
    finally:
        rig.sim.stop()


def test_fault_config_parse_and_validation() -> None:
    cfg = FaultConfig.parse("drop=0.2, corrupt=0.01,silent=5+6,stuck=7,incoming=1,delay_time=0.02")
    assert cfg == FaultConfig(
        drop=0.2,
        corrupt=0.01,
        silent_nodes=frozenset({5, 6}),
        stuck_encoders=frozenset({7}),
        incoming=True,
        delay_time=0.02,
    )
    assert FaultConfig.parse(cfg.describe()) == cfg
    assert FaultConfig.parse("").describe() == "none"
    for bad in ("drop=1.5", "drop=nan", "nope=1", "silent=0", "drop", "stuck=a"):
        with pytest.raises(ConfigError):
            FaultConfig.parse(bad)


def test_injector_holds_delayed_frames_until_due() -> None:
    inj = FaultInjector(FaultConfig(delay=1.0, delay_time=0.01), seed=1)
    frame = WireFrame(0x181, bytes(8))
    assert inj.apply(frame, 0.0) == []
    assert inj.due(0.005) == []
    assert inj.due(0.01) == [frame]
    assert inj.pending == 0


def test_frozen_serving_lets_a_lockstep_host_use_the_mailbox(
    rig_factory: Callable[..., Rig],
) -> None:
    rig = rig_factory()
    commands = {**base_commands(0.1, 0.0, 0.0), **zero_arm()}
    rig.hold(commands, 0.2)
    t_before, pose_before = rig.sim.time, rig.sim.base_pose()
    rig.sim.start(frozen=True)
    try:
        for node in ALL_NODES:
            reply = rig.transport.mailbox(node, get_param(TmclParam.ERROR_AND_STATUS), 1.0)
            assert reply.value & StatusFlag.VELOCITY_MODE
    finally:
        rig.sim.stop()
    assert (rig.sim.time, rig.sim.base_pose()) == (t_before, pose_before)
    rig.hold(commands, 0.2)  # lockstep goes on where it was
    assert rig.sim.time == pytest.approx(rig.t)
    assert rig.sim.base_pose().x > pose_before.x
    assert not any(rig.sim.controller(n).timed_out for n in ALL_NODES)


def test_bad_frames_to_the_sim_are_counted_not_answered(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory()
    bad = [
        can.Message(arbitration_id=0x105, data=b"\x00\x00\x00\x00\x05", is_extended_id=False),
        can.Message(arbitration_id=0x105, data=b"\x00\x00\x00", is_extended_id=False),
        can.Message(arbitration_id=0x605, data=b"\x06\x5a", is_extended_id=False),
        can.Message(arbitration_id=0x7F0, data=b"\x01", is_extended_id=False),
        can.Message(arbitration_id=0x105, data=bytes(5), is_extended_id=True),
        can.Message(arbitration_id=0x110, data=bytes(5), is_extended_id=False),  # no node 16
    ]
    for msg in bad:
        rig.host_bus.send(msg)
    rig.sim.step(0.004)
    assert rig.host_bus.recv(0.0) is None
    stats = rig.sim.stats
    assert (stats.decode_errors, stats.foreign_frames, stats.ignored_frames) == (3, 2, 1)
    assert stats.commands == 0


def test_a_failing_real_time_thread_is_reported(
    rig_factory: Callable[..., Rig], monkeypatch: pytest.MonkeyPatch
) -> None:
    rig = rig_factory()

    def broken(command: JointCommand, now: float) -> list[tuple[int, bytes]]:
        raise RuntimeError("firmware bug")

    monkeypatch.setattr(rig.sim.controller(1), "command", broken)
    rig.sim.start()
    try:
        rig.transport.send_commands({1: JointCommand(ControllerMode.VELOCITY, 0)})
        assert _wait_for(lambda: rig.sim.error is not None)
        assert "firmware bug" in str(rig.sim.error)
    finally:
        rig.sim.stop()
