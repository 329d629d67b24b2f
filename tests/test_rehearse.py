"""``youbot-hil rehearse``: the deployment in network and time namespaces on this machine.

The end-to-end run needs root (network and time namespaces); elsewhere it is skipped with
the reason check_permitted gives. The plan and the refusal run everywhere.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import io
import json
import math
import os
import re
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from youbot_hil.common.errors import ConfigError
from youbot_hil.tools.bench.phases import ARM_PHASES, BASE_PHASES
from youbot_hil.tools.cli.main import main
from youbot_hil.tools.demo.processes.run import MAX_CONSECUTIVE_MISSES
from youbot_hil.tools.demo.results import print_table
from youbot_hil.tools.demo.scenario import load_scenario
from youbot_hil.tools.rehearse import netns
from youbot_hil.tools.rehearse.plan import (
    BASE_CAN_URL,
    CAN_URL,
    EMULATOR_IF,
    MASTER_IF,
    MIN_HOST_CLOCK_S,
    bootable,
    clock_offsets,
    deployment,
    robot_cpus,
)
from youbot_hil.tools.rehearse.run import Rehearsal

SKEW_S = 3600.0


def _permitted() -> str | None:
    try:
        netns.check_permitted()
    except netns.NotPermittedError as exc:
        return str(exc)
    return None


# Stops that loops held back by the machine cause, each a safe stop of the group: the late
# agent's own DEADLINE, the grasp checks catching the drift that late ticks leave, and, when
# the late loops (SCHED_FIFO) keep the other processes of their CPU waiting, the timeouts of
# what those processes send (the coordinator's commands, the MoCap frames, the reports).
STALL_STOPS = {"DEADLINE", "POSE_DISAGREEMENT", "OBJECT_DISAGREEMENT", "LOST_AGENT",
               "STALE_REPORT", "LOST_COORDINATOR", "LOST_MOCAP"}  # fmt: skip


BEHIND_RATIO = 0.05
"""An arm loop late on more than this share of its ticks (its own timer) is measurably
behind: the quiet-machine rehearsals measured 1-5 % over whole runs, and the runs that the
grasp checks stopped measured 6-36 % without a long stall (docs/rehearsal.md)."""


STOPPED_GRASP_M = 0.1
"""The grippers' displacement bound of a run that lateness stopped: the process demo's
0.05 m is a clean run's figure; a stopped run's is where the grasp check (0.03 m on the
object frame, up to ~2x more at the grippers) caught the drift, still far from a dropped
object."""


def _stall_stop(fault: dict[str, Any]) -> bool:
    """A stop that a held-back loop causes: one of STALL_STOPS, or the driver's fault on a
    motor controller that reports its own communication timeout and nothing else (TMCL
    TIMEOUT: no command for ``controller_timeout``, 100 ms, because the agent's loop was
    held that long; the controller stopped its motor itself)."""
    if fault["code"] in STALL_STOPS:
        return True
    return (
        fault["code"] == "DRIVER"
        and re.search(r"error flags TIMEOUT \(", fault["reason"]) is not None
    )


def assert_ran_clean_or_stopped_for_a_stall(results: dict[str, Any]) -> bool:
    """The run reached its duration without a fault; or the machine held an agent's loop
    back, as measured by its own timer, and the group stopped safely for it: more late arm
    ticks in a row than the deployment's budget (MAX_CONSECUTIVE_MISSES), or late on more
    than BEHIND_RATIO of its ticks (the drift that the grasp checks catch builds up over
    many late ticks); every fault one that lateness causes, every robot stopped. Anything
    else fails. True: the clean run."""
    if results["run"]["end"] == "duration" and not results["faults"]:
        return True
    arms = [t for n, t in results["timing"].items() if n.endswith("_arm")]
    worst = max(t["max_consecutive_misses"] for t in arms)
    ratio = max(t["miss_ratio"] for t in arms)
    assert worst > MAX_CONSECUTIVE_MISSES or ratio > BEHIND_RATIO, (
        f"stopped with the loops on time ({worst} late arm ticks in a row, {ratio:.1%} of "
        f"them late): {results['faults']}"
    )
    own = {f["source"] for f in results["faults"] if _stall_stop(f)}
    for f in results["faults"]:
        # the coordinator's AGENT_FAULT relays an agent's own fault: explained with it
        caused = _stall_stop(f) or (f["code"] == "AGENT_FAULT" and f["agent"] in own)
        assert caused, f"a fault that lateness does not explain: {f}"
    assert {s["state"] for s in results["stops"].values()} <= {"stopped", "fault"}
    return False


def test_plan_puts_every_host_on_its_own_clock() -> None:
    hosts = deployment(load_scenario(), SKEW_S)
    assert [h.role for h in hosts] == ["coordinator", "mocap", "robot", "robot"]
    offsets = [h.clock_offset_s for h in hosts]
    assert len(set(offsets)) == len(offsets) and offsets[-1] == SKEW_S
    assert clock_offsets(4, -600.0) == [-150.0, -300.0, -450.0, -600.0]
    robot = hosts[2]
    assert [s.child for s in robot.steps] == ["calibrate-a", "a"]
    assert robot.steps[0].one_shot and "--write" in robot.steps[0].argv
    assert all("{dir}" not in a for s in robot.steps for a in s.command("/d"))
    assert "robot_a.key" in robot.steps[1].files and "robot_b.key" not in robot.steps[1].files


def test_a_machine_up_for_less_than_the_skew_keeps_the_hosts_apart() -> None:
    """Just after boot no host can be 600 s behind (its clock would read below zero, which
    the kernel refuses): every host is raised by the same amount, the slowest one starting
    near MIN_HOST_CLOCK_S, and the differences between hosts stay as asked."""
    for now in (0.5, 65.0, 599.0):
        offsets = bootable(clock_offsets(4, -600.0), now_s=now)
        assert now + min(offsets) >= MIN_HOST_CLOCK_S
        assert now + min(offsets) < MIN_HOST_CLOCK_S + 1.0
        assert [o - offsets[0] for o in offsets] == [0.0, -150.0, -300.0, -450.0]
    assert bootable(clock_offsets(4, 3600.0), now_s=0.5) == [900.0, 1800.0, 2700.0, 3600.0]
    with pytest.raises(ConfigError, match="finite"):
        clock_offsets(4, math.nan)


def test_without_namespaces_it_says_so_and_exits_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert main(["rehearse", "--quiet"]) == 2
    assert "needs root" in capsys.readouterr().err


def _rehearse(
    tmp_path_factory: pytest.TempPathFactory, folder_name: str, robot_bus: str
) -> tuple[dict[str, Any], Path, str]:
    """6 s of the seed scenario rehearsed; (results, deployment folder, namespace prefix).
    Skips where namespaces are not permitted. The processes share two cores with pytest:
    test_demo_processes' deadline budget (100)."""
    reason = _permitted()
    if reason is not None:
        pytest.skip(f"namespaces not permitted here: {reason}")
    folder = tmp_path_factory.mktemp(folder_name)
    lan = netns.Lan()
    demo: Rehearsal | None = None
    try:
        lan.open()
        demo = Rehearsal(dataclasses.replace(load_scenario(), duration_s=6.0), lan,
                         skew_s=SKEW_S, seed=1, workdir=folder, max_consecutive_misses=100,
                         robot_bus=robot_bus,
                         profile_phases=robot_bus != "in-process")  # fmt: skip
        demo.start()
        demo.run()
        results = demo.results()
    finally:
        if demo is not None:
            demo.close()
        lan.close()
    return results, folder, lan.prefix


@pytest.fixture(scope="module")
def rehearsal(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path, str]:
    """``rehearse --robot-bus in-process``."""
    return _rehearse(tmp_path_factory, "deployment", robot_bus="in-process")


def test_rehearsal_runs_the_deployment_without_faults(
    rehearsal: tuple[dict[str, Any], Path, str],
) -> None:
    results, _, _ = rehearsal
    assert results["run"]["mode"] == "rehearse"
    clean = assert_ran_clean_or_stopped_for_a_stall(results)
    moved = 2.5 - results["final_object_error_m"]  # started 2.5 m from the goal
    assert moved > 0.3 if clean else moved > -0.01
    assert results["max_grasp_error_m"] < (0.05 if clean else STOPPED_GRASP_M)
    for name in ("a", "b"):
        assert results["mocap"][name]["fixes"] > 0  # NatNet multicast over the bridge
        assert results["wire"][name]["accepted"] > 0  # the signed link across hosts
    check = results["object_check"]  # the coordinator tracked the object's rigid body
    assert check["poses"] > 0 and check["checks"] > 0
    assert check["max_error_m"] < 0.03 and check["max_error_rad"] < 0.05  # the limits


def test_hosts_have_their_own_namespace_address_and_clock(
    rehearsal: tuple[dict[str, Any], Path, str],
) -> None:
    results, folder, _ = rehearsal
    hosts = results["hosts"]
    assert len(hosts) >= 4
    assert len({h["netns"] for h in hosts}) == len(hosts)
    assert len({h["address"] for h in hosts}) == len(hosts)
    assert len({h["clock_offset_s"] for h in hosts}) == len(hosts)
    assert all(h["commands"] for h in hosts)
    # the agent's own clock really is offset: its raw samples are ~offset ahead of ours
    robot_a = next(h for h in hosts if h["name"] == "robot-a")
    first = json.loads((folder / "samples-a.jsonl").read_text().splitlines()[0])
    ahead = first["t"] - time.monotonic()
    assert robot_a["clock_offset_s"] - 600.0 < ahead < robot_a["clock_offset_s"]


def test_agents_use_the_calibrated_offset(rehearsal: tuple[dict[str, Any], Path, str]) -> None:
    results, folder, _ = rehearsal
    for name in ("a", "b"):
        cal = results["calibration"][name]
        err = [abs(x - y) for x, y in zip(cal["tool_offset"], cal["reference"], strict=True)]
        assert max(err[:3]) < 0.002  # [m], MoCap noise averaged over 50 frames
        text = (folder / f"robot-{name}.toml").read_text()
        assert "# youbot-hil calibrate grasp" in text


def test_everything_made_is_removed(rehearsal: tuple[dict[str, Any], Path, str]) -> None:
    _, folder, prefix = rehearsal
    listing = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    assert prefix not in listing.stdout
    assert not list(folder.glob("*.key"))  # no key material left behind


def test_plan_with_ethercat_starts_each_robot_body_first() -> None:
    hosts = deployment(load_scenario(), SKEW_S, "ethercat")
    robot = hosts[2]
    assert [s.child for s in robot.steps] == ["body-a", "calibrate-a", "a"]
    body = robot.steps[0]
    assert body.phase == 0 and body.ready == "body a:" and not body.one_shot
    assert body.argv[body.argv.index("--interface") + 1] == EMULATOR_IF
    assert body.argv[body.argv.index("--rt-priority") + 1] == "20"
    agent = robot.steps[2].argv
    assert agent[:3] == ("-m", "youbot_hil.tools", "agent") and "--spec" not in agent
    assert [s.child for s in deployment(load_scenario(), SKEW_S)[2].steps] == ["calibrate-a", "a"]


def test_plan_with_can_serves_each_robots_buses_from_its_body() -> None:
    """``--robot-bus can``: the body answers on the host's two CAN buses (arm, wheels),
    the robot's own agent command drives them; an unknown bus is refused."""
    hosts = deployment(load_scenario(), SKEW_S, "can")
    for robot in hosts[2:]:
        body, _, agent = robot.steps
        assert body.child == f"body-{robot.robot}" and body.ready == f"body {robot.robot}:"
        assert body.argv[body.argv.index("--can") + 1] == CAN_URL
        assert body.argv[body.argv.index("--base-can") + 1] == BASE_CAN_URL
        assert "--interface" not in body.argv and "--rt-priority" not in body.argv
        assert agent.argv[:3] == ("-m", "youbot_hil.tools", "agent")
    assert CAN_URL != BASE_CAN_URL and "port=" in BASE_CAN_URL  # their own port (Linux)
    with pytest.raises(ConfigError, match="robot bus 'usb'"):
        deployment(load_scenario(), SKEW_S, "usb")


def test_each_robot_host_gets_its_own_cpus_when_there_are_enough() -> None:
    assert [robot_cpus(k, 2, [0, 1]) for k in range(2)] == [(0,), (1,)]
    assert [robot_cpus(k, 2, [0, 1, 2, 3]) for k in range(2)] == [(0, 1), (2, 3)]
    assert robot_cpus(0, 2, [3]) == ()  # one CPU for two robots: no pinning
    lan = netns.Lan(prefix="ybtest")
    pinned = netns.Host("robot-a", "ybtest-robot-a", "10.77.0.3", 60.0, (1,))
    argv = lan.command(pinned, ["python3", "-V"])
    assert argv[:7] == ["ip", "netns", "exec", "ybtest-robot-a", "taskset", "-c", "1"]
    assert argv[-2:] == ["python3", "-V"] and "--monotonic=60" in argv
    loose = dataclasses.replace(pinned, cpus=())
    assert "taskset" not in lan.command(loose, ["python3"])
    if len(os.sched_getaffinity(0)) >= 2:
        hosts = deployment(load_scenario(), SKEW_S, "ethercat")
        robots = [h.cpus for h in hosts if h.role == "robot"]
        assert all(robots) and not set(robots[0]) & set(robots[1])
        assert all(h.cpus == () for h in hosts if h.role != "robot")


def test_ethercat_robot_bus_without_pysoem_says_so_and_exits_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    if _permitted() is not None:
        pytest.skip("namespaces not permitted: the refusal comes first (tested above)")
    monkeypatch.setitem(__import__("sys").modules, "pysoem", None)  # import pysoem fails
    assert main(["rehearse", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "pysoem" in err and "in-process" in err


@pytest.fixture(scope="module")
def ethercat_rehearsal(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[dict[str, Any], Path, str]:
    """6 s of ``rehearse`` (``--robot-bus ethercat``, the default): each robot's agent on
    real pysoem against its body's emulated chain."""
    if importlib.util.find_spec("pysoem") is None:
        pytest.skip("pysoem is not installed (pip install 'youbot-hil[ethercat]')")
    return _rehearse(tmp_path_factory, "deployment-ethercat", robot_bus="ethercat")


def test_ethercat_rehearsal_moves_the_group_over_the_emulated_chains(
    ethercat_rehearsal: tuple[dict[str, Any], Path, str],
) -> None:
    results, folder, _ = ethercat_rehearsal
    assert results["run"]["ethercat"] is True and results["run"]["backend"] == "ethercat"
    clean = assert_ran_clean_or_stopped_for_a_stall(results)
    moved = 2.5 - results["final_object_error_m"]  # the body's truth: the group moved
    assert moved > 0.3 if clean else moved > -0.01
    assert results["max_grasp_error_m"] < (0.05 if clean else STOPPED_GRASP_M)
    for name in ("a", "b"):
        link = results["ethercat"][name]
        assert link["interface"] == MASTER_IF and link["link"] == "up", link
        assert link["cycles"] > 1000 and link["connection_losses"] == 0, link
        assert results["mocap"][name]["fixes"] > 0
        assert results["object_check"]["checks"] > 0
        text = (folder / f"robot-{name}.toml").read_text()
        assert 'transport = "ethercat"' in text and f'interface = "{MASTER_IF}"' in text
        out = (folder / f"body-{name}.out").read_text()
        assert f"on {EMULATOR_IF}; ready" in out and "stopped; frames" in out
    table = io.StringIO()
    print_table(results, table)
    text = table.getvalue()
    assert re.search(r"^a EtherCAT link, cycles, failed, lost +up, \d+, \d+, 0$", text, re.M)
    assert re.search(r"^b EtherCAT frames sent/recv/errors +\d+ / \d+ / 0$", text, re.M)


def test_ethercat_rehearsal_times_the_agents_ticks_phase_by_phase(
    ethercat_rehearsal: tuple[dict[str, Any], Path, str],
) -> None:
    """``youbot-hil agent --profile-phases`` on each robot host: the phases of its ACTIVE
    ticks in its summary, gathered by the rehearsal (``bench agent --backend ethercat``);
    and each host's real-time settings, applied or refused."""
    results = ethercat_rehearsal[0]
    for name in ("a", "b"):
        argv = next(c for c in results["hosts"] if c["name"] == f"robot-{name}")["commands"]
        assert any("--profile-phases" in cmd for cmd in argv)
        phases = results["phases"][name]
        for tick, parts in (("arm_tick", ARM_PHASES), ("base_tick", BASE_PHASES)):
            figures = phases[tick]
            n = figures["tick"]["n"]
            assert n > 0 and all(figures[p]["n"] == n for p in (*parts, "rest"))
            total = sum(figures[p]["mean_us"] for p in (*parts, "rest"))
            assert total == pytest.approx(figures["tick"]["mean_us"], rel=1e-6)
        # 250 Hz against 50 Hz; on the wall clock a late arm loop skips ticks (a loaded CI
        # machine: 1133 against 294), so only more, not the rates' ratio
        assert phases["arm_tick"]["tick"]["n"] > phases["base_tick"]["tick"]["n"] > 0
        rt = results["realtime"][name]
        assert set(rt) == {"applied", "refused"} and rt["applied"] + rt["refused"]


def test_ethercat_rehearsal_removes_everything(
    ethercat_rehearsal: tuple[dict[str, Any], Path, str],
) -> None:
    _, folder, prefix = ethercat_rehearsal
    listing = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    assert prefix not in listing.stdout
    assert not list(folder.glob("*.key"))


@pytest.fixture(scope="module")
def can_rehearsal(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path, str]:
    """6 s of ``rehearse --robot-bus can``: each robot's agent on its CAN transport against
    its body's simulated controllers in another process, over udp_multicast on the robot
    host's loopback (``bench agent --backend can-udp``)."""
    return _rehearse(tmp_path_factory, "deployment-can", robot_bus="can")


def test_can_rehearsal_moves_the_group_over_each_robots_own_can_buses(
    can_rehearsal: tuple[dict[str, Any], Path, str],
) -> None:
    results, folder, prefix = can_rehearsal
    assert results["run"]["robot_bus"] == "can" and results["run"]["backend"] == "can-udp"
    assert "ethercat" not in results
    clean = assert_ran_clean_or_stopped_for_a_stall(results)
    moved = 2.5 - results["final_object_error_m"]  # the body's truth: the group moved
    assert moved > 0.3 if clean else moved > -0.01
    assert results["max_grasp_error_m"] < (0.05 if clean else STOPPED_GRASP_M)
    for name in ("a", "b"):
        text = (folder / f"robot-{name}.toml").read_text()
        assert 'transport = "can"' in text
        assert f'bus = "{CAN_URL}"' in text and f'base_bus = "{BASE_CAN_URL}"' in text
        driver = results["can"][name]["driver"]  # the agent's CAN transports' counters
        assert driver["frames_sent"] > 1000 and driver["frames_received"] > 1000
        assert driver["decode_errors"] == 0 and driver["bus_errors"] == 0
        out = (folder / f"body-{name}.out").read_text()
        assert f"on {CAN_URL} (wheels on {BASE_CAN_URL}); ready" in out
        stopped = re.search(r"stopped; frames in (\d+) out (\d+) decode errors 0", out)
        assert stopped is not None and int(stopped.group(2)) > 1000, out
        phases = results["phases"][name]  # the agent's --profile-phases, as for EtherCAT
        assert phases["arm_tick"]["tick"]["n"] > phases["base_tick"]["tick"]["n"] > 0  # as above
        assert results["mocap"][name]["fixes"] > 0
    listing = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    assert prefix not in listing.stdout


def _flags(argv: list[str] | tuple[str, ...]) -> set[str]:
    return {a for a in argv if a.startswith("--")}


def _words(argv: list[str] | tuple[str, ...]) -> list[str]:
    """The subcommand: the words before the first flag."""
    words = []
    for a in argv:
        if a.startswith("--"):
            break
        words.append(a)
    return words


def test_rehearsal_runs_the_procedures_commands() -> None:
    """Each rehearsal command that has a twin in deploy/procedure.toml (the commands of
    docs/bring-up.md) runs the same subcommand with at least its flags; the extra flags are
    the rehearsal's own instruments (named here). The agent: the unit's ExecStart."""
    from youbot_hil.tools.cli import agent as cli_agent
    from youbot_hil.tools.demo.processes import agent as process_agent
    from youbot_hil.tools.procedure import load_procedure

    root = Path(__file__).resolve().parents[1]
    steps = load_procedure(root / "deploy" / "procedure.toml")
    procedure = {s.id: (s.command or "").split() for s in steps}
    unit = (root / "deploy" / "youbot-hil-agent.service").read_text(encoding="utf-8")
    exec_start = re.search(r"^ExecStart=\S+/youbot-hil (.*)$", unit, re.M)
    assert exec_start is not None
    hosts = {h.name: h for h in deployment(load_scenario(), SKEW_S, "ethercat")}
    coordinator = hosts["coordinator"].steps[0].argv
    calibrate, agent = (s.argv for s in hosts["robot-a"].steps[1:])
    twins = [  # (rehearsal argv after the module, the procedure's words, the extra flags)
        (coordinator[2:], procedure["coordinator-start"][1:], {"--summary"}),
        (calibrate[2:], procedure["calibrate"][1:], {"--samples"}),
    ]
    for ours, theirs, extra in twins:
        assert _words(ours) == _words(theirs)  # the same subcommand
        assert _flags(ours) - _flags(theirs) == extra and _flags(theirs) <= _flags(ours)
    # the agent: the robot's own command, as the systemd unit runs it, plus the instruments
    unit_words = exec_start.group(1).split()
    assert _words(list(agent[2:])) == _words(unit_words) == ["agent"]
    assert _flags(agent) - _flags(unit_words) == {"--summary", "--status-to"}
    assert _flags(unit_words) <= _flags(agent)
    # in-process (--robot-bus in-process): the demo's agent process composes the agent with
    # that command's own function from the same robot TOML
    in_process = deployment(load_scenario(), SKEW_S)[2].steps[1].argv
    assert in_process[:2] == ("-m", "youbot_hil.tools.demo.processes.agent")
    assert process_agent.compose is cli_agent.compose
    # in the procedure's order on the robot: calibration before the agent
    order = list(procedure)
    assert order.index("calibrate") < order.index("agent-start")
    phases = {s.child: s.phase for s in hosts["robot-a"].steps}
    assert phases["calibrate-a"] < phases["a"]


def test_a_stop_passes_as_the_machines_only_with_measured_lateness() -> None:
    def run(end: str, faults: list[dict[str, str]], worst: int, state: str,
            ratio: float = 0.01) -> dict[str, Any]:  # fmt: skip
        timing = {"a_arm": {"max_consecutive_misses": worst, "miss_ratio": ratio},
                  "a_base": {"max_consecutive_misses": 0, "miss_ratio": 0.0}}  # fmt: skip
        return {"run": {"end": end}, "faults": faults, "timing": timing,
                "stops": {"a": {"state": state}}}  # fmt: skip

    grasp = {"source": "coordinator", "code": "POSE_DISAGREEMENT", "reason": "0.031 m"}
    assert assert_ran_clean_or_stopped_for_a_stall(run("duration", [], 3, "active"))
    stalled = run("stopped", [grasp], MAX_CONSECUTIVE_MISSES + 1, "stopped")
    assert not assert_ran_clean_or_stopped_for_a_stall(stalled)
    within = MAX_CONSECUTIVE_MISSES  # late ticks in a row that the budget allows
    behind = run("stopped", [grasp], within, "stopped", ratio=BEHIND_RATIO + 0.01)
    assert not assert_ran_clean_or_stopped_for_a_stall(behind)
    starved = {"source": "a", "code": "LOST_COORDINATOR", "reason": "no command for 203 ms"}
    relayed = {"source": "coordinator", "code": "AGENT_FAULT", "agent": "a",
               "reason": "agent fault 1: no command for 203 ms"}  # fmt: skip
    driver = {"source": "a", "code": "DRIVER", "reason": "node silent"}
    relayed_driver = dict(relayed, reason="agent fault 3: node silent")
    late = BEHIND_RATIO + 0.2
    assert not assert_ran_clean_or_stopped_for_a_stall(
        run("stopped", [starved, relayed], 20, "fault", ratio=late)
    )
    for bad in (
        run("stopped", [grasp], MAX_CONSECUTIVE_MISSES, "stopped"),  # loops on time
        run("stopped", [grasp], within, "stopped", ratio=BEHIND_RATIO),  # not behind either
        run("stopped", [driver], 40, "fault"),  # a stall does not explain a driver fault
        run("stopped", [driver, relayed_driver], 40, "fault", ratio=late),  # nor its relay
        run("stopped", [grasp], 40, "active"),  # a robot still moving
    ):  # fmt: skip
        with pytest.raises(AssertionError):
            assert_ran_clean_or_stopped_for_a_stall(bad)


def test_a_body_whose_can_bus_cannot_be_opened_says_so_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``body --can URL``: a malformed bus URL is a message naming the robot, exit 2 (the
    rehearsal then reports the body's exit), never a traceback."""
    from youbot_hil.tools.demo.processes import body

    spec = tmp_path / "sim-a.json"
    spec.write_text(json.dumps({"name": "a", "agent_id": 1, "base_pose": [0, 0, 0],
                                "arm": [0.0] * 5, "body": ["127.0.0.1", 0]}))  # fmt: skip
    for bad in (["--can", "nosuch:bus"], ["--can", "virtual:ok", "--base-can", "broken"]):
        assert body.main(["--spec", str(spec), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("body a: bus ") and "Traceback" not in err


def test_a_scenario_the_robot_bus_cannot_carry_is_refused_before_anything_is_made() -> None:
    """CAN frame faults on EtherCAT (no CAN frame there), an injected NaN report with the
    robot's own agent command (it injects nothing), phase profiling of the process demo's
    agent: each a ConfigError saying what to use, raised before any namespace, folder or
    socket exists (the LAN here is never opened)."""
    from youbot_hil.tools.demo.scenario import FaultSpec

    root = Path(__file__).resolve().parents[1] / "tools" / "scenarios"
    lossy = load_scenario(root / "lossy-can.toml")
    nan = dataclasses.replace(load_scenario(), faults=(FaultSpec("nan_report", 1.0, "a"),))
    cases = [(lossy, "ethercat", False, "garbles CAN frames.*--robot-bus can or in-process"),
             (nan, "can", False, "'nan_report'.*--robot-bus in-process"),
             (load_scenario(), "in-process", True, "phase profiling.*ethercat or can")]  # fmt: skip
    for scenario, bus, profile, message in cases:
        lan = netns.Lan(prefix="ybrefuse")
        with pytest.raises(ConfigError, match=message):
            Rehearsal(scenario, lan, robot_bus=bus, profile_phases=profile)
        assert lan.hosts == [] and lan.made == []


def test_a_can_body_faults_its_frames_as_the_scenario_says() -> None:
    """``--robot-bus can``: the body's simulated controllers apply the spec's CAN faults
    (the scenario's noise), as the process demo's agent process does; the EtherCAT body's
    unused bus applies none."""
    import can

    from youbot_hil.sim_backend.faults import FaultConfig
    from youbot_hil.tools.demo.processes.body import make_sim

    noise = {"drop": 0.1, "delay": 0.0, "duplicate": 0.0, "corrupt": 0.02}
    spec = {"name": "a", "base_pose": [0.0, 0.0, 0.0], "arm": [0.0] * 5, "can_faults": noise}
    sim = make_sim(spec, 0.0, can.Bus(interface="virtual", channel="body-faults"))
    try:
        assert sim.faults == FaultConfig(drop=0.1, corrupt=0.02)
    finally:
        sim.close()
    unused = make_sim(spec, 0.0)
    try:
        assert not unused.faults.per_frame
    finally:
        unused.close()
