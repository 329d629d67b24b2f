"""Forged, replayed, reordered, truncated and oversized packets: no effect on motion, counted.

Two lockstep runs with the same seed; in the second an attacker on the datagram network
sends bad packets to both agents and to the coordinator every base tick. The ground truth
(joint angles, base poses) must be bit-for-bit the same as in the clean run, and every bad
packet must show up in the receivers' drop counters.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from youbot_hil.common.clock import VirtualClock
from youbot_hil.control.link.keys import generate_key
from youbot_hil.control.link.wire import (
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    Signer,
)
from youbot_hil.tools.demo.lockstep import COORDINATOR_ADDR, LockstepDemo
from youbot_hil.tools.demo.scenario import load_scenario

DURATION = 2.5
ROGUE = ("127.0.0.1", 47999)


def truth(demo: LockstepDemo) -> list[tuple[float, ...]]:
    out = []
    for m in demo.members:
        pose = m.rig.sim.base_pose()
        out.append((*m.rig.sim.joint_angles(), pose.x, pose.y, pose.yaw))
    return out


class Attacker:
    """Captures the coordinator's real packets and throws bad ones at everybody."""

    def __init__(self, demo: LockstepDemo) -> None:
        self.demo = demo
        self.net = demo.network
        self.rogue = self.net.endpoint(ROGUE)
        self.captured: list[bytes] = []
        self.sent = 0
        transport = demo.coordinator.transport
        real_send = transport.send

        def spy(data: bytes, addr: tuple[str, int]) -> None:
            if addr == self.agent_addrs[0]:
                self.captured.append(bytes(data))
            real_send(data, addr)

        transport.send = spy  # type: ignore[method-assign]
        self.agent_addrs = [m.agent.link.transport.address for m in demo.members]
        wrong = generate_key(1)  # same key id, wrong secret
        clock = demo.clock
        self.forger_cmd = Signer(wrong, 0, clock)
        self.forger_rep = Signer(wrong, 1, clock)
        self.future = Signer(demo.key, 0, VirtualClock(1e6))  # right key, far-future stamp

    def __call__(self, demo: LockstepDemo, now: float) -> None:
        if now < 0.5 or len(self.captured) < 3 or round(now * 250) % 5:
            return
        stop = CoordinatorCommand(0, now, Action.STOP, True, (0.0,) * 6, (0.0,) * 6, 7, "x")
        bad = [
            self.forger_cmd.sign(stop),  # forged (bad tag)
            self.captured[-1],  # replayed (already accepted)
            self.captured[-3],  # reordered/replayed (older counter)
            self.captured[-1][:-5],  # truncated
            self.captured[-1] + bytes(2000),  # oversized
            self.future.sign(stop),  # right key, timestamp far ahead
        ]
        for addr in self.agent_addrs:
            for data in bad:
                self.net.deliver(data, ROGUE, addr)
                self.sent += 1
        report = AgentReport.from_arrays(
            0, now, np.zeros(6), np.eye(6), np.zeros(3), (0, 0, 0, 1), AgentStatus.FAULT, 9, "x"
        )
        for data in (self.forger_rep.sign(report), b"\x00" * 10, b"YH" + bytes(3000)):
            self.net.deliver(data, ROGUE, COORDINATOR_ADDR)
            self.sent += 1


def run(attack: bool) -> tuple[LockstepDemo, Attacker | None]:
    scenario = dataclasses.replace(load_scenario(), faults=())
    demo = LockstepDemo(scenario, seed=5)
    attacker = Attacker(demo) if attack else None
    if attacker is not None:
        demo.extra_hooks.append(attacker)
    try:
        demo.start()
        demo.run(DURATION)
    finally:
        demo.close()
    return demo, attacker


def test_bad_packets_change_nothing_and_are_counted() -> None:
    clean, _ = run(attack=False)
    attacked, attacker = run(attack=True)
    assert attacker is not None and attacker.sent > 100
    assert truth(attacked) == truth(clean)
    for m in attacked.members:
        assert m.agent.state.value == "active" and not m.agent.records
        st = m.agent.link.stats
        assert st.bad_tag > 0 and st.truncated > 0 and st.oversized > 0
        assert st.replayed + st.reordered > 0 and st.future > 0
    c = attacked.coordinator
    assert not c.faults and c.stats.bad_tag > 0 and c.stats.truncated > 0
    assert c.stats.oversized > 0
