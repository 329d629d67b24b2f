"""``youbot-hil home`` against the simulated youBot: manual and drive-to-stop homing."""

from __future__ import annotations

import pytest
from conftest import StallWatch, assert_timing_stop

from youbot_hil.common.errors import CommandError, DeviceFault
from youbot_hil.tools.cli.hardware import open_hardware
from youbot_hil.tools.cli.home import home
from youbot_hil.tools.cli.main import build_parser


def test_manual_homing_makes_the_current_position_zero() -> None:
    args = build_parser().parse_args(["home", "--bus", "virtual:home-manual", "--with-sim"])
    with open_hardware(args) as hw:
        assert hw.sim is not None
        truth = hw.sim.joint_angles()
        arm = home(hw, drive_to_stop=False)
        assert hw.sim.joint_angles() == pytest.approx(truth, abs=1e-9)  # nothing moved
    assert arm.homed and arm.fault is None
    assert arm.joint_state.positions == pytest.approx([0.0] * 5, abs=1e-9)


def test_drive_to_stop_homes_without_a_fault(stalls: StallWatch) -> None:
    """The CLI path on the wall clock. That every joint ends exactly in its stop is
    asserted deterministically in lockstep by tests/test_driver_sim.py.

    A loaded machine may stall this process beyond the controllers' 100 ms timeout (or the
    node watchdog); the arm must then stop on that timing fault, which is what it is for. So
    a fault is accepted only as a timing fault after a measured stall beyond that timeout."""
    argv = ["home", "--bus", "virtual:home-dts", "--with-sim", "--drive-to-stop", "--i-am-watching"]
    args = build_parser().parse_args(argv)
    with open_hardware(args) as hw:
        assert hw.sim is not None
        try:
            arm = home(hw, drive_to_stop=True)
        except DeviceFault as exc:
            assert_timing_stop(stalls, exc)
            return
    assert arm.homed and arm.fault is None  # the stall's OVER_CURRENT flag is expected
    assert arm.joint_state.positions == pytest.approx([0.0] * 5, abs=3e-3)


def test_drive_to_stop_needs_explicit_confirmation() -> None:
    args = build_parser().parse_args(["home", "--bus", "virtual:home-no", "--drive-to-stop"])
    with pytest.raises(CommandError, match="i-am-watching"):
        args.func(args)
