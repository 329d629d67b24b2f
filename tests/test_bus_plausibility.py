"""Bus plausibility: injections on the real bus paths end in a named fault, motors at zero.

CAN: the simulated youBot (arm) and the driver in lockstep on a python-can virtual bus, and
a rogue endpoint on the same bus that sends real frame bytes from ``can_codec``: a STATUS
with 2**31-1 ticks, a second controller answering for a node, another master's VELOCITY and
POSITION commands, 500 junk frames per tick. The rogue endpoint also records the COMMAND
frames the driver sends (the last ones must be zero velocity for every node).

EtherCAT: the driver over ``EthercatTransport`` on the stand-in chain (tests/
ethercat_standin.py), cycled by hand; a rogue writer overwrites one slave's output image
(another master's command), or the controller reports a huge position.

No wall clock: every test runs on the lockstep time ``now``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import replace

import can
import pytest
from ethercat_standin import StandinMaster, youbot_chain

from youbot_hil.common.errors import FrameError
from youbot_hil.driver import can_codec as cc
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.can_transport import RX_DRAIN_FACTOR, CanTransport
from youbot_hil.driver.devices import Arm, DeviceConfig, DeviceState, StopKind
from youbot_hil.driver.devices.plausibility import Plausibility
from youbot_hil.driver.ethercat import ChainLayout, EthercatTransport
from youbot_hil.driver.process_image import ControllerMode, JointCommand
from youbot_hil.driver.specs import ARM_JOINTS
from youbot_hil.sim_backend.youbot_sim import DEFAULT_ARM_ANGLES, SimulatedYoubot

DT = 0.004
NODES = tuple(s.node for s in ARM_JOINTS)
STILL = [0.0] * 5
_channels = itertools.count()


def _send(bus: can.BusABC, frame: tuple[int, bytes]) -> None:
    bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))


class CanRig:
    """Simulated arm, the driver's Arm, and a rogue endpoint, on one virtual bus."""

    def __init__(self, config: DeviceConfig | None = None) -> None:
        url = f"virtual:plaus-{next(_channels)}"
        self.sim = SimulatedYoubot(open_bus(url), base=False, seed=3, owns_bus=True)
        self.arm = Arm(CanTransport(open_bus(url)), config=config)
        self.rogue = open_bus(url)
        self.sent: dict[int, JointCommand] = {}  # last COMMAND per node seen on the bus
        self.now = 0.0

    def _monitor(self) -> None:
        while (msg := self.rogue.recv(0.0)) is not None:
            try:
                frame = cc.decode_frame(msg.arbitration_id, msg.data)
            except FrameError:  # the rogue hears no junk but its own, and never itself
                continue
            if isinstance(frame, cc.CommandFrame):
                self.sent[frame.node] = frame.command

    def step(
        self,
        before_sim: Callable[[], None] | None = None,
        after_sim: Callable[[], None] | None = None,
    ) -> None:
        """One 4 ms tick; the rogue acts between the driver's write and the simulator (its
        commands then reach the controllers after the driver's) or after the simulator."""
        self.now += DT
        if self.arm.state is DeviceState.ENABLED:
            self.arm.set_joint_velocities(STILL)
        self.arm.write(self.now)
        self._monitor()
        if before_sim is not None:
            before_sim()
        self.sim.step(self.now)
        if after_sim is not None:
            after_sim()
        self.arm.read(self.now)

    def enable(self) -> CanRig:
        self.sim.start(frozen=True)
        try:
            self.arm.configure()
        finally:
            self.sim.stop()
        for _ in range(3):
            self.step()
        self.arm.enable()
        for _ in range(10):
            self.step()
        return self

    def run_until_fault(self, limit: int = 200, **rogue: Callable[[], None]) -> int:
        for k in range(1, limit + 1):
            self.step(**rogue)
            if self.arm.state is DeviceState.FAULT:
                return k
        raise AssertionError(f"no fault in {limit} cycles: {self.arm.state}")

    def settle(self, cycles: int = 100) -> None:
        """The rogue has gone; the faulted driver keeps commanding."""
        for _ in range(cycles):
            self.step()
        self._monitor()

    def close(self) -> None:
        self.arm.close()
        self.arm.transport.close()
        self.rogue.shutdown()
        self.sim.close()


@pytest.fixture
def rig() -> Iterator[CanRig]:
    r = CanRig()
    yield r
    r.close()


def _assert_zero_and_still(rig: CanRig, kind: StopKind, node: int | None,
                           moved: frozenset[int] = frozenset()) -> None:  # fmt: skip
    """The named fault; the last commands on the bus are zero velocity for every node; no
    joint but the attacked ones moved, and every joint is at rest now."""
    fault = rig.arm.fault
    assert fault is not None and fault.kind is kind, fault
    assert fault.node == node
    assert rig.arm.state is DeviceState.FAULT
    assert set(rig.sent) == set(NODES)
    assert all(c == JointCommand(ControllerMode.VELOCITY, 0) for c in rig.sent.values()), rig.sent
    for spec, angle, start, v in zip(ARM_JOINTS, rig.sim.joint_angles(), START,
                                     rig.sim.joint_velocities(), strict=True):  # fmt: skip
        assert abs(v) < 1e-6, (spec.name, v)
        if spec.node not in moved:
            assert angle == pytest.approx(start, abs=1e-6), spec.name


START = DEFAULT_ARM_ANGLES  # the simulated arm's start pose [rad]


# --- CAN ---------------------------------------------------------------------------------
def test_huge_position_is_a_position_jump_and_not_taken(rig: CanRig) -> None:
    rig.enable()
    status = rig.sim.controller(5).status()

    def lie() -> None:
        _send(rig.rogue, cc.encode_status(5, replace(status, position=2**31 - 1)))

    assert rig.run_until_fault(after_sim=lie) == 1
    assert "joint1: position stepped" in str(rig.arm.fault)
    q1 = rig.arm.joint_state.positions[0]
    assert q1 == pytest.approx(rig.sim.joint_angles()[0], abs=1e-3)  # not 21,624 rad
    rig.settle()
    _assert_zero_and_still(rig, StopKind.POSITION_JUMP, 5)


def test_second_controller_on_a_node_is_a_duplicate(rig: CanRig) -> None:
    rig.enable()

    def twin() -> None:  # answers as node 6, a few ticks off the real one
        status = rig.sim.controller(6).status()
        _send(rig.rogue, cc.encode_status(6, replace(status, position=status.position + 5)))

    cycles = rig.run_until_fault(after_sim=twin)
    assert cycles == rig.arm.config.duplicate_cycles
    rig.settle()
    _assert_zero_and_still(rig, StopKind.DUPLICATE_NODE, 6)


def _rogue_velocity(rig: CanRig, node: int, factor: float) -> Callable[[], None]:
    spec = ARM_JOINTS[NODES.index(node)]
    rpm = spec.velocity_to_rpm(factor * spec.max_velocity)
    return lambda: _send(rig.rogue, cc.encode_command(node, JointCommand(ControllerMode.VELOCITY,
                                                                         rpm)))  # fmt: skip


def test_rogue_velocity_command_is_a_following_error(rig: CanRig) -> None:
    """Another master commands twice the velocity limit. In lockstep the controller answers
    both masters at the same instant with the same STATUS (an identical repeat, not a second
    answer), so the motion itself is what gives it away."""
    rig.enable()
    cycles = rig.run_until_fault(before_sim=_rogue_velocity(rig, 7, 2.0))
    plaus = Plausibility(ARM_JOINTS, rig.arm.config)
    # the controller ramps at param 11 toward the rogue speed: the bound is crossed after
    # bound / a_ctrl seconds, then following_cycles more
    a_ctrl = rig.sim.controller(7).acceleration / 60 * ARM_JOINTS[2].gear_ratio * 2 * math.pi
    expected = plaus.following[2] / a_ctrl / DT + rig.arm.config.following_cycles
    assert cycles <= expected + 2
    rig.settle()
    _assert_zero_and_still(rig, StopKind.FOLLOWING_ERROR, 7, moved=frozenset({7}))


def test_rogue_mode_switch_is_a_mode_mismatch(rig: CanRig) -> None:
    rig.enable()
    target = rig.sim.controller(8).status().position + 20_000

    def switch() -> None:
        _send(rig.rogue, cc.encode_command(8, JointCommand(ControllerMode.POSITION, target)))

    cycles = rig.run_until_fault(before_sim=switch)
    assert cycles == rig.arm.config.mode_cycles
    assert "POSITION mode" in str(rig.arm.fault)
    rig.settle()
    _assert_zero_and_still(rig, StopKind.MODE_MISMATCH, 8, moved=frozenset({8}))


JUNK = [(0x7F0, b"\xde\xad"), (0x185, b"\x01"), (0x2AB, bytes(8)), (0x189, bytes(3))]


def test_500_junk_frames_per_tick_is_a_receive_flood(rig: CanRig) -> None:
    rig.enable()
    budget = rig.arm._plaus.budget
    stats = rig.arm.transport.stats

    def flood() -> None:
        for k in range(500):
            _send(rig.rogue, JUNK[k % len(JUNK)])

    taken_before = stats.frames_received + stats.bus_errors
    cycles = rig.run_until_fault(after_sim=flood)
    assert cycles == rig.arm.config.rx_flood_cycles
    report = rig.arm.transport.report
    assert report.over_budget and report.parsed <= budget
    taken = stats.frames_received + stats.bus_errors - taken_before
    assert taken <= cycles * RX_DRAIN_FACTOR * budget  # bounded work per read
    assert stats.rx_over_budget >= cycles
    for _ in range(20):  # let the queued junk drain (bounded per read)
        rig.step()
    rig.settle()
    _assert_zero_and_still(rig, StopKind.RX_FLOOD, None)


def test_clean_run_with_motion_trips_nothing(rig: CanRig) -> None:
    rig.enable()
    for k in range(500):
        sign = 1.0 if k % 250 < 125 else -1.0
        rig.arm.set_joint_velocities([sign * 1.0, sign * 0.5, -sign * 1.0, sign * 1.5, sign * 3.0])
        rig.now += DT
        rig.arm.write(rig.now)
        rig.sim.step(rig.now)
        rig.arm.read(rig.now)
    assert rig.arm.state is DeviceState.ENABLED, rig.arm.fault
    assert rig.arm.transport.stats.rx_over_budget == 0


# --- EtherCAT ----------------------------------------------------------------------------
class EcatRig:
    """The driver's Arm over the EtherCAT transport on the stand-in arm chain (nodes 5-9)."""

    def __init__(self) -> None:
        self.master = StandinMaster(youbot_chain(base=False), dt=0.001)
        self.transport = EthercatTransport("eth0", ChainLayout(base=False, arm=True),
                                           master=self.master, start=False)  # type: ignore[arg-type]  # fmt: skip
        for slave, spec in zip(self.master.chain, ARM_JOINTS, strict=True):  # mid-range
            assert slave.controller is not None and spec.lower is not None
            assert spec.upper is not None
            slave.controller.position = spec.angle_to_ticks((spec.lower + spec.upper) / 2)
        self.arm = Arm(self.transport, gripper=None)
        self.now = 0.0

    def controller(self, node: int):  # type: ignore[no-untyped-def]
        return self.master.chain[NODES.index(node)].controller

    def step(self, rogue: Callable[[], None] | None = None) -> None:
        self.now += DT
        if self.arm.state is DeviceState.ENABLED:
            self.arm.set_joint_velocities(STILL)
        self.arm.write(self.now)
        if rogue is not None:
            rogue()
        for _ in range(4):  # 4 exchanges of 1 ms per arm cycle
            self.transport.cycle()
        self.arm.read(self.now)

    def enable(self) -> EcatRig:
        self.arm.configure()
        for _ in range(3):
            self.step()
        self.arm.enable()
        for _ in range(5):
            self.step()
        return self

    def run_until_fault(self, rogue: Callable[[], None], limit: int = 100) -> int:
        for k in range(1, limit + 1):
            self.step(rogue)
            if self.arm.state is DeviceState.FAULT:
                return k
        raise AssertionError(f"no fault in {limit} cycles")

    def overwrite(self, node: int, command: JointCommand) -> Callable[[], None]:
        slave = self.master.chain[NODES.index(node)]
        return lambda: setattr(slave, "output", command.pack())

    def assert_zero(self, kind: StopKind, node: int) -> None:
        fault = self.arm.fault
        assert fault is not None and fault.kind is kind and fault.node == node, fault
        for _ in range(50):
            self.step()
        for slave in self.master.chain:
            assert JointCommand.unpack(slave.output) == JointCommand(ControllerMode.VELOCITY, 0)
            assert slave.controller is not None and slave.controller.velocity == 0
        self.transport.close()


def test_ethercat_huge_position_is_a_position_jump() -> None:
    rig = EcatRig().enable()
    before = rig.arm.joint_state.positions[0]

    def lie() -> None:
        rig.controller(5).position = float(2**31 - 1)

    assert rig.run_until_fault(lie) == 1
    assert rig.arm.joint_state.positions[0] == before
    rig.assert_zero(StopKind.POSITION_JUMP, 5)


def test_ethercat_rogue_velocity_above_the_limit_is_overspeed() -> None:
    rig = EcatRig().enable()
    spec = ARM_JOINTS[1]
    rpm = spec.velocity_to_rpm(1.5 * spec.max_velocity)
    cycles = rig.run_until_fault(rig.overwrite(6, JointCommand(ControllerMode.VELOCITY, rpm)))
    assert cycles == rig.arm.config.overspeed_cycles
    rig.assert_zero(StopKind.OVERSPEED, 6)


def test_ethercat_rogue_velocity_within_the_limit_is_a_following_error() -> None:
    rig = EcatRig().enable()
    spec = ARM_JOINTS[2]
    rpm = spec.velocity_to_rpm(0.5 * spec.max_velocity)
    cycles = rig.run_until_fault(rig.overwrite(7, JointCommand(ControllerMode.VELOCITY, rpm)))
    assert cycles == rig.arm.config.following_cycles
    rig.assert_zero(StopKind.FOLLOWING_ERROR, 7)


def test_ethercat_rogue_mode_switch_is_a_mode_mismatch() -> None:
    rig = EcatRig().enable()
    target = int(rig.controller(8).position) + 1000
    cycles = rig.run_until_fault(rig.overwrite(8, JointCommand(ControllerMode.POSITION, target)))
    assert cycles == rig.arm.config.mode_cycles
    rig.assert_zero(StopKind.MODE_MISMATCH, 8)
