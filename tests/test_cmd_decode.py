"""``youbot-hil decode`` on logs written by python-can's own writers."""

from __future__ import annotations

import io
from pathlib import Path

import can
import pytest
from conftest import exit_code

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver import can_codec as cc
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus
from youbot_hil.tools.cli.decode import decode_log
from youbot_hil.tools.cli.main import main


def _frames() -> list[can.Message]:
    frames = [
        cc.encode_command(5, JointCommand(ControllerMode.VELOCITY, -745)),
        cc.encode_flags(5, 0x10200),
        cc.encode_status(5, JointStatus(1000, -120, 745, 0)),
    ]
    msgs = [
        can.Message(timestamp=1.0 + i, arbitration_id=a, data=d, is_extended_id=False)
        for i, (a, d) in enumerate(frames)
    ]
    msgs.append(
        can.Message(timestamp=9.0, arbitration_id=0x7F0, data=b"\x01", is_extended_id=False)
    )
    return msgs


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_decode_each_log_format(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"bus{suffix}"
    with can.Logger(str(path)) as writer:
        for msg in _frames():
            writer.on_message_received(msg)
    out = io.StringIO()
    summary = decode_log(path, out)
    lines = out.getvalue().splitlines()
    assert (summary.frames, summary.decoded, summary.unknown) == (4, 3, 1)
    assert "COMMAND_JOINT1" in lines[0]
    assert "Mode=VELOCITY" in lines[0]
    assert "VelocityRpm=-745 rpm" in lines[0]
    assert "Timeout=1" in lines[1]
    assert "VelocityMode=1" in lines[1]
    assert "PositionTicks=1000 ticks" in lines[2]
    assert "CurrentMilliamps=-120 mA" in lines[2]
    assert "unknown" in lines[3]


def test_decode_cli_and_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bus.log"
    with can.Logger(str(path)) as writer:
        for msg in _frames():
            writer.on_message_received(msg)
    assert main(["decode", str(path), "--node", "5"]) == 0
    assert "3 frames: 3 decoded" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="no such file"):
        decode_log(tmp_path / "missing.log", io.StringIO())
    assert exit_code(["decode", str(tmp_path / "missing.log")]) == 2
