"""``youbot-hil home``: set the arm's joint zeros.

Default, as KUKA's operating instructions ask: manual homing. Move every joint by hand to
its mechanical stop with the drives off, then run ``youbot-hil home``: the current encoder
positions become zero. ``--drive-to-stop`` runs the official driver's calibration instead
(each joint driven slowly into its stop until its current passes a threshold); it moves
the arm on its own, so it also needs ``--i-am-watching``.
"""

from __future__ import annotations

import argparse
import sys

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import CommandError, DeviceFault
from youbot_hil.driver.devices import Arm, DeviceState, HomingMethod
from youbot_hil.driver.devices.homing import HOMING_TIMEOUT
from youbot_hil.tools.cli.hardware import Hardware, add_hardware_arguments, open_hardware
from youbot_hil.tools.cli.jog import format_states

SETTLE_CYCLES = 5
FIRST_STATUS_TIMEOUT = 0.1  # [s] wait for every node's first status after configure()


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil home``."""
    add_hardware_arguments(p)
    p.add_argument(
        "--drive-to-stop",
        action="store_true",
        help="drive each joint into its stop until its current passes the threshold",
    )
    p.add_argument(
        "--i-am-watching",
        action="store_true",
        help="confirm that the arm is free to move and someone watches it (drive-to-stop)",
    )
    p.set_defaults(func=run)


def _cycles(arm: Arm, clock: WallClock, n: int) -> None:
    period = arm.config.period
    for _ in range(n):
        arm.cycle(clock.now(), timeout=period / 2)
        clock.sleep_until(clock.now() + period / 2)


def home(hw: Hardware, drive_to_stop: bool) -> Arm:
    """Home the arm on ``hw``; returns the arm (closed) for inspection."""
    clock = WallClock()
    arm = Arm(hw.transport, hw.config.arm_specs(), hw.device_config())
    t0 = clock.now()
    arm.configure()
    arm.cycle(clock.now(), timeout=FIRST_STATUS_TIMEOUT)
    print(format_states("arm before homing", arm.joint_state, t0))
    try:
        if drive_to_stop:
            _drive_to_stop(arm, clock)
        else:
            arm.home(HomingMethod.MANUAL)
            _cycles(arm, clock, SETTLE_CYCLES)
    finally:
        arm.stop()
        _cycles(arm, clock, SETTLE_CYCLES)
        arm.close()
    print(format_states("arm after homing", arm.joint_state, t0))
    if arm.fault is not None:
        raise DeviceFault(str(arm.fault), arm.fault.node)
    return arm


def _drive_to_stop(arm: Arm, clock: WallClock) -> None:
    arm.enable()
    arm.home(HomingMethod.DRIVE_TO_STOP)
    deadline = clock.now() + HOMING_TIMEOUT + 1.0
    next_t = clock.now()
    while arm.homing and arm.state is DeviceState.ENABLED and clock.now() < deadline:
        arm.cycle(clock.now(), timeout=arm.config.period / 2)
        cur = " ".join(f"{c:6.2f}" for c in arm.joint_state.currents)
        if sys.stderr.isatty():
            print(f"\r  homing: currents [A] {cur}", end="", file=sys.stderr, flush=True)
        next_t += arm.config.period
        clock.sleep_until(next_t)
    print(file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``youbot-hil home``."""
    if args.drive_to_stop and not args.i_am_watching:
        raise CommandError(
            "--drive-to-stop moves every joint into its mechanical stop on its own; "
            "add --i-am-watching once the arm is free and someone watches it"
        )
    with open_hardware(args) as hw:
        method = "drive-to-stop" if args.drive_to_stop else "manual"
        print(f"homing the arm ({method}) on {hw.description}")
        home(hw, args.drive_to_stop)
    return 0
