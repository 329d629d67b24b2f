"""Actions, the unified hierarchy, smooth a_p transitions, level stacks and missions."""

from __future__ import annotations

import numpy as np
import pytest

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers.icat import IcatSolver
from youbot_hil.control.tasks import DampingTask, JointLimitsTask, Task, VehicleVelocityTask
from youbot_hil.control.tasks.actions import (
    Action,
    ActionManager,
    Level,
    LevelStack,
    MissionManager,
    MissionStep,
    merge_priorities,
)
from youbot_hil.control.tasks.stack import default_stack


def levels(*names: str) -> list[Level]:
    return [Level(n, [DampingTask(n)]) for n in names]


def test_merge_keeps_every_action_order() -> None:
    a, b, c, d = levels("a", "b", "c", "d")
    order = merge_priorities([Action("x", (a, c, d)), Action("y", (a, b, c))])
    names = [lv.name for lv in order]
    assert names.index("a") < names.index("b") < names.index("c") < names.index("d")
    with pytest.raises(ConfigError):
        merge_priorities([Action("x", (a, c)), Action("y", (c, a))])


def test_transition_is_smooth_and_complete() -> None:
    a, b, c = levels("a", "b", "c")
    mgr = ActionManager([Action("one", (a, c)), Action("two", (b, c))], "one", 2.0)
    names = [lv.name for lv in mgr.hierarchy]
    np.testing.assert_array_equal(mgr.activations(0.0), [1.0 if n != "b" else 0.0 for n in names])
    mgr.request("two", 1.0)
    ts = np.linspace(0.0, 4.0, 4001)
    ap = np.array([mgr.activations(t) for t in ts])
    ia, ib, ic = names.index("a"), names.index("b"), names.index("c")
    assert np.all(ap[:, ic] == 1.0)  # shared level never blinks
    step = np.abs(np.diff(ap, axis=0)).max()
    assert step <= np.pi / (2 * 2.0) * 1e-3 * (1 + 1e-6)  # bounded slope: no jump
    assert ap[-1, ia] == 0.0 and ap[-1, ib] == 1.0
    assert mgr.in_transition(2.0) and not mgr.in_transition(3.5)


def test_interrupted_transition_starts_where_it_is() -> None:
    a, b = levels("a", "b")
    mgr = ActionManager([Action("one", (a,)), Action("two", (b,))], "one", 1.0)
    mgr.request("two", 0.0)
    mid = mgr.activations(0.5)
    mgr.request("one", 0.5)
    np.testing.assert_allclose(mgr.activations(0.5), mid)
    names = [lv.name for lv in mgr.hierarchy]
    np.testing.assert_allclose(mgr.activations(2.0), [n == "a" for n in names])
    with pytest.raises(ConfigError):
        mgr.request("nope", 1.0)
    with pytest.raises(ConfigError):
        ActionManager([Action("one", (a,))], "one", 0.0)


def test_level_stack_skips_inactive_and_shares_buffers() -> None:
    m = YoubotModel()
    m.update(m.neutral())
    limits = JointLimitsTask(m.arm_lower, m.arm_upper)  # inactive at the ready pose
    veh = VehicleVelocityTask()
    damp = DampingTask()
    stack = LevelStack([Level("lim", [limits]), Level("veh", [veh]), Level("damp", [damp])])
    veh.set_measured(np.array([0.1, 0.2, 0.3]))
    out = stack.fill(m, np.array([1.0, 0.0, 0.5]))
    assert [lv.name for lv in out] == ["damp"]  # a_p = 0 and all-zero A are left out
    np.testing.assert_allclose(out[0].A, 0.5)
    assert np.shares_memory(veh.xdot, stack.xdot)
    out = stack.fill(m, np.array([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(out[0].xdot, [0.1, 0.2, 0.3])
    with pytest.raises(ConfigError):
        LevelStack([Level("again", [veh])])


class NanTask(Task):
    def update(self, model: YoubotModel) -> None:
        self.J[0, 0] = np.nan


def test_non_finite_task_is_refused() -> None:
    m = YoubotModel()
    stack = LevelStack([Level("bad", [NanTask("nan", 1)])])
    with pytest.raises(SolverError, match="bad"):
        stack.fill(m, np.array([1.0]))


def test_solver_output_is_continuous_through_an_action_change() -> None:
    m = YoubotModel()
    m.update(m.neutral())
    target = m.tool_placement()
    target.translation += np.array([0.3, 0.2, 0.0])
    st = default_stack(m, target, initial="idle", transition_time=1.0)
    stack = LevelStack(st.manager.hierarchy)
    solver = IcatSolver()
    st.manager.request("reach", 0.0)
    prev = None
    jumps = []
    for t in np.linspace(-0.1, 1.2, 1301):
        y = solver.solve(stack.fill(m, st.manager.activations(t))).ydot
        if prev is not None:
            jumps.append(np.abs(y - prev).max())
        prev = y
    final = prev
    assert final is not None and np.linalg.norm(final) > 0.05  # reach moves the robot
    assert max(jumps) < 0.01 * max(np.linalg.norm(final), 1.0)  # 1 ms steps, no jump


def test_mission_sequences_on_events_and_conditions() -> None:
    m = YoubotModel()
    st = default_stack(m, initial="idle")
    mission = MissionManager(
        st.manager,
        [
            MissionStep("idle", event="go"),
            MissionStep("reach", done=lambda elapsed: elapsed >= 2.0),
            MissionStep("idle"),
        ],
    )
    assert mission.tick(0.0) == "idle"
    assert mission.tick(5.0) == "idle"
    mission.post("go")
    assert mission.tick(6.0) == "reach"
    assert st.manager.current == "reach"
    assert mission.tick(7.0) == "reach"
    assert mission.tick(8.0) == "idle"
    assert mission.finished
    with pytest.raises(ConfigError):
        MissionManager(st.manager, [MissionStep("fly")])
