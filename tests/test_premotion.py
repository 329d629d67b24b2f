"""The pre-motion check: before the first motion each agent compares the MoCap pose of its
base with the robot (level, at its start pose, moving as its odometry) and refuses to
enable otherwise. Lockstep demo rigs with one thing wrong each."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from youbot_hil.control.agent.runtime import AgentFault, AgentParams, AgentState
from youbot_hil.driver.devices import DeviceState
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
from youbot_hil.mocap.transform import MocapTransform, quat_from_axis_angle
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.lockstep import LockstepDemo
from youbot_hil.tools.demo.scenario import load_scenario

RUN_S = 1.0  # [s] simulated: the agents enable within a few base ticks when all is well


def _run() -> LockstepDemo:
    scenario = dataclasses.replace(load_scenario(), settle_s=0.2)
    demo = LockstepDemo(scenario, seed=1)
    try:
        demo.start()
        demo.run(RUN_S)
    finally:
        demo.close()
    return demo


def _refused(demo: LockstepDemo, name: str) -> str:
    member = next(m for m in demo.members if m.name == name)
    agent = member.agent
    assert agent.state is AgentState.FAULT
    record = agent.records[0]
    assert record.code is AgentFault.STARTUP
    assert record.reason.startswith("pre-motion check: ")
    assert agent.arm.state is not DeviceState.ENABLED
    assert agent.base.state is not DeviceState.ENABLED
    assert max(abs(v) for v in member.rig.sim.joint_velocities()) == 0.0
    return record.reason


def test_all_well_enables_both_and_a_tilted_base_would_not() -> None:
    demo = _run()
    for m in demo.members:
        assert m.agent.premotion_problem() is None
        assert m.agent.state in (AgentState.READY, AgentState.ACTIVE), m.agent.records
    agent = demo.members[0].agent
    pose = agent._last_pose
    assert pose is not None
    on_its_side = quat_from_axis_angle((1.0, 0.0, 0.0), math.pi / 2)  # y up read as z up
    agent._last_pose = dataclasses.replace(pose, orientation=on_its_side)
    problem = agent.premotion_problem()
    assert problem is not None and "tilted 90 deg" in problem and "up axis" in problem


def test_wrong_up_axis_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """The simulated Motive streams y up; agent a's config says z (the default)."""
    original = world.mocap_client

    def client(robot: Any, clock: Any, server: Any = None) -> NatNetClient:
        if robot.name != "a":
            return original(robot, clock, server)
        config = ClientConfig(
            multicast_group=None,
            bodies=(BodyMapping(robot.name, rigid_body_id=robot.agent_id),),
            transform=MocapTransform.z_up(),
        )
        return NatNetClient(config, clock)

    monkeypatch.setattr(world, "mocap_client", client)
    demo = _run()
    reason = _refused(demo, "a")
    assert "at height -0.4" in reason and "up axis" in reason


def test_base_not_at_its_start_pose_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    original = world.agent_params

    def params(scenario: Any, lay: Any, robot: Any) -> AgentParams:
        p = original(scenario, lay, robot)
        if robot.name != "b":
            return p
        x, y, yaw = robot.base_pose
        return dataclasses.replace(p, start_pose=(x + 0.5, y, yaw))  # says 0.5 m ahead

    monkeypatch.setattr(world, "agent_params", params)
    demo = _run()
    reason = _refused(demo, "b")
    assert "start_pose" in reason and "0.500 m" in reason
