"""Driver <-> simulated youBot over one CAN bus, in lockstep (every interface present).

The fault tests measure and assert against the simulator's ground truth:

- command loss (the application stops commanding): every motor at zero within the
  application timeout plus the ramp at the joint's deceleration;
- host gone (nothing is sent any more): the controllers' own timeout stops them and latches
  0x10000; the device faults on it and recovers by ``reset_fault()`` + ``enable()``;
- a silent node: the device faults within N cycles and names the node;
- 20 % of the frames dropped (both directions): no position, velocity, acceleration or
  current limit violated;
- NaN commands: refused, motors stopped.

Figures are collected in ``FIGURES`` and printed by ``pytest -s`` for the record.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import can
import pytest

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import CommandError, DeviceFault
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.devices import (
    BASE_CONFIG,
    Arm,
    Base,
    DeviceConfig,
    DeviceState,
    HomingMethod,
    StopKind,
    clear_timeouts,
)
from youbot_hil.driver.process_image import ControllerMode
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS
from youbot_hil.driver.tmcl import TmclParam, set_param
from youbot_hil.sim_backend.faults import FaultConfig
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot

ARM_DT = 0.004  # 250 Hz
BASE_EVERY = 5  # base at 50 Hz
STILL = 1e-3  # [rad/s] "at zero"
# Stop-time slack: one cycle to notice, one for the simulator to act on a command (it runs
# its physics up to a step before it reads that step's frames), one for the last rounded
# rpm, one for the granularity of the measurement.
SLACK = 4 * ARM_DT
FIGURES: dict[str, float] = {}


class SimRig:
    """A simulated youBot, an Arm and a Base on one bus, stepped in lockstep."""

    def __init__(
        self,
        url: str,
        faults: FaultConfig | None = None,
        arm_config: DeviceConfig | None = None,
        base_config: DeviceConfig | None = None,
    ) -> None:
        self.sim = SimulatedYoubot(open_bus(url), faults=faults, seed=7, owns_bus=True)
        self.arm = Arm(CanTransport(open_bus(url)), config=arm_config)
        self.base = Base(CanTransport(open_bus(url)), config=base_config)
        self.now, self.ticks = 0.0, 0

    def serve_mailbox(self) -> None:
        """Let the simulator answer blocking mailbox calls (its time frozen)."""
        self.sim.start(frozen=True)

    def configure(self) -> None:
        self.serve_mailbox()
        try:
            self.arm.configure()
            self.base.configure()
        finally:
            self.sim.stop()

    def step(self, write: bool = True) -> None:
        """One 4 ms tick: arm every tick, base every fifth; ``write=False``: host gone."""
        self.now += ARM_DT
        self.ticks += 1
        base_tick = self.ticks % BASE_EVERY == 0
        if write:
            self.arm.write(self.now)
            if base_tick:
                self.base.write(self.now)
        self.sim.step(self.now)
        if write:
            self.arm.read(self.now)
            if base_tick:
                self.base.read(self.now)

    def enable(self) -> SimRig:
        self.configure()
        for _ in range(BASE_EVERY):
            self.step()
        self.arm.enable()
        self.base.enable()
        return self

    def command(self, qdot: list[float], twist: tuple[float, float, float]) -> None:
        if self.arm.state is DeviceState.ENABLED:
            self.arm.set_joint_velocities(qdot)
        if self.base.state is DeviceState.ENABLED:
            self.base.set_twist(*twist)

    def motion(self) -> float:
        """Largest true motor speed [rad/s] over every joint and wheel."""
        speeds = self.sim.joint_velocities() + self.sim.wheel_velocities()
        return max(abs(v) for v in speeds)

    def close(self) -> None:
        for dev in (self.arm, self.base):
            dev.close()
            dev.transport.close()
        self.sim.close()


@pytest.fixture
def rig(bus_url: str) -> Iterator[SimRig]:
    r = SimRig(bus_url)
    yield r
    r.close()


QDOT = [0.5, 0.4, -0.5, 0.6, 0.6]  # [rad/s], away from the start pose near home
TWIST = (0.3, 0.1, 0.4)  # [m/s, m/s, rad/s]


def _cruise(rig: SimRig, seconds: float) -> None:
    for _ in range(round(seconds / ARM_DT)):
        rig.command(QDOT, TWIST)
        rig.step()


def _ramp_time(rig: SimRig) -> tuple[float, float]:
    """Ramp-down time [s] from the current true speeds at each device's deceleration."""
    arm = max(
        abs(v) / s.max_acceleration
        for v, s in zip(rig.sim.joint_velocities(), ARM_JOINTS, strict=True)
    )
    base = max(
        abs(v) / s.max_acceleration
        for v, s in zip(rig.sim.wheel_velocities(), BASE_WHEELS, strict=True)
    )
    return arm, base


# --- the basics ------------------------------------------------------------------------------
def test_configure_reads_firmware_and_sets_controller_timeout(rig: SimRig) -> None:
    rig.configure()
    assert rig.arm.firmware == dict.fromkeys((5, 6, 7, 8, 9), (1610 << 16) | 148)
    assert all(rig.sim.controller(n).timeout_ms == 100 for n in range(1, 10))


def test_velocity_and_twist_follow_commands(rig: SimRig) -> None:
    rig.enable()
    _cruise(rig, 1.0)
    assert rig.sim.joint_velocities() == pytest.approx(QDOT, abs=2e-3)
    assert rig.arm.joint_state.velocities == pytest.approx(QDOT, abs=2e-3)
    twist = rig.sim.base_twist()
    assert (twist.vx, twist.vy, twist.wz) == pytest.approx(TWIST, abs=2e-3)
    measured = rig.base.twist
    assert (measured.vx, measured.vy, measured.wz) == pytest.approx(TWIST, abs=2e-3)
    truth, odo = rig.sim.base_pose(), rig.base.pose
    assert (odo.x, odo.y, odo.yaw) == pytest.approx((truth.x, truth.y, truth.yaw), abs=2e-3)


def test_position_targets_are_reached_inside_the_limits(rig: SimRig) -> None:
    rig.enable()
    target = [(s.lower + s.upper) / 2 for s in ARM_JOINTS]  # type: ignore[operator]
    for _ in range(round(4.0 / ARM_DT)):
        rig.arm.set_joint_positions(target)
        rig.step()
        speeds = zip(rig.sim.joint_velocities(), ARM_JOINTS, strict=True)
        assert all(abs(v) <= s.max_velocity + 1e-3 for v, s in speeds)
    assert rig.sim.joint_angles() == pytest.approx(target, abs=2e-3)


def test_gripper_moves_by_mailbox(rig: SimRig) -> None:
    rig.configure()
    rig.serve_mailbox()
    rig.arm.set_gripper_spacing(0.02)
    rig.sim.stop()
    for _ in range(round(1.5 / ARM_DT)):
        rig.step()
    assert rig.sim.gripper_spacing() == pytest.approx(0.02, abs=1e-6)
    rig.serve_mailbox()
    spacing = rig.arm.gripper_spacing()
    rig.sim.stop()
    assert spacing == pytest.approx(0.02, abs=1e-6)


def test_manual_homing_sets_the_encoders_to_zero(rig: SimRig) -> None:
    rig.configure()
    rig.step()
    rig.arm.home()
    rig.step()
    rig.step()
    assert rig.arm.homed
    assert rig.arm.joint_state.positions == pytest.approx([0.0] * 5, abs=1e-3)


def test_drive_to_stop_homing_finds_the_stops(rig: SimRig) -> None:
    rig.enable()
    rig.arm.home(HomingMethod.DRIVE_TO_STOP)
    for _ in range(round(3.0 / ARM_DT)):
        rig.step()
        if rig.arm.homed:
            break
    assert rig.arm.homed and rig.arm.state is DeviceState.ENABLED
    for _ in range(3):
        rig.step()
    assert rig.arm.joint_state.positions == pytest.approx([0.0] * 5, abs=2e-3)
    for angle, spec in zip(rig.sim.joint_angles(), ARM_JOINTS, strict=True):
        assert angle == pytest.approx(0.0, abs=2e-3), spec.name  # the home stop is zero


TIMING_STOPS = (StopKind.NODE_SILENT, StopKind.NODE_ERROR, StopKind.APPLICATION_WATCHDOG)
"""What a stall longer than a configured timeout legitimately trips on the wall clock."""


def test_real_time_on_the_wall_clock(bus_url: str) -> None:
    """The same cycle API on the wall clock, the simulator in its own thread (no timed
    assertion: only that the loop works and the arm follows).

    On a loaded machine this process can be descheduled for longer than a configured timeout
    (the node watchdog's 25 cycles = 0.1 s, the controllers' own 0.1 s); then the device
    *must* stop, and it did its job. So: either the arm ran ENABLED and follows, or it
    stopped on a timing fault and the loop measurably stalled beyond the shortest timeout.
    """
    slack = DeviceConfig(node_timeout_cycles=25, app_timeout=0.2, mailbox_timeout=0.5)
    rig = SimRig(bus_url, arm_config=slack)
    clock = WallClock()
    shortest = min(slack.node_timeout_cycles * ARM_DT, 0.1)  # [s] node watchdog, TMCL 90
    try:
        rig.sim.start(clock)
        rig.arm.configure()
        rig.arm.cycle(clock.now(), timeout=0.1)
        rig.arm.enable()
        next_t = last = clock.now()
        worst_gap = 0.0
        for _ in range(150):  # 0.6 s at 250 Hz
            if rig.arm.state is not DeviceState.ENABLED:
                break
            rig.arm.set_joint_velocities(QDOT)
            rig.arm.cycle(clock.now(), timeout=0.01)
            now = clock.now()
            worst_gap, last = max(worst_gap, now - last), now
            next_t += ARM_DT
            clock.sleep_until(next_t)
        if rig.arm.state is DeviceState.ENABLED:
            assert rig.arm.joint_state.velocities == pytest.approx(QDOT, abs=0.05)
        else:  # a stop is right only for a stall beyond a timeout, and only a timing stop
            fault = rig.arm.fault or rig.arm.last_stop
            assert fault is not None and fault.kind in TIMING_STOPS, fault
            assert worst_gap > shortest - ARM_DT, (worst_gap, fault)
            return
        rig.arm.stop()
        for _ in range(200):
            rig.arm.cycle(clock.now(), timeout=0.01)
            if rig.arm.state is DeviceState.CONFIGURED:
                break
            next_t += ARM_DT
            clock.sleep_until(next_t)
        assert rig.arm.state is DeviceState.CONFIGURED
    finally:
        rig.close()


# --- fault tests that measure ------------------------------------------------------------------
def test_command_loss_stops_every_motor_within_timeout_plus_ramp(rig: SimRig) -> None:
    rig.enable()
    _cruise(rig, 1.0)
    last_command = rig.now
    ramp_arm, ramp_base = _ramp_time(rig)
    arm_zero = base_zero = None
    while rig.now - last_command < 1.0 and (arm_zero is None or base_zero is None):
        rig.step()  # the loop runs, the application sends nothing
        if arm_zero is None and max(map(abs, rig.sim.joint_velocities())) < STILL:
            arm_zero = rig.now - last_command
        if base_zero is None and max(map(abs, rig.sim.wheel_velocities())) < STILL:
            base_zero = rig.now - last_command
    assert arm_zero is not None and base_zero is not None
    timeout = rig.arm.config.app_timeout
    # bound: timeout + one device cycle to notice + the ramp + one cycle for the motor
    assert arm_zero <= timeout + ramp_arm + SLACK
    base_period = BASE_CONFIG.period
    assert base_zero <= timeout + ramp_base + base_period + SLACK
    for dev in (rig.arm, rig.base):
        assert dev.last_stop is not None
        assert dev.last_stop.kind is StopKind.APPLICATION_WATCHDOG
        assert dev.state is DeviceState.CONFIGURED
    FIGURES.update(
        arm_stop_s=arm_zero,
        arm_bound_s=timeout + ramp_arm + SLACK,
        base_stop_s=base_zero,
        base_bound_s=timeout + ramp_base + base_period + SLACK,
    )
    # the device keeps the controllers alive with zero commands: no timeout latches
    for _ in range(round(0.3 / ARM_DT)):
        rig.step()
    assert not any(rig.sim.controller(n).timed_out for n in range(1, 10))


def test_host_gone_controllers_time_out_and_latch(rig: SimRig) -> None:
    rig.enable()
    _cruise(rig, 0.5)
    gone = rig.now
    zero_at = None
    for _ in range(round(0.6 / ARM_DT)):
        rig.step(write=False)
        if zero_at is None and rig.motion() < STILL:
            zero_at = rig.now - gone
    assert zero_at is not None and zero_at > 0.1  # the controllers' own 100 ms timeout
    assert all(rig.sim.controller(n).timed_out for n in range(1, 10))
    FIGURES["controller_timeout_stop_s"] = zero_at
    rig.step()  # the host is back: the latched flag faults the device, naming the node
    fault = rig.arm.fault
    assert fault is not None and fault.kind is StopKind.NODE_ERROR
    assert fault.node == 5 and "TIMEOUT" in fault.reason
    rig.serve_mailbox()
    rig.arm.reset_fault()
    rig.sim.stop()
    assert not rig.sim.controller(5).timed_out
    rig.step()
    rig.arm.enable()
    for _ in range(150):
        rig.arm.set_joint_velocities(QDOT)
        rig.step()
    assert rig.sim.joint_velocities() == pytest.approx(QDOT, abs=2e-3)


def test_silent_node_faults_within_n_cycles(rig: SimRig) -> None:
    rig.enable()
    _cruise(rig, 0.5)
    rig.sim.set_faults(FaultConfig(silent_nodes=frozenset({7})))
    cycles = 0
    while rig.arm.state is DeviceState.ENABLED and cycles < 50:
        rig.command(QDOT, TWIST)
        rig.step()
        cycles += 1
    n = rig.arm.config.node_timeout_cycles
    assert cycles == n
    fault = rig.arm.fault
    assert fault is not None and fault.node == 7 and fault.kind is StopKind.NODE_SILENT
    assert f"joint3: no status for {n} cycles" in fault.reason
    FIGURES["silent_node_fault_cycles"] = cycles
    assert rig.base.state is DeviceState.ENABLED  # another device: its own decision
    faulted = rig.now
    ramp_arm, _ = _ramp_time(rig)
    others = [i for i, s in enumerate(ARM_JOINTS) if s.node != 7]
    while max(abs(rig.sim.joint_velocities()[i]) for i in others) >= STILL:
        rig.step()
        assert rig.now - faulted < 1.0
    assert rig.now - faulted <= ramp_arm + SLACK
    FIGURES["silent_node_others_stop_s"] = rig.now - faulted
    for _ in range(round(0.3 / ARM_DT)):  # node 7 hears nothing: its own timeout stops it
        rig.step()
    assert abs(rig.sim.joint_velocities()[2]) < STILL


def test_twenty_percent_frames_dropped_violates_no_limit(bus_url: str) -> None:
    faults = FaultConfig(drop=0.2, incoming=True)
    # N = 15: with 36 % of the command/status exchanges lost, N = 5 would trip in seconds
    patient = DeviceConfig(node_timeout_cycles=15)
    base_patient = DeviceConfig(node_timeout_cycles=15, period=0.02, max_step=0.04)
    rig = SimRig(bus_url, arm_config=patient, base_config=base_patient)
    try:
        rig.enable()
        rig.sim.set_faults(faults)
        worst = {"pos": 0.0, "vel": 0.0, "acc": 0.0, "cur": 0.0}
        prev = [0.0] * 5
        for k in range(round(6.0 / ARM_DT)):
            sign = 1.0 if (k * ARM_DT) % 3.0 < 1.5 else -1.0  # into each limit, then back
            rig.command([sign * 3.0] * 5, (sign * 2.0, 0.0, 0.0))
            rig.step()
            cmds = rig.arm.last_commands
            for i, spec in enumerate(ARM_JOINTS):
                q, v = rig.sim.joint_angles()[i], rig.sim.joint_velocities()[i]
                over = max(spec.lower - q, q - spec.upper, 0.0)  # type: ignore[operator]
                worst["pos"] = max(worst["pos"], over)
                worst["vel"] = max(worst["vel"], abs(v) - spec.max_velocity)
                cmd = spec.rpm_to_velocity(cmds[spec.node].value)
                worst["acc"] = max(
                    worst["acc"], abs(cmd - prev[i]) / ARM_DT - spec.max_acceleration
                )
                prev[i] = cmd
                amps = abs(rig.sim.controller(spec.node).current)
                worst["cur"] = max(worst["cur"], amps - spec.max_current)
        assert rig.arm.state is DeviceState.ENABLED, rig.arm.fault
        assert rig.sim.fault_counters().dropped > 0
        rpm_step = 2 * math.pi / 60 / 71 / ARM_DT  # one rpm of quantization, joint 4/5 [rad/s^2]
        assert worst["pos"] <= 1e-3  # [rad]: never past a limit (encoder/rpm quantization)
        assert worst["vel"] <= 2e-3  # [rad/s]
        assert worst["acc"] <= 2 * rpm_step  # [rad/s^2] commands ramp at the limit
        assert worst["cur"] <= 0.0  # [A]
        FIGURES.update({f"drop20_worst_{k}": v for k, v in worst.items()})
    finally:
        rig.close()


def test_nan_commands_refused_and_motors_stopped(rig: SimRig) -> None:
    rig.enable()
    _cruise(rig, 0.5)
    ramp_arm, ramp_base = _ramp_time(rig)
    with pytest.raises(CommandError, match="joint2: velocity nan"):
        rig.arm.set_joint_velocities([0.1, math.nan, 0.1, 0.1, 0.1])
    with pytest.raises(CommandError, match="vx"):
        rig.base.set_twist(math.inf, 0.0, 0.0)
    refused = rig.now
    while rig.motion() >= STILL:
        rig.step()
        assert rig.now - refused < 1.0
    assert rig.now - refused <= max(ramp_arm, ramp_base) + BASE_CONFIG.period + SLACK
    FIGURES["nan_stop_s"] = rig.now - refused
    for dev in (rig.arm, rig.base):
        assert dev.last_stop is not None and dev.last_stop.kind is StopKind.COMMAND_REFUSED
        assert dev.state is DeviceState.CONFIGURED  # needs an explicit enable()
    assert all(
        c.mode is ControllerMode.VELOCITY and c.value == 0 for c in rig.arm.last_commands.values()
    )


def test_controller_over_current_flag_faults_naming_the_node(rig: SimRig) -> None:
    rig.enable()
    rig.serve_mailbox()  # a lower current limit in joint 2's controller (TMCL 6, 300 mA)
    rig.arm.transport.mailbox(6, set_param(TmclParam.MAX_CURRENT, 300))
    rig.sim.stop()
    torque = 0.5 * ARM_JOINTS[1].torque_constant / ARM_JOINTS[1].gear_ratio  # 0.5 A
    cycles = 0
    while rig.arm.state is DeviceState.ENABLED and cycles < 20:
        rig.arm.set_joint_torques([0.0, torque, 0.0, 0.0, 0.0])
        rig.step()
        cycles += 1
    fault = rig.arm.fault
    assert fault is not None and fault.node == 6 and fault.kind is StopKind.NODE_ERROR
    assert "joint2: error flags OVER_CURRENT" in fault.reason
    assert cycles <= 2  # the first status that carries the flag
    for _ in range(round(0.5 / ARM_DT)):
        rig.step()
    assert max(map(abs, rig.sim.joint_velocities())) < STILL


def test_print_figures() -> None:
    """Runs last in this module: prints the measured figures (for ``pytest -s``)."""
    for key, value in sorted(FIGURES.items()):
        print(f"{key}: {value:.4f}")
    assert all(math.isfinite(v) for v in FIGURES.values())


def _clear_requests(recorder: can.BusABC) -> list[int]:
    """The nodes of the SAP 158 (clear timeout flag) requests seen on the bus, in order."""
    nodes = []
    while (msg := recorder.recv(0.0)) is not None:
        if msg.arbitration_id & ~0x7F == 0x600 and bytes(msg.data[:2]) == bytes([5, 158]):
            nodes.append(msg.arbitration_id & 0x7F)
    return nodes


def test_a_lost_clear_reply_clears_every_node_again_from_the_first() -> None:
    """``clear_timeouts``: a clear re-arms a controller's timeout, so when one reply is lost
    the nodes cleared before it would time out while it is waited for; the pass starts over
    from the first node, and the one that gets through clears them all (seed 6 loses the
    reply to the arm's last node in the first pass). The mailbox timeout (0.5 s) is far
    above a reply's time even on a loaded machine."""
    url = "virtual:clear-timeouts-lost"
    sim = SimulatedYoubot(open_bus(url), base=False, faults=FaultConfig(drop=0.15), seed=6,
                          owns_bus=True)  # fmt: skip
    recorder = can.Bus(interface="virtual", channel="clear-timeouts-lost")
    arm = Arm(CanTransport(open_bus(url)), config=DeviceConfig(mailbox_timeout=0.5))
    sim.start()
    try:
        clear_timeouts([arm])
    finally:
        sim.close()
        arm.transport.close()
    nodes = _clear_requests(recorder)
    recorder.shutdown()
    order = list(arm.nodes)
    assert len(nodes) >= 2 * len(order)  # a pass restarted
    starts = [i for i, n in enumerate(nodes) if n == order[0]]
    passes = [nodes[a:b] for a, b in zip(starts, [*starts[1:], len(nodes)], strict=True)]
    assert starts[0] == 0 and all(p == order[: len(p)] for p in passes)  # node order
    assert passes[-1] == order  # the last pass cleared every node


def test_a_node_that_never_answers_its_clear_faults_naming_it() -> None:
    url = "virtual:clear-timeouts-silent"
    silent = FaultConfig(silent_nodes=frozenset({7}))
    sim = SimulatedYoubot(open_bus(url), base=False, faults=silent, owns_bus=True)
    arm = Arm(CanTransport(open_bus(url)), config=DeviceConfig(mailbox_timeout=0.05))
    sim.start()
    try:
        with pytest.raises(DeviceFault, match=r"arm: mailbox failed .*3 passes") as exc:
            clear_timeouts([arm])
        assert exc.value.node == 7
    finally:
        sim.close()
        arm.transport.close()
