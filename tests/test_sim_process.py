"""``youbot-hil sim`` as its own process, driven over udp_multicast by CanTransport.

The whole exchange runs inside a private network namespace that the test makes itself
(``unshare --net``, loopback up, multicast routed to ``lo``), so no frame ever reaches a real
network. Skipped, with the reason, where namespaces, ``ip`` or msgpack are missing.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

GROUP = "239.74.163.2"

# Runs inside the namespace: starts the sim process, talks to it, reports what it saw as JSON.
CLIENT = textwrap.dedent(
    """
    import json, signal, subprocess, sys, time
    from youbot_hil.driver.bus import open_bus
    from youbot_hil.driver.can_transport import CanTransport
    from youbot_hil.driver.process_image import ControllerMode, JointCommand
    from youbot_hil.driver.tmcl import TmclParam, get_param

    URL = "udp_multicast:%(group)s"
    sim = subprocess.Popen(
        [sys.executable, "-m", "youbot_hil.tools", "sim", "--bus", URL, "--status-every", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    result = {"startup": sim.stdout.readline().strip()}
    transport = CanTransport(open_bus(URL))
    try:
        request = get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT)
        result["timeout_ms"] = transport.mailbox(5, request, 2.0).value
        rpm = {n: 1000 if n <= 4 else 0 for n in range(1, 10)}
        commands = {n: JointCommand(ControllerMode.VELOCITY, v) for n, v in rpm.items()}
        seen, first, last = set(), {}, {}
        for _ in range(100):
            transport.send_commands(commands)
            for node, status in transport.receive(expect=commands, timeout=0.02).items():
                seen.add(node)
                first.setdefault(node, status.position)
                last[node] = status.position
            time.sleep(0.005)
        result["seen"] = sorted(seen)
        result["wheel_travel"] = [last[n] - first[n] for n in range(1, 5) if n in last]
        result["decode_errors"] = transport.stats.decode_errors
    finally:
        transport.close()
        sim.send_signal(signal.SIGTERM)
        out, err = sim.communicate(timeout=10)
    result["returncode"] = sim.returncode
    result["final"] = out.strip().splitlines()[-1:] or [""]
    result["stderr"] = err[-2000:]
    print("RESULT " + json.dumps(result))
    """
) % {"group": GROUP}


def _skip_reason() -> str | None:
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if importlib.util.find_spec("msgpack") is None:
        return "python-can's udp_multicast interface needs msgpack, which is not installed"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    probe = subprocess.run(
        ["unshare", "--net", "sh", "-c", "ip link set lo up"],
        check=False,
        capture_output=True,
        timeout=10,
    )
    if probe.returncode != 0:
        return f"unshare --net is not permitted here: {probe.stderr.decode().strip()}"
    return None


def test_sim_process_over_udp_multicast_in_a_private_netns(tmp_path: Path) -> None:
    reason = _skip_reason()
    if reason is not None:
        pytest.skip(reason)
    script = tmp_path / "client.py"
    script.write_text(CLIENT)
    shell = (
        f"ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec {sys.executable} {script}"
    )
    done = subprocess.run(
        ["unshare", "--net", "sh", "-c", shell],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, done.stdout + done.stderr
    result = json.loads(lines[-1].removeprefix("RESULT "))
    assert "ready" in result["startup"] and "nodes 1,2,3,4,5,6,7,8,9" in result["startup"]
    assert result["timeout_ms"] == 100
    assert result["seen"] == list(range(1, 10))
    assert len(result["wheel_travel"]) == 4
    assert all(travel > 0 for travel in result["wheel_travel"])
    assert result["decode_errors"] == 0
    assert result["returncode"] == 0, result["stderr"]
    assert "stopped" in result["final"][0]


def test_sim_command_in_process_prints_startup_and_status(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from youbot_hil.tools.cli.main import main

    code = main(["sim", "--bus", "virtual:cmd-sim-test", "--arm-only", "--duration", "0.3",
                 "--status-every", "0.1", "--fault", "drop=0.1,stuck=5"])  # fmt: skip
    lines = capsys.readouterr().out.splitlines()
    assert code == 0
    assert lines[0].startswith("youbot-hil sim: nodes 5,6,7,8,9 on virtual:cmd-sim-test")
    assert "faults drop=0.1,stuck=5" in lines[0]
    status = [ln for ln in lines if ln.startswith("sim t=")]
    assert len(status) >= 2
    assert all("joints [" in ln and "base x" not in ln for ln in status)
    assert lines[-1].startswith("youbot-hil sim: stopped")


def test_sim_command_refuses_bad_options() -> None:
    from conftest import exit_code

    for argv in (["--fault", "drop=2"], ["--fault", "bogus=1"], ["--duration", "-1"]):
        assert exit_code(["sim", "--bus", "virtual:cmd-sim-bad", *argv]) == 2
