"""The demo in lockstep: the seed experiment's results, determinism, three agents, scenarios."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.agent.runtime import AgentState
from youbot_hil.tools.cli.main import main
from youbot_hil.tools.demo.lockstep import LockstepDemo, lockstep_results
from youbot_hil.tools.demo.scenario import load_scenario, parse_scenario, with_agents


def run_demo(agents: int = 2, duration: float | None = None, seed: int = 0) -> dict[str, Any]:
    scenario = with_agents(load_scenario(), agents)
    demo = LockstepDemo(scenario, seed=seed)
    try:
        demo.start()
        demo.run(duration)
    finally:
        demo.close()
    return lockstep_results(demo)


@pytest.fixture(scope="module")
def results() -> dict[str, Any]:
    return run_demo()


def test_goal_reached_without_faults(results: dict[str, Any]) -> None:
    assert results["goal_reached"] is True
    assert results["faults"] == []
    assert results["final_object_error_m"] <= 0.02 + 1e-6
    assert results["run"]["end"] == "stopped"


def test_obstacle_kept_clear_and_grasp_held(results: dict[str, Any]) -> None:
    assert set(results["min_clearance_m"]) == {"a", "b"}
    assert all(c > 0.0 for c in results["min_clearance_m"].values())
    assert results["failure"] is None
    assert results["min_object_clearance_m"] > 0.0
    for kinds in results["min_body_clearance_m"].values():
        assert set(kinds) == {"joints", "links", "base"} and min(kinds.values()) > 0.0
    # gripper frames (the physical grasp): 2.9 mm, 0.0034 rad measured; issue 13's target
    # for two robots is 5 mm / 0.5 deg
    assert results["max_grasp_error_m"] < 0.005
    assert results["max_grasp_error_rad"] < math.radians(0.5)
    assert results["max_object_frame_error_m"] < 0.015
    assert results["limits"]["max_joint_velocity_ratio"] <= 1.0
    assert results["limits"]["min_position_limit_margin_rad"] > 0.0


def test_avoidance_on_a_only_and_weights_lean_toward_a(results: dict[str, Any]) -> None:
    peak = results["peak_avoidance_activation"]
    assert peak["a"] > 0.5
    assert peak["b"] == 0.0
    assert results["avoiding_samples"] > 10
    assert results["mean_weight_toward_avoiding_agent"] > 0.5


def test_timing_and_counters_reported(results: dict[str, Any]) -> None:
    assert results["deadline_miss_ratio"] == 0.0  # lockstep: the virtual clock never slips
    assert 0.0 <= results["cpu_overrun_ratio"] <= 1.0  # the honest figure: CPU time vs period
    for name in ("a_arm", "a_base", "b_arm", "b_base"):
        assert results["timing"][name]["ticks"] > 0
        assert results["timing"][name]["cpu_step_p99_us"] > 0.0
        assert results["timing"][name]["cpu_overruns"] >= 0
    for res in results["cooperative_residual"].values():
        assert 0.0 <= res["mean"] <= res["max"]
    for can in results["can"].values():
        assert can["driver"]["frames_sent"] > 0
        assert can["driver"]["decode_errors"] == 0
    assert results["wire"]["coordinator"]["accepted"] > 0
    json.dumps(results)  # JSON-ready


def test_deterministic_for_a_seed() -> None:
    first = run_demo(duration=1.5, seed=3)
    second = run_demo(duration=1.5, seed=3)
    for key in ("final_object_error_m", "min_clearance_m", "max_grasp_error_m"):
        assert first[key] == second[key]


@pytest.mark.slow
def test_a_lockstep_demo_runs_once() -> None:
    """Its ticks start at t = 0: a second run would replay those times on devices already
    past them (both arms faulted on a following error when it was allowed)."""
    demo = LockstepDemo(load_scenario(), seed=0)
    try:
        demo.start()
        demo.run(0.1)
        with pytest.raises(ConfigError, match="runs once"):
            demo.run(0.2)
        assert all(m.agent.state is not AgentState.FAULT for m in demo.members)
    finally:
        demo.close()


def test_three_agents() -> None:
    res = run_demo(agents=3, duration=30.0)
    assert res["run"]["agents"] == 3
    assert res["faults"] == []
    assert res["goal_reached"] is True
    assert len(res["min_clearance_m"]) == 3
    assert all(c > 0.0 for c in res["min_clearance_m"].values())
    assert res["max_object_frame_error_m"] < 0.03
    assert set(res["grasp_error_pairs"]) == {"a-b", "a-c", "b-c"}
    # the gripper figure of three robots (issue 13 target: 10 mm) is not met yet: 31 mm
    assert res["max_grasp_error_m"] < 0.05


def test_cli_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "demo.json"
    code = main(["demo", "--duration", "0.5", "--quiet", "--json", str(out)])
    data = json.loads(out.read_text())
    assert code == 1  # cut short: goal not reached
    assert data["goal_reached"] is False
    assert data["faults"] == []
    assert (tmp_path / "demo.rrd").stat().st_size > 0


def test_default_scenario_loads() -> None:
    sc = load_scenario()
    assert [r.name for r in sc.robots] == ["a", "b"]
    assert sc.obstacles and sc.arm_rate_hz == 250.0 and sc.base_rate_hz == 50.0


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"robot": [{"name": "a", "base_pose": [0, 0, 0]}]}, "two"),
        (
            {
                "robot": [
                    {"name": "a", "base_pose": [0, 0, 0]},
                    {"name": "a", "base_pose": [1, 0, 0]},
                ]
            },
            "unique",
        ),
        ({"robot": [{"name": "a"}, {"name": "b", "base_pose": [1, 0, 0]}]}, "base_pose"),
        ({"bogus": {}}, "unknown"),
        ({"rates": {"arm_hz": 250.0, "base_hz": 60.0}}, "multiple"),
        ({"fault": [{"kind": "meteor", "at_s": 1.0}]}, "kind"),
        ({"fault": [{"kind": "kill_agent", "at_s": 1.0, "agent": "zz"}]}, "agent"),
        ({"noise": {"can_drop": 2.0}}, "outside"),
        ({"obstacle": [{"center": [1, 2], "radius": 0.2}]}, "expected 3 entries"),
    ],
)
def test_bad_scenarios_are_refused(doc: dict[str, Any], message: str) -> None:
    base = {
        "robot": [{"name": "a", "base_pose": [0, 0.4, 0]}, {"name": "b", "base_pose": [0, -0.4, 0]}]
    }
    with pytest.raises(ConfigError, match=message):
        parse_scenario({**base, **doc}, "test.toml")


def test_goal_rotation_turns_the_goal_orientation_about_the_object_axes() -> None:
    import pinocchio as pin

    from youbot_hil.tools.demo.world import layout

    base = {
        "robot": [
            {"name": "a", "base_pose": [0, 0.4, 0]},
            {"name": "b", "base_pose": [0, -0.4, 0]},
        ],
        "object": {"quaternion": [0.0, 0.0, math.sin(0.25), math.cos(0.25)]},  # yaw 0.5 rad
    }
    plain = layout(parse_scenario(base, "t.toml")).goal
    assert plain.goal_quaternion == pytest.approx((0.0, 0.0, math.sin(0.25), math.cos(0.25)))
    turned = layout(parse_scenario({**base, "goal": {"rotation": [0.3, 0.0, 0.0]}}, "t.toml"))
    x, y, z, w = turned.goal.goal_quaternion
    r = pin.Quaternion(w, x, y, z).toRotationMatrix()
    expected = pin.rpy.rpyToMatrix(0.0, 0.0, 0.5) @ pin.rpy.rpyToMatrix(0.3, 0.0, 0.0)
    np.testing.assert_allclose(r, expected, atol=1e-12)
    with pytest.raises(ConfigError, match="rotation"):
        parse_scenario({**base, "goal": {"rotation": [0.3, 0.0]}}, "t.toml")


def test_with_agents_adds_robots_on_the_line() -> None:
    sc = with_agents(load_scenario(), 3)
    assert [r.name for r in sc.robots] == ["a", "b", "c"]
    assert sc.robots[2].base_pose[1] == pytest.approx(-1.35)
    assert dataclasses.replace(sc).robots[2].agent_id == 3
    # the bar reaches the added grasp: it overhangs c as it overhung a and b (0.05 m)
    assert sc.object_half_sizes == pytest.approx((0.03, 0.95, 0.02))
    four = with_agents(load_scenario(), 4)
    packaged = load_scenario(SCENARIOS / "four-robots.toml")
    assert four.object_half_sizes == pytest.approx(packaged.object_half_sizes)
    for ours, theirs in zip(four.robots, packaged.robots, strict=True):
        assert ours.base_pose == pytest.approx(theirs.base_pose)
    # taking fewer robots than the scenario has keeps its box
    assert with_agents(packaged, 2).object_half_sizes == packaged.object_half_sizes


SCENARIOS = Path(__file__).resolve().parents[1] / "tools" / "scenarios"


#: The packaged scenarios and the bounds each run is held to (issue 13's "done when": the
#: goal, positive clearances, gripper displacement at most 5 mm / 0.5 degree with two
#: robots, at most 10 mm with three or four, the weight leaning to the avoiding agent;
#: measured figures in the comments).
LIBRARY = {
    "default": {"grasp_m": 0.005, "weight": 0.8},  # 1.17 mm
    "obstacle-b": {"grasp_m": 0.005, "weight": 0.8},  # 1.13 mm
    "obstacle-ahead": {"grasp_m": 0.005, "weight": 0.8},  # 1.30 mm
    "two-obstacles": {"grasp_m": 0.005, "weight": None},  # 1.19 mm
    "noisy-mocap": {"grasp_m": 0.005, "weight": 0.8},  # 2.69 mm
    "lossy-can": {"grasp_m": 0.005, "weight": 0.8},  # 1.13 mm
    "three-robots": {"grasp_m": 0.010, "weight": None, "projects": ("a", "c")},  # 2.28 mm
    "four-robots": {"grasp_m": 0.010, "weight": None, "projects": ("a", "d")},  # 2.10 mm
    # both bases step aside and turn under the bar; the projection acts on some ticks
    "diagonal-over": {"grasp_m": 0.005, "weight": None, "projects": None},  # 2.33 mm
}


def _run_packaged(name: str) -> dict[str, Any]:
    """The results of one lockstep run of the packaged scenario ``name``."""
    demo = LockstepDemo(load_scenario(SCENARIOS / f"{name}.toml"))
    try:
        demo.start()
        demo.run()
    finally:
        demo.close()
    return lockstep_results(demo)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_scenario_library(name: str) -> None:
    """Each packaged scenario: the goal, positive clearances of every body kind and of the
    object, the grasp at the grippers, the avoiding base's heading, the weights, and
    whether the projection of eqs. 10-11 acts."""
    bounds = LIBRARY[name]
    res = _run_packaged(name)
    assert res["goal_reached"] is True and res["faults"] == [] and res["failure"] is None
    assert res["min_object_clearance_m"] > 0.0
    assert all(c > 0.0 for c in res["min_clearance_m"].values())
    assert res["max_grasp_error_m"] < bounds["grasp_m"]
    assert res["max_grasp_error_rad"] < math.radians(0.5)
    # the mecanum base steps aside: no base turns more than 30 degrees
    assert max(res["max_heading_change_rad"].values()) < math.radians(30.0)
    if bounds["weight"] is not None:
        assert res["mean_weight_toward_avoiding_agent"] > bounds["weight"]
    # three or four robots: the end robots' arms reach the object frame's roll only through
    # the lever arm, their H lose that direction and eqs. 10-11 act on (almost) every tick
    projects = bounds.get("projects", ())
    proj = res["projection"]
    if projects is None:  # may act on some ticks: its share stays bounded
        assert proj["max_projected_share"] < 0.5
    elif projects:
        ranks = proj["min_admissible_rank"]
        assert all(ranks[name] < 5.9 for name in projects), ranks
        assert proj["projected_ticks"] > 0.5 * res["run"]["sim_time_s"] * 50
        assert 0.0 < proj["max_projected_share"] < 0.5
    else:
        assert proj["projected_ticks"] == 0


@pytest.mark.slow
def test_an_object_that_cannot_pass_stops_blocked_before_touching() -> None:
    """object-over: a hemisphere under the bar's path that the arms cannot lift the bar
    over. The object rows hold it in front; the coordinator stops the group BLOCKED with
    its reason; every clearance stays positive."""
    res = _run_packaged("object-over")
    assert res["goal_reached"] is False and res["failure"] is None
    assert [f["code"] for f in res["faults"]] == ["BLOCKED"]
    assert "no progress toward the goal" in res["faults"][0]["reason"]
    assert res["min_object_clearance_m"] > 0.0
    assert all(c > 0.0 for c in res["min_clearance_m"].values())
    assert res["max_grasp_error_m"] < 0.005


def test_negative_clearance_is_a_failed_run_with_its_exit_code() -> None:
    from youbot_hil.tools.cli.demo import exit_code
    from youbot_hil.tools.cli.status import COLLISION
    from youbot_hil.tools.demo.metrics import TruthMetrics
    from youbot_hil.tools.demo.results import failure

    m = TruthMetrics(["a"], [], [])
    m.min_body_clearance = {"a": {"joints": 0.1, "links": 0.05, "base": 0.2}}
    m.min_object_clearance = 0.02
    assert failure(m) is None
    m.min_object_clearance = -0.021
    fail = failure(m)
    assert fail is not None and fail["kind"] == "collision" and "object -21.0 mm" in fail["reason"]
    res = {"run": {"end": "stopped"}, "faults": [], "goal_reached": True, "failure": fail}
    assert exit_code(res) == COLLISION
