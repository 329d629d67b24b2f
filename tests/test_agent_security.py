"""Hostile packets, and a compromised robot, change nothing in the motion and are counted.

Two lockstep runs with the same seed; in the second, every base tick:

* an outsider on the datagram network replays, reorders, truncates, pads and forges packets
  towards both agents and the coordinator;
* robot a's node, holding everything robot a holds (its key file), tries to command robot b
  as the coordinator (copying the coordinator's session and a higher counter from packets it
  sniffs), to command it as itself, to report as robot b, and to command the coordinator.

The ground truth (joint angles, base poses) of both robots must be bit-for-bit that of the
clean run, and every hostile packet must show up in the receivers' drop counters.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from youbot_hil.control.link.wire import (
    HEADER,
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    DropReason,
    Header,
    MsgType,
    seal,
)
from youbot_hil.tools.demo.lockstep import COORDINATOR_ADDR, LockstepDemo
from youbot_hil.tools.demo.scenario import load_scenario

DURATION = 2.5
ROGUE = ("127.0.0.1", 47999)
STOP = CoordinatorCommand(0, 0.0, Action.STOP, True, (0.0,) * 6, (0.0,) * 6, 7, "x")
TURN = CoordinatorCommand(0, 0.0, Action.TRANSPORT, False, (0.0,) * 5 + (0.5,), (0.0,) * 6)


def truth(demo: LockstepDemo) -> list[tuple[float, ...]]:
    out = []
    for m in demo.members:
        pose = m.rig.sim.base_pose()
        out.append((*m.rig.sim.joint_angles(), pose.x, pose.y, pose.yaw))
    return out


def fields(data: bytes) -> tuple[int, ...]:
    """(sender, receiver, session, counter, echo session, echo counter) of a sniffed packet."""
    v = HEADER.unpack_from(data)
    return v[4], v[5], v[7], v[8], v[9], v[10]


class Attacker:
    """Sniffs the real traffic and throws hostile packets; counts what it sent to whom."""

    def __init__(self, demo: LockstepDemo) -> None:
        self.net = demo.network
        self.rogue = self.net.endpoint(ROGUE)
        self.to_b: list[bytes] = []  # coordinator -> b
        self.from_b: list[bytes] = []  # b -> coordinator
        self.sent: Counter[str] = Counter()
        a, b = demo.members
        self.a_addr, self.b_addr = a.agent.link.transport.address, b.agent.link.transport.address
        self._spy(demo.coordinator.transport, self.b_addr, self.to_b)
        self._spy(b.agent.link.transport, COORDINATOR_ADDR, self.from_b)
        # robot a's node: everything robot a holds is its key file, the pair key (a, coord)
        self.key_a = demo.keys["robot_a"].coordinator.keys[0]
        self.a_id, self.b_id = a.rig.spec.agent_id, b.rig.spec.agent_id

    @staticmethod
    def _spy(transport: object, dst: tuple[str, int], into: list[bytes]) -> None:
        real_send = transport.send  # type: ignore[attr-defined]

        def spy(data: bytes, addr: tuple[str, int]) -> None:
            if addr == dst:
                into.append(bytes(data))
            real_send(data, addr)

        transport.send = spy  # type: ignore[attr-defined]

    def _send(self, data: bytes, to: tuple[str, int], who: str) -> None:
        self.net.deliver(data, ROGUE, to)
        self.sent[who] += 1

    def __call__(self, demo: LockstepDemo, now: float) -> None:
        quiet = now < 0.5 or now > DURATION - 0.1 or round(now * 250) % 5
        if quiet or len(self.to_b) < 3 or len(self.from_b) < 3:
            return
        self._outsider(now)
        self._robot_a(now)

    def _outsider(self, now: float) -> None:
        last = self.to_b[-1]
        for data in (last, self.to_b[-3], last[:-5], last + bytes(2000), b"\x00" * 10):
            self._send(data, self.b_addr, "b")
        for data in (self.from_b[-1], self.from_b[-2][:-1], b"YH" + bytes(3000)):
            self._send(data, COORDINATOR_ADDR, "coordinator")

    def _robot_a(self, now: float) -> None:
        coord, b, *_ = (0, self.b_id)
        _, _, c_session, c_counter, _, _ = fields(self.to_b[-1])
        _, _, b_session, b_counter, _, _ = fields(self.from_b[-1])
        huge = c_counter + (1 << 40)
        forged = [
            # as the coordinator towards b: its session, a higher counter, b's latest echo
            (MsgType.COMMAND, coord, b, c_session, huge, b_session, b_counter, STOP),
            (MsgType.COMMAND, coord, b, c_session, huge + 1, b_session, b_counter, TURN),
            # as itself towards b (b holds no key of a)
            (MsgType.COMMAND, self.a_id, b, c_session, huge, b_session, b_counter, STOP),
        ]
        for msg_type, sender, receiver, *ids, msg in forged:
            h = Header(msg_type, self.key_a.key_id, sender, receiver, *ids)
            self._send(seal(msg, self.key_a, h), self.b_addr, "b")
        fault = AgentReport.from_arrays(
            0, now, np.zeros(6), np.eye(6), np.zeros(3), (0, 0, 0, 1), AgentStatus.FAULT, 9, "x"
        )
        towards_coordinator = [
            # as robot b towards the coordinator: b's session, a higher counter
            (MsgType.REPORT, b, coord, b_session, b_counter + (1 << 40), c_session, c_counter,
             fault),
            # as itself, commanding the coordinator
            (MsgType.COMMAND, self.a_id, coord, 1, 1 << 50, c_session, c_counter, STOP),
        ]  # fmt: skip
        for msg_type, sender, receiver, *ids, msg in towards_coordinator:
            h = Header(msg_type, self.key_a.key_id, sender, receiver, *ids)
            self._send(seal(msg, self.key_a, h), COORDINATOR_ADDR, "coordinator")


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


def test_hostile_packets_and_a_compromised_robot_change_nothing_and_are_counted() -> None:
    clean, _ = run(attack=False)
    attacked, attacker = run(attack=True)
    assert attacker is not None and attacker.sent["b"] > 100
    assert truth(attacked) == truth(clean)  # both robots, bit for bit
    for m in attacked.members:
        assert m.agent.state.value == "active" and not m.agent.records
    # every hostile packet is refused and counted, each under its reason
    _, b_clean = clean.members
    _, b = attacked.members
    st, st0 = b.agent.link.stats, b_clean.agent.link.stats
    assert st.dropped - st0.dropped == attacker.sent["b"]
    assert st.accepted == st0.accepted and b.agent.link.counters == b_clean.agent.link.counters
    n = attacker.sent["b"] // 8  # attack rounds
    assert (st.bad_tag, st.unknown_sender, st.truncated, st.oversized) == (2 * n, n, 2 * n, n)
    assert st.replayed + st.reordered == 2 * n
    c, c0 = attacked.coordinator, clean.coordinator
    assert not c.faults and c.stats.accepted == c0.stats.accepted
    assert c.stats.dropped - c0.stats.dropped == attacker.sent["coordinator"]
    assert (c.stats.bad_tag, c.stats.forbidden, c.stats.replayed) == (n, n, n)
    assert c.stats.count(DropReason.TRUNCATED) == n and c.stats.oversized == n
