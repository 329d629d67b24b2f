"""Fault campaign in lockstep: kill the coordinator, kill an agent, stop MoCap, NaN in a report.

For each: the fault is detected within its watchdog's timeout, every surviving robot is
commanded to stop within two base ticks of the detection, every robot comes to rest, no
joint limit is exceeded (ground truth), and the records say why.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from youbot_hil.tools.demo.lockstep import LockstepDemo, lockstep_results
from youbot_hil.tools.demo.scenario import FaultSpec, load_scenario

FAULT_AT = 3.0  # [s], during transport, before the obstacle
BASE_TICK = 1.0 / 50.0
ARM_TICK = 1.0 / 250.0


def run_with(fault: FaultSpec) -> tuple[LockstepDemo, dict[str, Any]]:
    scenario = dataclasses.replace(load_scenario(), faults=(fault,), settle_s=1.0)
    demo = LockstepDemo(scenario, seed=1)
    try:
        demo.start()
        demo.run(FAULT_AT + 3.0)
    finally:
        demo.close()
    return demo, lockstep_results(demo)


def stop_times(res: dict[str, Any], names: list[str]) -> list[float]:
    times = [res["stops"][n]["stop_time_s"] for n in names]
    assert all(t is not None for t in times), res["stops"]
    return [float(t) for t in times]


def common_checks(res: dict[str, Any]) -> None:
    assert res["run"]["end"] == "stopped"
    assert res["limits"]["max_joint_velocity_ratio"] <= 1.0
    assert res["limits"]["min_position_limit_margin_rad"] > 0.0
    for name, stop in res["stops"].items():
        assert stop["standstill_s"] is not None, f"{name} never came to rest"
    assert res["goal_reached"] is False


def test_kill_coordinator() -> None:
    _, res = run_with(FaultSpec("kill_coordinator", FAULT_AT))
    common_checks(res)
    codes = {(f["source"], f["code"]) for f in res["faults"]}
    assert codes == {("a", "LOST_COORDINATOR"), ("b", "LOST_COORDINATOR")}
    detect = min(f["time_s"] for f in res["faults"])
    assert detect - FAULT_AT <= 0.05 + BASE_TICK + ARM_TICK  # coordinator timeout 50 ms
    assert max(stop_times(res, ["a", "b"])) - detect <= 2 * BASE_TICK + 1e-9


def test_kill_agent() -> None:
    _, res = run_with(FaultSpec("kill_agent", FAULT_AT, agent="b"))
    common_checks(res)
    lost = [f for f in res["faults"] if f["source"] == "coordinator"]
    assert lost and lost[0]["code"] == "LOST_AGENT" and lost[0]["agent"] == "b"
    detect = lost[0]["time_s"]
    assert detect - FAULT_AT <= 2 * BASE_TICK + 1e-9
    (a_stop,) = stop_times(res, ["a"])
    assert a_stop - detect <= 2 * BASE_TICK + 1e-9
    assert "lost" in res["stops"]["a"]["records"][0]["reason"]
    # b's own controllers stop it when their communication timeout expires (100 ms)
    assert res["stops"]["b"]["standstill_s"] - FAULT_AT < 1.0


def test_stop_mocap() -> None:
    _, res = run_with(FaultSpec("stop_mocap", FAULT_AT))
    common_checks(res)
    codes = {f["code"] for f in res["faults"] if f["source"] in ("a", "b")}
    assert codes == {"LOST_MOCAP"}
    detect = min(f["time_s"] for f in res["faults"])
    assert detect - FAULT_AT <= 0.1 + 0.01 + ARM_TICK  # mocap timeout + latency
    assert max(stop_times(res, ["a", "b"])) - detect <= 2 * BASE_TICK + 1e-9


def test_nan_report() -> None:
    _, res = run_with(FaultSpec("nan_report", FAULT_AT, agent="a"))
    common_checks(res)
    own = [f for f in res["faults"] if f["source"] == "a"]
    assert own and own[0]["code"] == "NON_FINITE" and "report refused" in own[0]["reason"]
    group = [f for f in res["faults"] if f["source"] == "coordinator"]
    assert group and group[0]["code"] == "AGENT_FAULT" and group[0]["agent"] == "a"
    detect = own[0]["time_s"]
    assert detect - FAULT_AT <= BASE_TICK + 1e-9
    assert max(stop_times(res, ["a", "b"])) - detect <= 2 * BASE_TICK + 1e-9
    assert res["wire"]["coordinator"]["non_finite"] == 0  # the NaN never left agent a


@pytest.mark.parametrize("kind", ["kill_coordinator", "stop_mocap"])
def test_stopped_agents_stay_stopped(kind: str) -> None:
    demo, _ = run_with(FaultSpec(kind, FAULT_AT))
    for m in demo.members:
        assert m.agent.stopped
        assert not m.agent.moving_allowed
        assert m.agent.arm.state.value != "enabled"
