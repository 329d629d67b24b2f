"""Loop timing statistics and the agent's deadline budget (DEADLINE fault)."""

from __future__ import annotations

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
