"""``youbot-hil home`` against the simulated youBot: manual and drive-to-stop homing."""

from __future__ import annotations

import pytest

from tools.cli import build_parser
from tools.cmd_home import home
from tools.hardware import open_hardware
from youbot_common.errors import CommandError
from youbot_driver.specs import ARM_JOINTS


def test_manual_homing_makes_the_current_position_zero() -> None:
    args = build_parser().parse_args(["home", "--bus", "virtual:home-manual", "--with-sim"])
    with open_hardware(args) as hw:
        assert hw.sim is not None
        truth = hw.sim.joint_angles()
        arm = home(hw, drive_to_stop=False)
        assert hw.sim.joint_angles() == pytest.approx(truth, abs=1e-9)  # nothing moved
    assert arm.homed and arm.fault is None
    assert arm.joint_state.positions == pytest.approx([0.0] * 5, abs=1e-9)


def test_drive_to_stop_finds_the_stops_without_a_fault() -> None:
    argv = ["home", "--bus", "virtual:home-dts", "--with-sim", "--drive-to-stop", "--i-am-watching"]
    args = build_parser().parse_args(argv)
    with open_hardware(args) as hw:
        assert hw.sim is not None
        arm = home(hw, drive_to_stop=True)
        angles = hw.sim.joint_angles()
    assert arm.homed and arm.fault is None  # the stall's OVER_CURRENT flag is expected
    assert arm.joint_state.positions == pytest.approx([0.0] * 5, abs=3e-3)
    for angle, spec in zip(angles, ARM_JOINTS, strict=True):
        assert spec.lower is not None and spec.upper is not None
        home_limit = spec.lower if spec.lower > 0 else spec.upper
        assert abs(angle) < abs(home_limit) + 0.02  # at (or in) the mechanical stop


def test_drive_to_stop_needs_explicit_confirmation() -> None:
    args = build_parser().parse_args(["home", "--bus", "virtual:home-no", "--drive-to-stop"])
    with pytest.raises(CommandError, match="i-am-watching"):
        args.func(args)
