"""Loop timing statistics and the agent's deadline budget (DEADLINE fault)."""

from __future__ import annotations

import itertools

import pytest

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.agent.runtime import AgentFault, AgentState
from youbot_hil.control.agent.timing import LoopTimer
from youbot_hil.tools.demo.lockstep import LockstepDemo
from youbot_hil.tools.demo.scenario import load_scenario


def test_loop_timer_counts_misses_in_a_row() -> None:
    t = LoopTimer("arm", 0.004)
    t.begin(0.0, 0.0)
    assert t.end(0.003) is False  # ended before the next release: on time
    t.begin(0.004, 0.0045)
    assert t.end(0.0095) is True  # ended after 0.008: a miss
    t.skip(3)  # three releases passed without a tick
    assert (t.misses, t.consecutive_misses, t.skipped) == (4, 4, 3)
    t.begin(0.024, 0.024)
    assert t.end(0.025) is False
    assert t.consecutive_misses == 0
    assert t.max_consecutive_misses == 4
    stats = t.stats()
    assert stats.ticks == 3
    assert stats.miss_ratio == pytest.approx(4 / 6)


def test_loop_timer_refuses_a_bad_period() -> None:
    with pytest.raises(ConfigError, match="period"):
        LoopTimer("arm", 0.0)


def test_a_blown_deadline_budget_stops_the_agent_and_says_why() -> None:
    demo = LockstepDemo(load_scenario(), seed=0)
    try:
        demo.start()
        demo.run(1.0)
        agent = demo.members[0].agent
        budget = agent.params.max_consecutive_misses
        agent.fast_timer.skip(budget)  # at the budget: tolerated
        agent._check_budget(demo.clock.now())
        assert agent.state is not AgentState.FAULT
        agent.fast_timer.skip(1)  # one more late tick in a row: DEADLINE
        agent._check_budget(demo.clock.now())
        assert agent.state is AgentState.FAULT
        record = agent.records[-1]
        assert record.code is AgentFault.DEADLINE
        assert f"budget {budget}" in record.reason
    finally:
        demo.close()


def test_a_suspended_tick_does_not_count_what_ran_meanwhile() -> None:
    """The split base tick: its step time is its two parts, not the fast tick between.
    Bounds from the sleeps themselves (they hold on a loaded machine: a late wake-up only
    lengthens what is measured, never the excluded gap)."""
    import time

    t = LoopTimer("base", 0.02)
    start = time.perf_counter()
    t.begin(0.0, 0.0)
    time.sleep(0.01)
    t.suspend()
    gap0 = time.perf_counter()
    time.sleep(0.05)  # another loop's tick: not this tick's time
    gap = time.perf_counter() - gap0
    t.resume()
    time.sleep(0.01)
    t.end(0.0)
    total = time.perf_counter() - start
    assert 0.02 <= t.last_step_s <= total - gap + 1e-6
    assert t.stats().ticks == 1


def test_the_wall_clock_loop_splits_the_base_tick_around_the_next_fast_tick() -> None:
    """Agent.run: the sensing and report half of a base tick after its fast tick, TPIK1 and
    the base command after the next one (one arm period later); lockstep runs it whole."""
    demo = LockstepDemo(load_scenario(), seed=0)
    try:
        demo.start()
        member = demo.members[0]
        agent = member.agent
        calls: list[tuple[float, str]] = []
        slow = agent._slow

        def recording(now: float, part: str = "both") -> None:
            calls.append((round(now, 6), part))
            slow(now, part)

        agent._slow = recording  # type: ignore[method-assign]

        def world(now: float, _slow: bool) -> None:
            member.rig.sim.step(now)
            for data in demo.mocap.step(now):
                agent.take_mocap(data, now)

        t0 = demo.clock.now()
        agent.run(duration_s=0.1, before_tick=world)
        period = 1.0 / agent.params.arm_rate_hz
        ratio = agent.params.ratio
        reports = [t for t, part in calls if part == "report"]
        bases = [t for t, part in calls if part == "base"]
        assert len(reports) >= 4 and "both" not in {p for _, p in calls}
        assert reports[0] == pytest.approx(t0)
        for r, b in zip(reports, bases, strict=False):
            assert b == pytest.approx(r + period)  # the next fast tick's time
        assert [b - a for a, b in itertools.pairwise(reports)] == pytest.approx(
            [ratio * period] * (len(reports) - 1)
        )
        assert agent.slow_timer.stats().ticks == len(bases)
    finally:
        demo.close()


def test_the_wall_clock_loop_asks_other_threads_for_the_lock_promptly() -> None:
    """Agent.run lowers the interpreter's switch interval while it runs (a telemetry
    consumer inside one long call would otherwise hold the loop up to 5 ms) and restores
    the caller's afterwards, also when the loop raises."""
    import sys

    from youbot_hil.common.threads import RT_SWITCH_INTERVAL_S

    demo = LockstepDemo(load_scenario(), seed=0)
    outer = sys.getswitchinterval()  # other tests may have lowered it for good (EtherCAT)
    before = 0.005  # CPython's default
    sys.setswitchinterval(before)
    seen: list[float] = []
    try:
        demo.start()
        member = demo.members[0]
        agent = member.agent

        def world(now: float, _slow: bool) -> None:
            seen.append(sys.getswitchinterval())
            member.rig.sim.step(now)
            for data in demo.mocap.step(now):
                agent.take_mocap(data, now)

        agent.run(duration_s=0.02, before_tick=world)
        assert seen and max(seen) <= RT_SWITCH_INTERVAL_S  # stored in whole microseconds
        assert min(seen) > 0.9 * RT_SWITCH_INTERVAL_S
        assert sys.getswitchinterval() == pytest.approx(before)

        def failing(now: float, slow: bool) -> None:
            raise RuntimeError("host failed")

        with pytest.raises(RuntimeError, match="host failed"):
            agent.run(duration_s=0.02, before_tick=failing)
        assert sys.getswitchinterval() == pytest.approx(before)
    finally:
        sys.setswitchinterval(outer)
        demo.close()
