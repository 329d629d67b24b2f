"""The simulated motor-controller firmware: modes, limits, stops, timeout latch, TMCL bytes."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.can_codec import FlagsFrame, StatusFrame, decode_frame
from youbot_hil.driver.can_layout import FLAGS_EVERY, MessageKind, split_id
from youbot_hil.driver.process_image import ControllerMode, JointCommand, StatusFlag
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS, GRIPPER, TWO_PI
from youbot_hil.driver.tmcl import (
    MailboxRequest,
    TmclCommand,
    TmclParam,
    TmclStatus,
    clear_timeout_flag,
    get_param,
    set_param,
)
from youbot_hil.sim_backend.motor_controller import (
    FIRMWARE_VALUE,
    ControllerConfig,
    MotorController,
)

J1 = ARM_JOINTS[0]  # inverse, gear 1/156, node 5
J3 = ARM_JOINTS[2]  # not inverse, node 7
WHEEL = BASE_WHEELS[0]
VEL = ControllerMode.VELOCITY
QUIET = ControllerConfig(timeout_ms=0)  # no communication timeout: long advance() gaps are fine


def vel(rpm: int) -> JointCommand:
    return JointCommand(VEL, rpm)


def status_of(frames: list[tuple[int, bytes]]) -> StatusFrame:
    last = decode_frame(*frames[-1])
    assert isinstance(last, StatusFrame)
    return last


def flags_now(ctrl: MotorController) -> StatusFlag:
    return StatusFlag(ctrl.status().flags)


def mbx(ctrl: MotorController, req: MailboxRequest, now: float) -> tuple[int, int]:
    arbitration_id, data = ctrl.mailbox(req, now)
    assert arbitration_id == 0x580 + ctrl.node
    status, command, type_, value = struct.unpack(">BBBi", data)
    assert (command, type_) == (req.command, req.type)
    return status, value


def test_first_reply_exact_bytes() -> None:
    ctrl = MotorController(WHEEL)  # node 1, angle 0
    frames = ctrl.command(vel(100), 0.0)
    assert frames == [
        (0x201, bytes.fromhex("10820000")),  # MOTOR_HALTED|VELOCITY_MODE|INITIALIZED
        (0x281, bytes.fromhex("0000000064000000")),  # target pos 0, target vel 100
        (0x301, bytes.fromhex("0000000000000000")),
        (0x181, bytes.fromhex("0000000000000000")),
    ]


def test_reply_order_and_flags_cadence() -> None:
    ctrl = MotorController(WHEEL)
    last_flags = None
    for i in range(3 * FLAGS_EVERY):
        frames = ctrl.command(vel(0), i * 0.004)
        kinds = [split_id(f[0]) for f in frames]
        assert kinds[-1] == (MessageKind.STATUS, 1)
        assert [k for k in kinds if k and k[0] == MessageKind.STATUS] == [kinds[-1]]
        flags = [decode_frame(*f) for f in frames if f[0] == 0x201]
        if i % FLAGS_EVERY == 0:
            assert len(flags) == 1
        if flags:
            assert isinstance(flags[0], FlagsFrame)
            last_flags = flags[0].flags
        assert last_flags == ctrl.status().flags


def test_velocity_loop_respects_acceleration_limit() -> None:
    ctrl = MotorController(WHEEL)
    accel = ctrl.acceleration  # [rpm/s]
    ctrl.command(vel(3000), 0.0)
    for k in range(1, 40):
        t = k * 0.01
        s = status_of(ctrl.command(vel(3000), t))
        assert abs(s.velocity - min(3000, accel * t)) <= 1
    for k in range(40, 200):
        s = status_of(ctrl.command(vel(3000), k * 0.01))
    assert s.velocity == 3000


def test_sap_acceleration_changes_the_ramp() -> None:
    ctrl = MotorController(WHEEL, config=QUIET)
    assert mbx(ctrl, set_param(TmclParam.ACCELERATION, 1000), 0.0) == (TmclStatus.OK, 1000)
    ctrl.command(vel(2000), 0.0)
    assert abs(status_of(ctrl.command(vel(2000), 0.5)).velocity - 500) <= 1


@settings(max_examples=40, deadline=None)
@given(
    rpm=st.integers(-3000, 3000),
    duration=st.floats(0.001, 1.0),
    angle=st.floats(-10.0, 10.0),
)
def test_encoder_is_quantized_to_whole_ticks(rpm: int, duration: float, angle: float) -> None:
    ctrl = MotorController(WHEEL, angle=angle, config=QUIET)
    ctrl.command(vel(rpm), 0.0)
    ctrl.advance(duration)
    true_ticks = ctrl.angle / (WHEEL.gear_ratio * TWO_PI) * WHEEL.ticks_per_rev
    status = ctrl.status()
    assert status.position == math.floor(true_ticks + 1e-9) or status.position == math.floor(
        true_ticks - 1e-9
    )
    # the kinematics: ramp at the acceleration limit, then cruise
    a = ctrl.acceleration
    t_ramp = min(duration, abs(rpm) / a)
    travel_rpm_s = math.copysign(0.5 * a * t_ramp**2, rpm) + (duration - t_ramp) * (
        rpm if t_ramp < duration else 0.0
    )
    expected = WHEEL.angle_to_ticks(angle) + travel_rpm_s / 60.0 * WHEEL.ticks_per_rev
    assert abs(status.position - expected) <= 2.0


def test_inverse_joint_reports_in_controller_direction() -> None:
    ctrl = MotorController(J1, angle=1.0, config=QUIET)
    assert abs(ctrl.status().position - J1.angle_to_ticks(1.0)) <= 1
    assert ctrl.status().position < 0  # J1 is inverse
    ctrl.command(vel(-500), 0.0)  # negative rpm = positive joint velocity on J1
    ctrl.advance(0.5)
    assert ctrl.velocity > 0
    assert ctrl.angle > 1.0


def test_stop_raises_current_and_over_current() -> None:
    ctrl = MotorController(J1, angle=0.2)
    stop = 0.0  # the home-side stop is the driver convention's zero
    t, homing_seen = 0.0, None
    while t < 3.0:
        t += 0.004
        frames = ctrl.command(vel(300), t)  # +rpm = towards the lower stop on inverse J1
        if homing_seen is None and abs(status_of(frames).current) > J1.homing_current * 1000:
            homing_seen = flags_now(ctrl)
    assert ctrl.angle == pytest.approx(stop, abs=1e-9)
    assert homing_seen is not None and not homing_seen & StatusFlag.OVER_CURRENT
    flags = flags_now(ctrl)
    assert flags & StatusFlag.OVER_CURRENT
    assert flags & StatusFlag.MOTOR_HALTED
    assert abs(ctrl.status().current) == ctrl.max_current
    # backing off the stop clears the over-current
    ctrl.command(vel(-300), t)
    ctrl.command(vel(-300), t + 0.2)
    assert not flags_now(ctrl) & StatusFlag.OVER_CURRENT
    assert ctrl.angle > stop


def test_upper_stop_of_a_non_inverse_joint() -> None:
    ctrl = MotorController(J3, angle=-0.2)
    t = 0.0
    for _ in range(500):
        t += 0.004
        ctrl.command(vel(1000), t)
    assert ctrl.angle == pytest.approx(0.0, abs=1e-9)  # J3's home stop (its range is negative)
    assert flags_now(ctrl) & StatusFlag.OVER_CURRENT


def test_far_stop_lies_beyond_the_far_limit() -> None:
    ctrl = MotorController(J1, angle=J1.upper - 0.05)  # type: ignore[operator]
    t = 0.0
    for _ in range(500):
        t += 0.004
        ctrl.command(vel(-1000), t)  # -rpm = away from home on inverse J1
    assert ctrl.angle == pytest.approx(J1.upper + ctrl.config.stop_margin)  # type: ignore[operator]
    assert flags_now(ctrl) & StatusFlag.OVER_CURRENT


def test_wheel_has_no_stops() -> None:
    ctrl = MotorController(WHEEL, config=QUIET)
    ctrl.command(vel(3000), 0.0)
    for k in range(1, 101):
        ctrl.command(vel(3000), k * 0.05)
    assert ctrl.angle > 50.0  # 5 s at 3000 rpm is ~61 rad of wheel
    assert not flags_now(ctrl) & StatusFlag.OVER_CURRENT


def test_current_estimate_grows_with_acceleration_and_speed() -> None:
    ctrl = MotorController(WHEEL, config=QUIET)
    ctrl.command(vel(3000), 0.0)
    accelerating = ctrl.status().current
    ctrl.advance(0.1)
    accelerating = ctrl.status().current
    ctrl.advance(3.0)
    cruising = ctrl.status().current
    ctrl.command(vel(0), 3.1)
    ctrl.advance(3.2)
    braking = ctrl.status().current
    assert accelerating > cruising > 0
    assert braking < cruising


def test_position_mode_reaches_target_without_overshoot() -> None:
    ctrl = MotorController(J3, angle=-1.0, config=QUIET)
    target = J3.angle_to_ticks(-2.0)
    ctrl.command(JointCommand(ControllerMode.POSITION, target), 0.0)
    peak, positions = 0, []
    for k in range(1, 1500):
        s = status_of(ctrl.command(JointCommand(ControllerMode.NO_MORE_ACTION), k * 0.004))
        peak = max(peak, abs(s.velocity))
        positions.append(s.position)
    assert ctrl.status().position == target
    assert flags_now(ctrl) & StatusFlag.POSITION_REACHED
    assert flags_now(ctrl) & StatusFlag.POSITION_MODE
    assert peak <= ctrl.max_positioning_velocity
    assert min(positions) >= target  # moving down, never below the target


def test_current_mode_drives_the_motor() -> None:
    ctrl = MotorController(WHEEL, config=QUIET)
    ctrl.command(JointCommand(ControllerMode.CURRENT, 1500), 0.0)
    ctrl.advance(0.5)
    assert ctrl.velocity > 0
    assert ctrl.status().current == 1500
    assert flags_now(ctrl) & StatusFlag.TORQUE_MODE


def test_set_position_to_reference_moves_only_the_encoder() -> None:
    ctrl = MotorController(J1, angle=1.0, config=QUIET)
    ctrl.command(JointCommand(ControllerMode.SET_POSITION_TO_REFERENCE, 0), 0.0)
    assert ctrl.status().position == 0
    assert ctrl.angle == pytest.approx(1.0)
    assert mbx(ctrl, set_param(TmclParam.ACTUAL_POSITION, 1234), 0.0)[0] == TmclStatus.OK
    assert ctrl.status().position == 1234


def test_no_more_action_keeps_the_motion() -> None:
    ctrl = MotorController(WHEEL, config=QUIET)
    ctrl.command(vel(1000), 0.0)
    ctrl.command(JointCommand(ControllerMode.NO_MORE_ACTION, 0), 0.5)
    ctrl.advance(1.0)
    assert ctrl.status().velocity == 1000
    ctrl.command(JointCommand(ControllerMode.MOTOR_STOP, 0), 1.0)
    ctrl.advance(3.0)
    assert ctrl.status().velocity == 0


def test_initialize_mode_is_required_when_uninitialized() -> None:
    ctrl = MotorController(WHEEL, config=ControllerConfig(initialized=False, timeout_ms=0))
    ctrl.command(vel(1000), 0.0)
    ctrl.advance(0.5)
    assert ctrl.velocity == 0.0
    assert not flags_now(ctrl) & StatusFlag.INITIALIZED
    ctrl.command(JointCommand(ControllerMode.INITIALIZE), 0.5)
    ctrl.command(JointCommand(ControllerMode.INITIALIZE), 0.6)
    assert flags_now(ctrl) & StatusFlag.INITIALIZED
    ctrl.command(vel(1000), 0.6)
    ctrl.advance(0.7)
    assert ctrl.velocity > 0


def _run_then_go_quiet(ctrl: MotorController) -> float:
    t = 0.0
    for _ in range(50):
        t += 0.004
        ctrl.command(vel(2000), t)
    return t


def test_timeout_latches_stops_and_ignores_motion_until_cleared() -> None:
    ctrl = MotorController(WHEEL)
    t = _run_then_go_quiet(ctrl)
    ctrl.advance(t + 0.099)
    assert not flags_now(ctrl) & StatusFlag.TIMEOUT
    ctrl.advance(t + 0.101)
    assert flags_now(ctrl) & StatusFlag.TIMEOUT
    assert ctrl.timed_out
    ctrl.advance(t + 2.0)
    assert ctrl.status().velocity == 0
    frames = ctrl.command(vel(2000), t + 2.0)  # still answered, but ignored
    assert status_of(frames).velocity == 0
    ctrl.advance(t + 2.5)
    assert ctrl.velocity == 0.0
    assert flags_now(ctrl) & StatusFlag.TIMEOUT
    assert mbx(ctrl, clear_timeout_flag(), t + 2.5) == (TmclStatus.OK, 0)
    assert not flags_now(ctrl) & StatusFlag.TIMEOUT
    ctrl.command(vel(2000), t + 2.5)
    ctrl.command(vel(2000), t + 2.55)
    assert ctrl.velocity > 0


def test_timeout_brakes_at_the_acceleration_limit() -> None:
    ctrl = MotorController(WHEEL)
    t = _run_then_go_quiet(ctrl)
    v_at_latch = ctrl.status().velocity + 0  # velocity at the last command
    ctrl.advance(t + 0.1 + 0.05)
    expected = v_at_latch - ctrl.acceleration * 0.05
    assert abs(ctrl.status().velocity - expected) <= 2


def test_sap_90_sets_and_disables_the_timeout() -> None:
    ctrl = MotorController(WHEEL)
    assert mbx(ctrl, get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT), 0.0) == (TmclStatus.OK, 100)
    assert mbx(ctrl, set_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT, 500), 0.0)[0] == TmclStatus.OK
    t = _run_then_go_quiet(ctrl)
    ctrl.advance(t + 0.4)
    assert not ctrl.timed_out
    ctrl.advance(t + 0.6)
    assert ctrl.timed_out
    ctrl.mailbox(clear_timeout_flag(), t + 0.6)
    ctrl.mailbox(set_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT, 0), t + 0.6)
    ctrl.advance(t + 100.0)
    assert not ctrl.timed_out


def test_timeout_is_armed_by_the_first_command() -> None:
    ctrl = MotorController(WHEEL)
    ctrl.advance(10.0)
    assert not ctrl.timed_out


def test_mailbox_exact_reply_bytes() -> None:
    ctrl = MotorController(ARM_JOINTS[4], angle=1.0, gripper=GRIPPER)  # node 9
    cases = [
        (get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT), "64065a00000064"),
        (clear_timeout_flag(), "64059e00000000"),
        (MailboxRequest(TmclCommand.GAP, 200, 0, 0), "0306c800000000"),
        (MailboxRequest(TmclCommand.FIRMWARE_VERSION, 1, 0, 0), "648801064a0094"),
        (MailboxRequest(TmclCommand.GGP, 1, 0, 0), "020a0100000000"),
        (set_param(TmclParam.MAX_CURRENT, -5), "040506fffffffb"),
        (MailboxRequest(TmclCommand.MVP, 0, 1, 33000), "640400000080e8"),
    ]
    for req, expected in cases:
        assert ctrl.mailbox(req, 0.0) == (0x589, bytes.fromhex(expected)), req
    assert FIRMWARE_VALUE == 0x064A0094


def test_mailbox_rejects_other_motors_on_plain_nodes() -> None:
    ctrl = MotorController(WHEEL)
    assert mbx(ctrl, get_param(TmclParam.MAX_CURRENT, motor=1), 0.0)[0] == TmclStatus.INVALID_VALUE
    assert mbx(ctrl, set_param(TmclParam.ERROR_AND_STATUS, 1), 0.0)[0] == TmclStatus.WRONG_TYPE
    status, flags = mbx(ctrl, get_param(TmclParam.ERROR_AND_STATUS), 0.0)
    assert status == TmclStatus.OK and flags == ctrl.status().flags
    assert mbx(ctrl, get_param(TmclParam.MAX_CURRENT), 0.0) == (
        TmclStatus.OK,
        round(WHEEL.max_current * 1000),
    )


def test_gripper_bars_move_at_a_finite_speed() -> None:
    ctrl = MotorController(ARM_JOINTS[4], gripper=GRIPPER)
    bars = ctrl.gripper
    assert bars is not None
    for bar in (0, 1):
        ctrl.mailbox(MailboxRequest(TmclCommand.MVP, 0, bar, GRIPPER.counts_full_travel), 0.0)
    ctrl.advance(0.25)
    status, pos = mbx(ctrl, get_param(TmclParam.ACTUAL_POSITION, motor=0), 0.25)
    assert status == TmclStatus.OK
    assert pos == pytest.approx(0.25 * GRIPPER.counts_full_travel, abs=2)
    assert 0.0 < bars.spacing() < GRIPPER.max_spacing
    ctrl.advance(2.0)
    assert bars.spacing() == pytest.approx(GRIPPER.max_spacing)
    assert mbx(ctrl, get_param(TmclParam.TARGET_POSITION, motor=1), 2.0)[1] == 66000
    assert ctrl.angle == 0.0  # the joint did not move


def test_mvp_moves_a_plain_joint_in_position_mode() -> None:
    ctrl = MotorController(J3, angle=-1.0, config=QUIET)
    target = J3.angle_to_ticks(-1.5)
    assert mbx(ctrl, MailboxRequest(TmclCommand.MVP, 0, 0, target), 0.0) == (TmclStatus.OK, target)
    ctrl.advance(5.0)
    assert ctrl.status().position == target


def test_bad_initial_angle_is_refused() -> None:
    with pytest.raises(ConfigError):
        MotorController(J1, angle=math.nan)
    with pytest.raises(ConfigError):
        ControllerConfig(timeout_ms=-1)


@settings(max_examples=60, deadline=None)
@given(
    mode=st.sampled_from(
        [
            ControllerMode.VELOCITY,
            ControllerMode.POSITION,
            ControllerMode.CURRENT,
            ControllerMode.MOTOR_STOP,
        ]
    ),
    value=st.integers(-20_000, 20_000),
    duration=st.floats(0.0, 0.5),
    stuck=st.booleans(),
)
def test_status_image_is_the_packed_status(
    mode: ControllerMode, value: int, duration: float, stuck: bool
) -> None:
    """The EtherCAT firmware's fast path (status_image) and the object (status().pack())
    give the same 32 bytes in every state: one image, two ways to build it."""
    ctrl = MotorController(J1, angle=0.3)
    ctrl.take(JointCommand(mode, value), 0.0)
    ctrl.advance(duration)
    ctrl.set_stuck_encoder(stuck)
    ctrl.advance(duration + 0.2)  # past the 100 ms timeout too: the latched flag
    assert ctrl.status_image() == ctrl.status().pack()
    assert len(ctrl.status_image()) == 32


def _controller_state(c: MotorController) -> tuple[object, ...]:
    return (c._pos, c._vel, c._current, c._stall, c._over_current, c._t, c.status())


@settings(max_examples=150, deadline=None)
@given(
    joint=st.sampled_from([J1, J3, WHEEL]),
    angle=st.floats(-2.0, 2.0),
    rpms=st.lists(st.integers(-9000, 9000), min_size=1, max_size=4),
    gaps=st.lists(st.floats(1e-4, 0.05), min_size=4, max_size=12),
    stop_at=st.integers(0, 12),
)
def test_cruising_is_the_substeps_bit_for_bit(
    joint: object, angle: float, rpms: list[int], gaps: list[float], stop_at: int
) -> None:
    """The cruise fast path (a joint at its velocity target between commands) gives exactly
    the state every substep gives: position, velocity, current, flags; into a limit too."""
    from youbot_hil.driver.specs import JointSpec

    assert isinstance(joint, JointSpec)
    fast = MotorController(joint, angle=angle * 0.5, config=QUIET)
    slow = MotorController(joint, angle=angle * 0.5, config=QUIET)
    slow.cruise = False
    t = 0.0
    for i, gap in enumerate(gaps):
        if i < len(rpms):
            command = vel(rpms[i]) if i != stop_at else JointCommand(ControllerMode.MOTOR_STOP, 0)
            fast.take(command, t)
            slow.take(command, t)
        t += gap
        fast.advance(t)
        slow.advance(t)
        assert _controller_state(fast) == _controller_state(slow)
