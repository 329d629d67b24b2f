"""``youbot-hil jog`` against the simulated youBot over a virtual bus."""

from __future__ import annotations

import argparse

import pytest
from conftest import StallWatch, assert_timing_stop, exit_code

from youbot_hil.common.errors import DeviceFault
from youbot_hil.driver.devices import DeviceState
from youbot_hil.tools.cli.hardware import open_hardware
from youbot_hil.tools.cli.jog import jog
from youbot_hil.tools.cli.main import build_parser, main


def _args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["jog", *argv])


def test_joint_jog_moves_only_that_joint_and_stops(stalls: StallWatch) -> None:
    args = _args(
        "--bus", "virtual:jog-joint", "--with-sim", "joint", "2", "0.3", "--duration", "0.5"
    )
    with open_hardware(args) as hw:
        assert hw.sim is not None
        before = hw.sim.joint_angles()
        try:
            dev = jog(hw, args)
        except DeviceFault as exc:  # a stall beyond a timeout on a loaded machine: a stop
            assert_timing_stop(stalls, exc)
        else:
            assert dev.state is DeviceState.CONNECTED
            assert dev.fault is None
            assert max(abs(v) for v in hw.sim.joint_velocities()) < 1e-6
        after = hw.sim.joint_angles()
    moved = [a - b for a, b in zip(after, before, strict=True)]
    # 0.3 rad/s for 0.5 s plus the ramps (1.5 rad/s^2): ~0.15 rad; a loaded machine may
    # trip the 50 ms application watchdog early (a safe, shorter move), never a longer one.
    assert 0.03 < moved[1] < 0.2
    assert all(abs(m) < 1e-9 for i, m in enumerate(moved) if i != 1)


def test_base_jog_drives_forward(capsys: pytest.CaptureFixture[str], stalls: StallWatch) -> None:
    code = main(["jog", "--bus", "virtual:jog-base", "--with-sim", "base", "0.2", "0", "0",
                 "--duration", "0.5"])  # fmt: skip
    out, err = capsys.readouterr()
    if code == 3:  # a stall beyond a timeout on a loaded machine: a safety stop
        assert_timing_stop(stalls, err)
    else:
        assert code == 0
    assert "base after stop" in out
    x = float(out.split("odometry: x ")[1].split()[0])
    assert 0.02 < x < 0.12  # 0.2 m/s for 0.5 s (less on a loaded machine), never more


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["joint", "6", "0.1"], "argument joint: 6 is not a whole number in [1, 5]"),
        (["joint", "1", "nan"], "argument velocity: nan is not a finite number"),
        (["base", "0", "0", "0", "--duration", "-1"], "argument --duration: -1 is not a"),
    ],
)
def test_bad_jog_arguments_refused(
    argv: list[str], match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert exit_code(["jog", "--bus", "virtual:jog-bad", *argv]) == 2
    assert match in capsys.readouterr().err


def test_jog_without_anything_on_the_bus_faults_clearly() -> None:
    argv = ["jog", "--bus", "virtual:nobody-here", "joint", "1", "0.1", "--duration", "0.1"]
    assert exit_code(argv) == 3  # the device faults (silent nodes): a safety stop
