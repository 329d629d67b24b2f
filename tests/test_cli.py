"""CLI conventions: --version, a --help that imports no heavy package, numbers checked like
numbers in files, exit codes that tell a fault from a goal not reached, no traceback for a
user error, Ctrl-C that keeps what was done, optional packages named when missing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from youbot_hil.common.errors import ConfigError, CoordinationError, DeviceFault
from youbot_hil.tools.cli import keygen, status
from youbot_hil.tools.cli.demo import exit_code
from youbot_hil.tools.cli.main import COMMANDS, build_parser, main, version
from youbot_hil.tools.demo.lockstep import LockstepDemo
from youbot_hil.tools.demo.processes.run import ProcessDemo
from youbot_hil.tools.demo.scenario import load_scenario

HEAVY = ("pinocchio", "numba", "rerun", "matplotlib", "cantools", "pink", "scipy")


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"youbot-hil {version()}"
    assert version()[0].isdigit()


def test_help_lists_every_command_and_the_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    flat = " ".join(out.split())  # argparse wraps long help lines
    for cmd in COMMANDS:
        assert cmd.name in out and cmd.help in flat
    for code in (0, 1, 2, 3, 4, 130):
        assert f"\n  {code:<4} " in out


def test_top_level_help_imports_no_heavy_package() -> None:
    """What makes --help fast: nothing of the subcommands is imported (a fresh interpreter)."""
    code = (
        "import sys; from youbot_hil.tools.cli.main import build_parser;"
        "build_parser(['--help']).format_help();"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, timeout=60).stdout  # fmt: skip
    assert out.strip() == "[]"


def test_one_command_configures_only_itself() -> None:
    argv = ["keygen", "--group", "a,b", "--out", "keys"]
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    assert args.func is keygen.run
    with pytest.raises(SystemExit):  # demo was not configured: its options are unknown
        parser.parse_args(["demo", "--duration", "1"])


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--duration", "nan"],
        ["demo", "--duration", "-5"],
        ["demo", "--duration", "inf"],
        ["demo", "--duration", "abc"],
        ["demo", "--agents", "100"],
        ["demo", "--agents", "1"],
        ["demo", "--seed", "-1"],
        ["jog", "--with-sim", "joint", "6", "0.1"],
        ["jog", "--with-sim", "joint", "1", "nan"],
        ["jog", "--with-sim", "base", "0.1", "inf", "0"],
        ["jog", "--with-sim", "base", "0.1", "0", "0", "--duration", "600"],
        ["sim", "--bus", "virtual:x", "--timeout-ms", "-1"],
        ["sim", "--bus", "virtual:x", "--status-every", "nan"],
        ["mocap-sim", "--rate", "0"],
        ["mocap-echo", "--data-port", "70000"],
        ["keygen", "--group", "a,b", "--out", "k", "--key-id", "-3"],
        ["bench", "control", "--iterations", "0"],
        ["bench", "driver", "--seconds", "nan"],
        ["agent", "--config", "deploy/robot_a.toml", "--status-to", "127.0.0.1:port"],
        ["agent", "--config", "deploy/robot_a.toml", "--status-to", "127.0.0.1:70000"],
    ],
)
def test_bad_numbers_are_refused_with_the_range(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == status.USAGE
    err = capsys.readouterr().err
    assert "error: argument" in err and "Traceback" not in err


def test_jog_says_when_the_driver_saturates(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["jog", "--bus", "virtual:cli-jog-clamp", "--with-sim", "base", "100", "0", "0",
                 "--duration", "0.1"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == status.OK
    assert "needs wheel speeds above their limit" in out and "scales the twist" in out


def test_jog_drives_the_wheels_on_their_own_bus(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A config with ``base_bus``: ``jog base`` drives the wheels there (the simulated
    youBot serves the arm and the wheels on their two buses)."""
    cfg = tmp_path / "robot.toml"
    cfg.write_text('[driver]\ntransport = "can"\nbus = "virtual:cli-jog-arm"\n'
                   'base_bus = "virtual:cli-jog-base"\n')  # fmt: skip
    code = main(["jog", "--config", str(cfg), "--with-sim", "base", "0.1", "0", "0",
                 "--duration", "0.3"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == status.OK, out
    assert "virtual:cli-jog-arm (base on virtual:cli-jog-base)" in out


@pytest.mark.parametrize(
    ("name", "content", "where"),
    [
        ("bad.log", "(1.0) vcan0 123#11\n(1.1) vcan0 garbage\n", "bad.log:2:"),
        (
            "bad.asc",
            "date Mon\nbase hex timestamps absolute\n   1.0 1 123 Rx d 8 zz\n",
            "bad.asc:3:",
        ),
        ("bad.blf", "\x00\x01not a blf file at all" * 10, "not a valid .blf file"),
        ("capture.txt", "1 2 3\n", "unknown log format"),
    ],
)
def test_corrupt_capture_names_file_and_line(
    tmp_path: Path, name: str, content: str, where: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / name
    path.write_text(content)
    assert main(["decode", str(path)]) == status.USAGE
    err = capsys.readouterr().err
    assert where in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("raised", "code"),
    [
        (ConfigError("bad file"), status.USAGE),
        (OSError(13, "Permission denied"), status.USAGE),
        (DeviceFault("joint 3 silent", 7), status.FAULT),
        (CoordinationError("lost agent"), status.FAULT),
        (KeyboardInterrupt(), status.INTERRUPTED),
    ],
)
def test_errors_map_to_exit_codes_without_traceback(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    raised: BaseException,
    code: int,
) -> None:
    def boom(_args: Any) -> int:
        raise raised

    monkeypatch.setattr(keygen, "run", boom)
    assert main(["keygen", "--group", "a,b", "--out", "keys"]) == code
    assert "Traceback" not in capsys.readouterr().err


def test_missing_optional_package_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "pink", None)  # import pink -> ImportError
    assert main(["bench", "control", "--iterations", "1"]) == status.USAGE
    assert "pip install 'youbot-hil[bench]'" in capsys.readouterr().err


def test_plot_without_matplotlib_refused_before_the_run(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert main(["demo", "--quiet", "--plot", str(tmp_path / "p.png")]) == status.USAGE
    assert "youbot-hil[plot]" in capsys.readouterr().err


def _results(end: str, goal: bool, faults: list[str]) -> dict[str, Any]:
    return {"run": {"end": end}, "goal_reached": goal, "faults": faults}


def test_demo_exit_code_tells_fault_from_goal_not_reached() -> None:
    assert exit_code(_results("stopped", True, [])) == status.OK
    assert exit_code(_results("duration", False, [])) == status.GOAL_NOT_REACHED
    assert exit_code(_results("stopped", False, ["DEADLINE"])) == status.FAULT
    assert exit_code(_results("interrupted", False, [])) == status.INTERRUPTED


def test_ctrl_c_in_lockstep_keeps_partial_results(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Ctrl-C after 100 ticks: exit 130, the JSON holds the run so far, marked interrupted."""
    real_tick = LockstepDemo._tick
    calls = [0]

    def tick(self: LockstepDemo, now: float, slow: bool) -> None:
        calls[0] += 1
        if calls[0] > 100:
            raise KeyboardInterrupt
        real_tick(self, now, slow)

    monkeypatch.setattr(LockstepDemo, "_tick", tick)
    out = tmp_path / "demo.json"
    assert main(["demo", "--quiet", "--json", str(out)]) == status.INTERRUPTED
    data = json.loads(out.read_text())
    assert data["run"]["end"] == "interrupted"
    assert data["run"]["ticks"] == 101
    assert data["goal_reached"] is False
    assert (tmp_path / "demo.rrd").stat().st_size > 0


def test_process_demo_never_leaves_key_material(tmp_path: Path) -> None:
    """A failed run keeps its logs for a post-mortem, never its keys."""
    demo = ProcessDemo(load_scenario(None), workdir=tmp_path)
    (tmp_path / "group.key").write_text("secret")
    (tmp_path / "a.err").write_text("log")
    demo.close(ok=False)
    assert not list(tmp_path.glob("*.key"))
    assert (tmp_path / "a.err").exists()


def test_ctrl_c_ends_a_server_command_with_130() -> None:
    """``youbot-hil sim`` serves until a signal: SIGINT is Ctrl-C (130), SIGTERM a normal end."""
    import signal

    for sig, expected in ((signal.SIGINT, status.INTERRUPTED), (signal.SIGTERM, status.OK)):
        proc = subprocess.Popen(
            [sys.executable, "-m", "youbot_hil.tools", "sim", "--bus", "virtual:cli-ctrl-c",
             "--status-every", "0"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            assert proc.stdout is not None
            assert "ready" in proc.stdout.readline()
            proc.send_signal(sig)
            proc.wait(timeout=60)
        finally:
            proc.kill()
        assert proc.returncode == expected
