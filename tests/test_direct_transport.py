"""The direct backend (sim_backend.direct): the process image straight into the simulated
firmware, with the lockstep timing of the CAN path and the same results."""

from __future__ import annotations

import dataclasses

import can
import pytest

from youbot_hil.common.errors import ConfigError, MailboxError
from youbot_hil.driver.process_image import ControllerMode, JointCommand, StatusFlag
from youbot_hil.driver.tmcl import TmclParam, get_param, set_param
from youbot_hil.sim_backend.direct import DirectTransport
from youbot_hil.sim_backend.faults import FaultConfig
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.demo.lockstep import LockstepDemo, lockstep_results
from youbot_hil.tools.demo.scenario import NoiseSpec, load_scenario

MOVE = JointCommand(ControllerMode.VELOCITY, 500)


def _sim(faults: FaultConfig | None = None) -> SimulatedYoubot:
    return SimulatedYoubot(can.Bus(interface="virtual", channel="direct-test"), faults=faults,
                           owns_bus=True)  # fmt: skip


def test_commands_apply_at_the_next_step_and_statuses_come_back() -> None:
    with _sim() as sim:
        t = DirectTransport(sim)
        t.send_commands({5: MOVE, 1: MOVE})
        assert t.receive() == {}  # lockstep: nothing before the simulator's step
        sim.step(0.004)
        first = t.receive(expect=(1, 5))
        assert set(first) == {1, 5}
        assert first[5].flags & StatusFlag.VELOCITY_MODE  # the flags come with every image
        assert t.report.flags_fresh == {1, 5} and t.report.answers == {}
        assert t.receive() == {}  # each status once
        for k in range(2, 30):
            t.send_commands({5: MOVE})
            sim.step(0.004 * k)
        assert t.receive()[5].velocity == 500  # the firmware ramped to the commanded rpm
        assert t.stats.frames_sent == 30 and t.stats.frames_received == 30
        assert sim.stats.commands == 30


def test_mailbox_is_answered_by_the_firmware() -> None:
    with _sim() as sim:
        t = DirectTransport(sim)
        t.mailbox(6, set_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT, 250))
        reply = t.mailbox(6, get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT))
        assert reply.ok and reply.value == 250
        with pytest.raises(MailboxError, match="refused"):
            t.mailbox(6, get_param(255))  # a parameter the firmware does not know


def test_a_silent_node_answers_nothing() -> None:
    with _sim(FaultConfig(silent_nodes=frozenset({7}))) as sim:
        t = DirectTransport(sim)
        t.send_commands({6: MOVE, 7: MOVE})
        sim.step(0.004)
        assert set(t.receive()) == {6}
        with pytest.raises(MailboxError, match="no reply"):
            t.mailbox(7, get_param(TmclParam.MAX_CURRENT))
        assert t.stats.mailbox_timeouts == 1


def test_unknown_nodes_and_a_closed_port_are_refused() -> None:
    with _sim() as sim:
        with pytest.raises(ConfigError, match="not simulated"):
            DirectTransport(sim, nodes=(5, 42))
        t = DirectTransport(sim, nodes=(5,))
        t.send_commands({6: MOVE})  # not this port's node
        t.close()
        t.send_commands({5: MOVE})
        sim.step(0.004)
        assert t.receive() == {} and t.stats.send_errors == 2


def test_frame_faults_need_the_can_backend() -> None:
    sc = load_scenario(None)
    lossy = dataclasses.replace(sc, noise=dataclasses.replace(sc.noise, can_drop=0.1))
    with pytest.raises(ConfigError, match="can-virtual"):
        LockstepDemo(lossy, backend="direct")
    demo = LockstepDemo(lossy)  # auto: the frames are needed
    try:
        assert {m.rig.backend for m in demo.members} == {"can-virtual"}
    finally:
        demo.close()
    assert isinstance(sc.noise, NoiseSpec)


def _run(backend: str) -> dict[str, object]:
    demo = LockstepDemo(load_scenario(None), seed=3, backend=backend)
    try:
        demo.start()
        demo.run(4.0)
    finally:
        demo.close()
    return lockstep_results(demo)


def test_the_direct_backend_moves_the_robots_as_the_can_path_does() -> None:
    """Same firmware, same timing: the first 4 s of the seed scenario agree to 1e-9."""
    can_run, direct_run = _run("can-virtual"), _run("direct")
    assert can_run["run"]["backend"] == "can-virtual"  # type: ignore[index]
    assert direct_run["run"]["backend"] == "direct"  # type: ignore[index]
    for key in ("final_object_error_m", "max_grasp_error_m", "max_grasp_error_rad"):
        assert direct_run[key] == pytest.approx(can_run[key], abs=1e-9), key
    assert direct_run["min_clearance_m"] == pytest.approx(can_run["min_clearance_m"], abs=1e-9)
    assert direct_run["faults"] == can_run["faults"] == []
