"""Sessions: handshake, freshness on the receiver's own clock, restarts, replay, roles.

The two ends run on clocks that count from different boots (offsets of +3600 s and -600 s,
and any offset a property test draws) and at different rates: nothing compares them.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.clock import OffsetClock, VirtualClock
from youbot_hil.common.errors import WireError
from youbot_hil.control.link.keys import NodeKeys, generate_group
from youbot_hil.control.link.session import Session
from youbot_hil.control.link.wire import (
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    DropReason,
    Header,
    Heartbeat,
    MsgType,
    PacketError,
    Register,
    seal,
)

GROUP = generate_group([("a", 1), ("b", 2)])
PERIOD = 0.02


def report(tick: int = 1) -> AgentReport:
    return AgentReport.from_arrays(
        tick, 0.0, np.zeros(6), np.eye(6), np.zeros(3), (0, 0, 0, 1), AgentStatus.READY
    )


def command(tick: int = 1) -> CoordinatorCommand:
    return CoordinatorCommand(tick, 0.0, Action.TRANSPORT, False, (0.1,) + (0.0,) * 5, (0.0,) * 6)


class World:
    """One coordinator and robot a, each on its own clock, driven by one virtual time base."""

    def __init__(self, coord_offset: float = 0.0, agent_offset: float = 0.0, rate: float = 1.0):
        self.base = VirtualClock(0.0)
        self.coord_clock = OffsetClock(self.base, coord_offset)
        self.agent_clock = OffsetClock(self.base, agent_offset, rate)
        self.coord = Session(GROUP["coordinator"], self.coord_clock)
        self.agent = self.new_agent()

    def new_agent(self, keys: NodeKeys = GROUP["robot_a"]) -> Session:
        return Session(keys, self.agent_clock)

    def exchange(self, tick: int) -> tuple[bool, bool]:
        """Robot a reports, the coordinator answers, one period passes; what was accepted."""
        got_report = self.coord.accept(self.agent.seal(report(tick), 0)) is not None
        got_command = self.agent.accept(self.coord.seal(command(tick), 1)) is not None
        self.base.advance(PERIOD)
        return got_report, got_command


def refused(session: Session, data: bytes, reason: DropReason) -> PacketError:
    before = session.stats.count(reason)
    with pytest.raises(PacketError) as info:
        session.open(data)
    assert info.value.reason is reason, info.value
    assert session.stats.count(reason) == before + 1
    return info.value


# --- handshake and clocks ------------------------------------------------------------------------
@pytest.mark.parametrize(("coord_offset", "agent_offset"), [(0.0, 3600.0), (0.0, -600.0),
                                                             (-600.0, 3600.0)])  # fmt: skip
def test_handshake_then_every_packet_is_accepted_across_clock_offsets(
    coord_offset: float, agent_offset: float
) -> None:
    w = World(coord_offset, agent_offset)
    assert w.exchange(0) == (False, True)  # the first report is the handshake; answered
    for k in range(1, 200):
        assert w.exchange(k) == (True, True)
    assert w.coord.stats.unproven == 1 and w.coord.stats.accepted == 199
    assert w.agent.stats.dropped == 0 and w.agent.stats.accepted == 200
    assert w.coord.stats.sessions == 1 and w.agent.stats.sessions == 1
    assert w.coord.peer_session(1) == w.agent.session_id
    assert w.agent.peer_session(0) == w.coord.session_id


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1e7, 1e7),
    st.floats(-1e7, 1e7),
    st.floats(1 - 1e-3, 1 + 1e-3),  # 1000 ppm: far beyond any crystal (typ. 50 ppm)
)
def test_any_offset_and_rate_drift_is_tolerated(c_off: float, a_off: float, rate: float) -> None:
    w = World(c_off, a_off, rate)
    w.exchange(0)
    assert all(w.exchange(k) == (True, True) for k in range(1, 30))


def test_a_packet_delayed_past_the_window_is_stale_on_the_receivers_clock() -> None:
    w = World(0.0, 3600.0)
    for k in range(5):
        w.exchange(k)
    # the bound is the age of the command the report echoes: one period more than its own
    held = w.agent.seal(report(5), 0)
    w.base.advance(0.2)
    assert w.coord.accept(held) is not None  # 220 ms: within the 250 ms window
    w.exchange(6)
    held = w.agent.seal(report(7), 0)  # an attacker holds this report back...
    w.base.advance(0.24)  # ...so that the command it echoes is 260 ms old
    exc = refused(w.coord, held, DropReason.STALE)
    assert exc.sender_id == 1 and "ms" in str(exc)
    # the link goes on: the coordinator echoes the stale report's counter, so its command
    # proves itself to the robot, and the robot's next report proves itself again
    assert w.exchange(8) == (False, True)
    assert w.exchange(9) == (True, True)


def test_link_recovers_one_round_trip_after_an_outage_both_ways() -> None:
    w = World(0.0, 3600.0)
    for k in range(5):
        w.exchange(k)
    w.base.advance(1.0)  # nothing gets through for a second
    assert w.exchange(5) == (False, True)
    assert all(w.exchange(k) == (True, True) for k in range(6, 20))
    assert w.coord.stats.stale == 1 and w.coord.stats.sessions == 1


def test_echo_of_a_counter_never_sent_is_future() -> None:
    w = World()
    w.exchange(0)
    w.exchange(1)
    st = w.agent.echo(0)
    h = Header(MsgType.REPORT, 1, 1, 0, w.agent.session_id, 99, w.coord.session_id, st[1] + 50)
    secret = GROUP["robot_a"].coordinator.keys[0]
    refused(w.coord, seal(report(), secret, h), DropReason.FUTURE)


# --- restarts ------------------------------------------------------------------------------------
def test_restarted_agent_is_accepted_at_once_and_its_old_session_never() -> None:
    w = World(0.0, -600.0)
    captured = []
    for k in range(10):
        captured.append(w.agent.seal(report(k), 0))
        assert w.coord.accept(captured[-1]) is not None or k == 0
        w.agent.accept(w.coord.seal(command(k), 1))
        w.base.advance(PERIOD)
    old_session = w.agent.session_id
    w.agent = w.new_agent()  # kill + restart: a new session, counter from 1
    assert w.agent.session_id != old_session
    # its first report cannot prove its age, nor can the coordinator's answer (it echoes the
    # old session); the second report echoes that answer: accepted, and so is the reply
    assert w.exchange(10) == (False, False)
    assert w.exchange(11) == (True, True)
    assert w.coord.peer_session(1) == w.agent.session_id and w.coord.stats.sessions == 2
    # every packet of the old session is refused, at once and later
    refused(w.coord, captured[-1], DropReason.OLD_SESSION)
    w.base.advance(1.0)
    for data in captured[1:]:
        with pytest.raises(PacketError) as info:
            w.coord.open(data)
        assert info.value.reason in (DropReason.STALE, DropReason.OLD_SESSION)
    assert w.coord.peer_session(1) == w.agent.session_id


def test_restarted_coordinator_is_accepted_at_once_and_its_old_session_never() -> None:
    w = World(3600.0, 0.0)
    captured = []
    for k in range(10):
        w.coord.accept(w.agent.seal(report(k), 0))
        captured.append(w.coord.seal(command(k), 1))
        assert w.agent.accept(captured[-1]) is not None
        w.base.advance(PERIOD)
    w.coord = Session(GROUP["coordinator"], w.coord_clock)  # restart
    assert w.exchange(10) == (False, True)  # the new coordinator proves itself at once
    assert w.exchange(11) == (True, True)
    assert w.agent.stats.sessions == 2
    refused(w.agent, captured[-1], DropReason.OLD_SESSION)
    w.base.advance(1.0)
    refused(w.agent, captured[-2], DropReason.STALE)


def test_both_restart_together() -> None:
    w = World(100.0, -100.0)
    for k in range(3):
        w.exchange(k)
    w.coord = Session(GROUP["coordinator"], w.coord_clock)
    w.agent = w.new_agent()
    results = [w.exchange(k) for k in range(3, 8)]
    assert results[0] == (False, True) and results[1:] == [(True, True)] * 4


# --- replay, order, roles ------------------------------------------------------------------------
def test_replayed_and_reordered_within_a_session() -> None:
    w = World()
    w.exchange(0)
    w.exchange(1)
    p1, p2, p3 = (w.agent.seal(report(i), 0) for i in range(3))
    assert w.coord.accept(p1) is not None
    exc = refused(w.coord, p1, DropReason.REPLAYED)
    assert exc.sender_id == 1
    assert w.coord.accept(p3) is not None
    refused(w.coord, p2, DropReason.REORDERED)
    refused(w.coord, p3, DropReason.REPLAYED)


def test_misdirected_and_forbidden_kinds_are_refused() -> None:
    w = World()
    w.exchange(0)
    w.exchange(1)
    # an agent may not command; the coordinator may not report
    with pytest.raises(WireError, match="does not send COMMAND"):
        w.agent.seal(command(), 0)
    with pytest.raises(WireError, match="does not send REPORT"):
        w.coord.seal(report(), 1)
    secret = GROUP["robot_a"].coordinator.keys[0]
    echo = w.agent.echo(0)
    h = Header(MsgType.COMMAND, 1, 1, 0, w.agent.session_id, 500, *echo)
    refused(w.coord, seal(command(), secret, h), DropReason.FORBIDDEN)
    h = Header(MsgType.REPORT, 1, 1, 2, w.agent.session_id, 501, *echo)
    refused(w.coord, seal(report(), secret, h), DropReason.MISDIRECTED)
    assert w.coord.accept(w.agent.seal(Register("a", 50.0), 0)) is not None
    assert w.agent.accept(w.coord.seal(Heartbeat(1, 0.0, 0), 1)) is not None


def test_bad_arguments() -> None:
    clock = VirtualClock()
    with pytest.raises(WireError, match="freshness"):
        Session(GROUP["robot_a"], clock, freshness_s=0)
    with pytest.raises(WireError, match="non-zero"):
        Session(GROUP["robot_a"], clock, session_id=0)
    with pytest.raises(WireError, match="no key for peer 2"):
        Session(GROUP["robot_a"], clock).seal(report(), 2)


def test_sessions_of_a_peer_are_recorded_and_replays_of_a_replaced_one_counted() -> None:
    w = World()
    captured = []
    for k in range(5):
        captured.append(w.agent.seal(report(k), 0))
        w.coord.accept(captured[-1])
        w.agent.accept(w.coord.seal(command(k), 1))
        w.base.advance(PERIOD)
    first = w.coord.sessions(1)
    assert [r.session for r in first] == [w.agent.session_id]
    assert first[0].accepted_s is not None and first[0].first_counter == 1
    assert w.coord.retired_refusals(1) == {}
    w.agent = w.new_agent()
    t_first = w.base.now()
    w.exchange(5)
    w.exchange(6)
    log = w.coord.sessions(1)
    assert [r.session for r in log][-1] == w.agent.session_id and len(log) == 2
    assert log[1].first_packet_s == pytest.approx(t_first)
    assert log[1].accepted_s == pytest.approx(t_first + PERIOD)  # one round trip
    assert log[1].first_counter == 1 and log[1].accepted_counter == 2
    refused(w.coord, captured[-1], DropReason.OLD_SESSION)
    assert w.coord.retired_refusals(1) == {"old_session": 1}
    assert len(w.coord.sessions(1)) == 2  # a replay adds no session
