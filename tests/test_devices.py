"""Devices against controller frames crafted on a python-can bus (every interface present).

A small scripted peer ("the controllers") answers on the same bus in exact youBot frames:
mailbox replies from a thread while ``configure()``/``reset_fault()`` block, and STATUS /
FLAGS frames in lockstep after each ``write()``, so every cycle is deterministic.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
from collections.abc import Iterator

import can
import pytest

from youbot_hil.common.errors import CommandError, ConfigError, DeviceFault, DeviceStateError
from youbot_hil.driver import can_codec as cc
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.devices import (
    Arm,
    Base,
    DeviceConfig,
    DeviceState,
    HomingMethod,
    StopKind,
)
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus, StatusFlag
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest, TmclCommand, TmclParam

DT = 0.004
ARM_NODES = (5, 6, 7, 8, 9)


class Controllers:
    """The controller side of the bus, scripted by the test."""

    def __init__(self, bus: can.BusABC, nodes: tuple[int, ...]) -> None:
        self.bus = bus
        self.nodes = nodes
        self.positions = dict.fromkeys(nodes, 0)  # [ticks]
        self.currents = dict.fromkeys(nodes, 0)  # [mA]
        self.stalled: set[int] = set()  # nodes held by a stop: report 0 rpm
        self.flags = dict.fromkeys(nodes, 0)
        self.silent: set[int] = set()
        self.commands: dict[int, JointCommand] = {}
        self.history: list[dict[int, JointCommand]] = []
        self.requests: list[tuple[int, MailboxRequest]] = []
        self.mailbox_values: dict[tuple[int, int, int], int] = {}
        self.lose_requests: dict[int, int] = {}  # node -> how many next requests are lost

    def _handle(self, msg: can.Message) -> None:
        frame = cc.decode_frame(msg.arbitration_id, msg.data)
        if isinstance(frame, cc.CommandFrame):
            self.commands[frame.node] = frame.command
        elif isinstance(frame, cc.MailboxRequestFrame) and frame.node not in self.silent:
            if self.lose_requests.get(frame.node, 0) > 0:  # lost on the bus: no reply
                self.lose_requests[frame.node] -= 1
                return
            req = frame.request
            self.requests.append((frame.node, req))
            value = self.mailbox_values.get((req.command, req.type, req.motor), req.value)
            reply = MailboxReply(100, req.command, req.type, value)
            self._send(cc.encode_mailbox_reply(frame.node, reply))

    def _send(self, frame: tuple[int, bytes]) -> None:
        self.bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        """Answer mailbox requests from a thread while the body blocks on them."""
        stop = threading.Event()

        def loop() -> None:
            while not stop.is_set():
                msg = self.bus.recv(0.01)
                if msg is not None:
                    self._handle(msg)

        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def respond(self) -> dict[int, JointCommand]:
        """Take the frames the host sent; answer each non-silent node with FLAGS + STATUS."""
        self.commands = {}
        while (msg := self.bus.recv(0.2 if not self.commands else 0.0)) is not None:
            self._handle(msg)
            if len(self.commands) == len(self.nodes):
                break
        self.history.append(dict(self.commands))
        for node, cmd in self.commands.items():
            if node in self.silent:
                continue
            moving = cmd.mode is ControllerMode.VELOCITY and node not in self.stalled
            rpm = cmd.value if moving else 0
            status = JointStatus(self.positions[node], self.currents[node], rpm, self.flags[node])
            self._send(cc.encode_flags(node, self.flags[node]))
            self._send(cc.encode_status(node, status))
        return self.commands


class Rig:
    """A device, its controllers and a virtual time."""

    def __init__(self, device: Arm | Base, ctl: Controllers) -> None:
        self.dev, self.ctl, self.now = device, ctl, 0.0

    def configure(self) -> None:
        with self.ctl.serving():
            self.dev.configure()

    def step(self) -> dict[int, JointCommand]:
        self.now += DT
        self.dev.write(self.now)
        sent = self.ctl.respond()
        self.dev.read(self.now, timeout=0.2 if not self.ctl.silent else 0.0)
        return sent

    def enabled(self) -> Rig:
        self.configure()
        self.step()
        self.dev.enable()
        return self


@pytest.fixture
def arm_rig(bus_pair: tuple[can.BusABC, can.BusABC]) -> Rig:
    host, dev = bus_pair
    ctl = Controllers(dev, ARM_NODES)
    for spec in ARM_JOINTS:  # mid-range start
        ctl.positions[spec.node] = spec.angle_to_ticks((spec.lower + spec.upper) / 2)  # type: ignore[operator]
    arm = Arm(CanTransport(host, owns_bus=False), config=DeviceConfig(mailbox_timeout=0.5))
    return Rig(arm, ctl)


@pytest.fixture
def base_rig(bus_pair: tuple[can.BusABC, can.BusABC]) -> Rig:
    host, dev = bus_pair
    base = Base(CanTransport(host, owns_bus=False),
                config=DeviceConfig(period=DT, mailbox_timeout=0.5))  # fmt: skip
    return Rig(base, Controllers(dev, (1, 2, 3, 4)))


def _arm(rig: Rig) -> Arm:
    assert isinstance(rig.dev, Arm)
    return rig.dev


# --- lifecycle -------------------------------------------------------------------------
def test_lifecycle_and_configure_requests(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    assert arm.state is DeviceState.CONNECTED
    with pytest.raises(DeviceStateError, match="before configure"):
        arm.write(0.0)
    arm_rig.ctl.mailbox_values[(TmclCommand.FIRMWARE_VERSION, 1, 0)] = 0x064A0094
    arm_rig.configure()
    assert arm.state is DeviceState.CONFIGURED
    assert arm.firmware == dict.fromkeys(ARM_NODES, 0x064A0094)
    per_node = [(r.command, r.type, r.value) for n, r in arm_rig.ctl.requests if n == 7]
    assert per_node == [
        (TmclCommand.FIRMWARE_VERSION, 1, 0),
        (TmclCommand.SAP, TmclParam.MOTOR_CONTROLLER_TIMEOUT, 100),
        (TmclCommand.SAP, TmclParam.CLEAR_TIMEOUT_FLAG, 0),
    ]
    with pytest.raises(DeviceStateError, match="no status yet"):
        arm.enable()
    sent = arm_rig.step()  # CONFIGURED: zero velocity to every node
    assert {n: cc.encode_command(n, c)[1] for n, c in sent.items()} == dict.fromkeys(
        ARM_NODES, b"\0\0\0\0\x02"
    )
    arm.enable()
    assert arm.state is DeviceState.ENABLED
    with pytest.raises(DeviceStateError, match="configure"):
        arm.configure()


def test_commands_need_enabled(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    arm_rig.configure()
    with pytest.raises(DeviceStateError, match="needs enabled, state is configured"):
        arm.set_joint_velocities([0.0] * 5)
    with pytest.raises(DeviceStateError):
        arm.reset_fault()


def test_velocity_is_ramped_and_converted(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    arm.set_joint_velocities([1.0, 0.0, 0.0, 0.0, -1.0])
    sent = arm_rig.step()
    step = ARM_JOINTS[0].max_acceleration * DT  # first cycle: one acceleration step
    assert sent[5] == JointCommand(ControllerMode.VELOCITY, ARM_JOINTS[0].velocity_to_rpm(step))
    assert sent[9] == JointCommand(ControllerMode.VELOCITY, ARM_JOINTS[4].velocity_to_rpm(-step))
    assert sent[5].value < 0  # joint 1 is an inverse joint
    # what was commanded, in SI and the joints' own sense (the ramp starts there next time)
    commanded = arm.commanded_velocities
    assert commanded[0] == ARM_JOINTS[0].rpm_to_velocity(sent[5].value)
    assert commanded[0] == pytest.approx(step, abs=1e-3) and commanded[1:4] == (0.0, 0.0, 0.0)
    assert commanded[4] == pytest.approx(-step, abs=1e-3)
    # the next write ramps over the time since this one (a late cycle: further)
    cfg = arm.config
    assert arm.ramp_interval(arm_rig.now + 2.5 * cfg.period) == pytest.approx(2.5 * cfg.period)
    assert arm.ramp_interval(arm_rig.now + 100.0) == cfg.max_step
    for _ in range(400):
        arm.set_joint_velocities([10.0, 0.0, 0.0, 0.0, 0.0])  # far above the limit
        sent = arm_rig.step()
    assert sent[5].value == ARM_JOINTS[0].velocity_to_rpm(ARM_JOINTS[0].max_velocity)


def test_joint_state_in_si(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    arm_rig.ctl.positions[5] = -1000
    arm_rig.ctl.currents[5] = -500
    arm_rig.enabled()
    js = arm.joint_state
    spec = ARM_JOINTS[0]
    assert js.names[0] == "joint1"
    assert js.positions[0] == pytest.approx(spec.ticks_to_angle(-1000))
    assert js.currents[0] == pytest.approx(0.5)  # inverse joint: sign flipped
    assert js.torques[0] == pytest.approx(0.5 * 0.0335 * 156)
    assert js.stamp == pytest.approx(arm_rig.now)


# --- refusals ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "command",
    [
        lambda a: a.set_joint_velocities([0.0, math.nan, 0.0, 0.0, 0.0]),
        lambda a: a.set_joint_velocities([0.0, 0.0, math.inf, 0.0, 0.0]),
        lambda a: a.set_joint_velocities([0.0] * 4),
        lambda a: a.set_joint_positions([1.0, 1.0, -1.0, 1.0, 9.0]),
        lambda a: a.set_joint_torques([0.0, 0.0, 0.0, -math.inf, 0.0]),
    ],
)
def test_bad_commands_refused_and_arm_stops(arm_rig: Rig, command: object) -> None:
    arm = _arm(arm_rig.enabled())
    for _ in range(50):
        arm.set_joint_velocities([0.5] * 5)
        arm_rig.step()
    with pytest.raises(CommandError):
        command(arm)  # type: ignore[operator]
    assert arm.state is DeviceState.STOPPING
    assert arm.last_stop is not None and arm.last_stop.kind is StopKind.COMMAND_REFUSED
    rpms = []
    for _ in range(200):
        rpms.append(abs(arm_rig.step()[5].value))
    assert rpms[-1] == 0
    assert all(b <= a for a, b in itertools.pairwise(rpms))  # monotone ramp down
    assert arm.state is DeviceState.CONFIGURED
    with pytest.raises(DeviceStateError):
        arm.set_joint_velocities([0.0] * 5)  # needs an explicit enable


def test_torque_commands_clip_current(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    arm.set_joint_torques([100.0, 0.0, 0.0, 0.0, 0.0])
    sent = arm_rig.step()
    assert sent[5] == JointCommand(ControllerMode.CURRENT, -2500)  # 2.5 A limit, inverse


# --- watchdogs -----------------------------------------------------------------------------
def test_application_watchdog_ramps_to_zero(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    for _ in range(100):
        arm.set_joint_velocities([0.5] * 5)
        arm_rig.step()
    last_command = arm_rig.now
    stopped_at = None
    for _ in range(200):
        arm_rig.step()
        if arm.state is DeviceState.STOPPING and stopped_at is None:
            stopped_at = arm_rig.now
        if arm.state is DeviceState.CONFIGURED:
            break
    assert arm.last_stop is not None
    assert arm.last_stop.kind is StopKind.APPLICATION_WATCHDOG
    assert "timeout 50.0 ms" in arm.last_stop.reason
    assert stopped_at is not None
    assert 0.05 < stopped_at - last_command <= 0.05 + 2 * DT
    ramp = 0.5 / ARM_JOINTS[0].max_acceleration
    assert arm_rig.now - stopped_at <= ramp + 2 * DT
    assert all(c.value == 0 for c in arm_rig.ctl.history[-1].values())


def test_silent_node_faults_after_n_cycles(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    arm.config = DeviceConfig(node_timeout_cycles=4, app_timeout=1.0)
    arm_rig.ctl.silent.add(7)
    cycles = 0
    while arm.state is DeviceState.ENABLED and cycles < 20:
        arm.set_joint_velocities([0.1] * 5)
        arm_rig.step()
        cycles += 1
    assert cycles == 4
    fault = arm.fault
    assert fault is not None and fault.kind is StopKind.NODE_SILENT and fault.node == 7
    assert "joint3: no status for 4 cycles" in str(fault)
    assert "last commands" in str(fault)
    with pytest.raises(DeviceStateError, match="fault"):
        arm.set_joint_velocities([0.0] * 5)
    for _ in range(30):  # still commanding every node, ramping to zero
        sent = arm_rig.step()
        assert set(sent) == set(ARM_NODES)
    assert all(c == JointCommand(ControllerMode.VELOCITY, 0) for c in sent.values())


def test_error_flags_fault_naming_node(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    arm_rig.ctl.flags[8] = StatusFlag.TIMEOUT | StatusFlag.VELOCITY_MODE
    arm_rig.step()
    assert arm.state is DeviceState.FAULT
    assert arm.fault is not None and arm.fault.node == 8
    assert "joint4: error flags TIMEOUT" in arm.fault.reason
    # reset: clears the timeout flags by mailbox, back to CONFIGURED, explicit enable
    arm_rig.ctl.flags[8] = 0
    arm_rig.ctl.requests.clear()
    with arm_rig.ctl.serving():
        arm.reset_fault()
    assert arm.state is DeviceState.CONFIGURED and arm.fault is None
    assert {n for n, r in arm_rig.ctl.requests if r.type == TmclParam.CLEAR_TIMEOUT_FLAG} == set(
        ARM_NODES
    )
    arm_rig.step()
    arm.enable()
    assert arm.state is DeviceState.ENABLED


def test_measured_over_current_faults(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    arm.config = DeviceConfig(over_current_cycles=3)
    arm_rig.ctl.currents[6] = 2600  # above 2.5 A
    for _ in range(2):
        arm.set_joint_velocities([0.0] * 5)
        arm_rig.step()
    assert arm.state is DeviceState.ENABLED  # a spike is tolerated
    arm_rig.step()
    assert arm.fault is not None and arm.fault.kind is StopKind.OVER_CURRENT
    assert arm.fault.node == 6 and "2.600 A" in arm.fault.reason


def test_configure_names_a_dead_node(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    arm.config = DeviceConfig(mailbox_timeout=0.05)
    arm_rig.ctl.silent.add(6)
    with pytest.raises(DeviceFault, match="node 6") as info:
        arm_rig.configure()
    assert info.value.node == 6
    assert arm.state is DeviceState.CONNECTED


def test_configure_asks_again_when_a_request_is_lost(arm_rig: Rig) -> None:
    """A lossy bus: node 5 loses two requests in a row; with the default three attempts
    configure() still succeeds, each loss counted as a mailbox timeout."""
    arm = _arm(arm_rig)
    arm.config = DeviceConfig(mailbox_timeout=0.05)
    assert arm.config.mailbox_attempts == 3
    arm_rig.ctl.lose_requests[5] = 2
    arm_rig.configure()
    assert arm.state is DeviceState.CONFIGURED
    assert arm.transport.stats.mailbox_timeouts == 2
    assert arm_rig.ctl.lose_requests[5] == 0


def test_configure_gives_up_after_its_attempts(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    arm.config = DeviceConfig(mailbox_timeout=0.05, mailbox_attempts=2)
    arm_rig.ctl.lose_requests[6] = 2
    with pytest.raises(DeviceFault, match=r"node 6.*\(2 attempts\)") as info:
        arm_rig.configure()
    assert info.value.node == 6
    assert arm.state is DeviceState.CONNECTED
    with pytest.raises(ConfigError, match="mailbox_attempts"):
        DeviceConfig(mailbox_attempts=0)


# --- the stop path -----------------------------------------------------------------------
def test_stop_path_never_raises(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    arm.stop()  # CONNECTED: nothing to do
    arm_rig.enabled()
    arm.stop()
    assert arm.state is DeviceState.STOPPING
    assert arm.last_stop is not None and arm.last_stop.kind is StopKind.USER
    arm.close()
    arm.close()
    assert arm.state is DeviceState.CONNECTED
    last = arm_rig.ctl.respond()
    assert all(c == JointCommand(ControllerMode.VELOCITY, 0) for c in last.values())


def test_bus_failure_faults_and_close_still_safe(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    transport = arm.transport
    assert isinstance(transport, CanTransport)
    transport.bus.shutdown()  # the bus goes away under the device
    arm.set_joint_velocities([0.1] * 5)
    arm.write(arm_rig.now + DT)
    assert arm.state is DeviceState.FAULT
    assert arm.fault is not None and arm.fault.kind is StopKind.BUS
    assert "send failed" in arm.fault.reason
    arm.read(arm_rig.now + DT)  # a dead bus reads as silence, no exception
    arm.stop()
    arm.close()  # must not raise on a dead bus
    assert arm.state is DeviceState.CONNECTED


# --- homing --------------------------------------------------------------------------------
def test_manual_homing_sets_reference(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    arm_rig.configure()
    with pytest.raises(DeviceStateError):
        arm.home(HomingMethod.DRIVE_TO_STOP)  # needs ENABLED, and is explicit
    arm.home()
    sent = arm_rig.step()
    assert {n: cc.encode_command(n, c)[1] for n, c in sent.items()} == dict.fromkeys(
        ARM_NODES, b"\0\0\0\0\x04"
    )
    assert arm.homed
    assert all(c.mode is ControllerMode.VELOCITY for c in arm_rig.step().values())


def test_drive_to_stop_homing_on_current(arm_rig: Rig) -> None:
    arm = _arm(arm_rig.enabled())
    arm.home(HomingMethod.DRIVE_TO_STOP)
    assert arm.homing
    with pytest.raises(DeviceStateError, match="homing"):
        arm.set_joint_velocities([0.0] * 5)
    sent = {}
    for _ in range(30):  # longer than the application timeout: homing is the commander
        sent = arm_rig.step()
    assert arm.state is DeviceState.ENABLED
    # joint 1 (range positive, inverse) drives toward 0: negative joint velocity -> +rpm
    assert sent[5].value > 0
    assert sent[7].value > 0  # joint 3 (range negative, not inverse) drives up: +rpm
    for spec in ARM_JOINTS:  # every joint reaches its stop: current above its threshold
        arm_rig.ctl.currents[spec.node] = round(spec.homing_current * 1000) + 10
    sent = arm_rig.step()  # still moving: a current spike is not a stop
    assert not any(c.mode is ControllerMode.SET_POSITION_TO_REFERENCE for c in sent.values())
    arm_rig.ctl.stalled = set(arm_rig.ctl.nodes)  # now held by the stops
    for _ in range(3):  # a status one cycle late, then CONFIRM_CYCLES stalled reads
        sent = arm_rig.step()
    assert all(
        c == JointCommand(ControllerMode.SET_POSITION_TO_REFERENCE, 0) for c in sent.values()
    )
    assert arm.homed and not arm.homing


# --- gripper -------------------------------------------------------------------------------
def test_gripper_by_mailbox(arm_rig: Rig) -> None:
    arm = _arm(arm_rig)
    with pytest.raises(DeviceStateError):
        arm.open_gripper()
    arm_rig.configure()
    arm_rig.ctl.requests.clear()
    with arm_rig.ctl.serving():
        arm.set_gripper_spacing(0.0115)
        arm_rig.ctl.mailbox_values[(TmclCommand.GAP, 1, 0)] = 33000
        arm_rig.ctl.mailbox_values[(TmclCommand.GAP, 1, 1)] = 33000
        spacing = arm.gripper_spacing()
        with pytest.raises(CommandError, match="gripper"):
            arm.set_gripper_spacing(0.05)
    moves = [(n, r.command, r.type, r.motor, r.value) for n, r in arm_rig.ctl.requests][:2]
    assert moves == [(9, TmclCommand.MVP, 0, 0, 33000), (9, TmclCommand.MVP, 0, 1, 33000)]
    assert spacing == pytest.approx(0.0115)


# --- base ------------------------------------------------------------------------------------
def test_base_twist_keeps_direction_and_odometry(base_rig: Rig) -> None:
    base = base_rig.dev
    assert isinstance(base, Base)
    base_rig.enabled()
    base.set_twist(0.3, 0.0, 0.0)
    sent = base_rig.step()
    rpm = [sent[n].value for n in (1, 2, 3, 4)]
    assert rpm[0] == -rpm[1] == rpm[2] == -rpm[3] != 0  # forward: left wheels mirrored
    # the controllers report wheel angles of a 0.1 m forward move, in steps the wheels can
    # make in one cycle (a bigger step is a POSITION_JUMP fault)
    turn = 0.1 / 0.0475
    steps = 40  # 0.053 rad per 4 ms cycle: 13 rad/s, inside the 16.8 rad/s limit
    for k in range(1, steps + 1):
        for spec, sign in zip(BASE_WHEELS, (-1, 1, -1, 1), strict=True):
            base_rig.ctl.positions[spec.node] = spec.angle_to_ticks(sign * turn * k / steps)
        base.set_twist(0.3, 0.0, 0.0)
        base_rig.step()
    assert base.pose.x == pytest.approx(0.1, abs=1e-4)
    assert base.pose.y == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(CommandError, match="wz"):
        base.set_twist(0.0, 0.0, math.nan)
    assert base.state is DeviceState.STOPPING


def test_base_saturation_scales_all_wheels(base_rig: Rig) -> None:
    base = base_rig.dev
    assert isinstance(base, Base)
    base_rig.enabled()
    for _ in range(300):
        base.set_twist(5.0, 5.0, 0.0)  # far too fast: scaled, direction kept
        sent = base_rig.step()
    w = [BASE_WHEELS[i].rpm_to_velocity(sent[i + 1].value) for i in range(4)]
    assert max(abs(x) for x in w) == pytest.approx(BASE_WHEELS[0].max_velocity, rel=1e-3)
    assert w[1] == pytest.approx(-w[2], rel=1e-3) and abs(w[0]) < 1e-2  # vx = vy direction


def test_homing_ignores_a_current_spike_while_the_joint_moves() -> None:
    from youbot_hil.driver.devices.homing import CONFIRM_CYCLES, DriveToStop

    homing = DriveToStop.for_joints(ARM_JOINTS)
    moving = [homing.speed] * 5
    spike = [3.0] * 5  # above every threshold
    assert homing.update(spike, moving) == []  # moving: an acceleration transient
    still = [0.0] * 5
    for _ in range(CONFIRM_CYCLES - 1):
        assert homing.update(spike, still) == []
    assert homing.update(spike, still) == [0, 1, 2, 3, 4]
    assert homing.finished


def test_base_predicted_twist_ramps_to_the_commands_written_since_the_read(base_rig: Rig) -> None:
    """TPIK2 runs between base reads: the prediction ramps from where the wheels were at a
    write to its command, at the driver's acceleration limit; a measurement inside that
    ramp restarts it, one beyond it (a blocked base) stays in it as an offset, so a blocked
    base stays blocked in the prediction."""
    base = base_rig.dev
    assert isinstance(base, Base)
    base_rig.enabled()
    base.set_twist(0.2, 0.0, 0.0)
    base_rig.now += DT
    written = base_rig.now
    base.write(written)  # written, not yet measured: the wheels have not moved
    assert base.twist.vx == 0.0
    assert base.predicted_twist_at(written).vx == pytest.approx(0.0, abs=1e-9)
    first = base.predicted_twist_at(written + 10 * DT).vx  # the ramp done: the command
    assert 0.0 < first <= 0.2  # the slewed command's first step
    one = base.predicted_twist_at(written + DT).vx  # (the command is rounded to whole rpm)
    assert one == pytest.approx(first, rel=0.05)
    half = base.predicted_twist_at(written + DT / 2).vx
    assert half == pytest.approx(one / 2, rel=1e-6)  # ramping at the acceleration limit
    base_rig.ctl.respond()
    base.read(base_rig.now, timeout=0.2)
    assert base.twist.vx == pytest.approx(first, rel=1e-2)  # this firmware answers at once
    now = base.predicted_twist_at(base_rig.now).vx
    assert now == pytest.approx(base.twist.vx, abs=1e-9)  # the measurement wins
    base_rig.ctl.stalled.update({1, 2, 3, 4})  # the wheels are held: they report 0 rpm
    base.set_twist(0.2, 0.0, 0.0)
    base_rig.step()
    assert base.twist.vx == 0.0
    assert base.predicted_twist_at(base_rig.now).vx == pytest.approx(0.0, abs=1e-9)
    for _ in range(5):  # blocked: the commands ramp on, the prediction does not follow
        base.set_twist(0.2, 0.0, 0.0)
        base_rig.step()
        assert base.predicted_twist_at(base_rig.now).vx == pytest.approx(0.0, abs=1e-9)
    commanded = base.commanded_velocities
    base.set_twist(0.2, 0.0, 0.0)
    base_rig.now += DT
    base.write(base_rig.now)
    assert abs(base.commanded_velocities[0]) > abs(commanded[0])  # still ramping up
    step = base.predicted_twist_at(base_rig.now + DT).vx
    # only the commands' change since the sample the last status shows is added (the
    # status was sampled as the write before this one arrived: two steps of the ramp)
    assert 0.0 < step < 2 * first + 1e-9
