"""Actions (named prioritized lists of task levels), smooth action transitions, missions.

An :class:`Action` lists :class:`Level` objects in priority order; a level is a named tuple
of tasks that share one priority. Several actions may share levels (by object). The
:class:`ActionManager` merges all actions into one unified hierarchy (a priority order that
agrees with every action's order, else ConfigError), and gives each level an action
activation a_p(t) in [0, 1] (eq. 3): when the current action changes at time t0, each
level's a_p moves from its value at t0 to 1 (level in the new action) or 0 (not in it)
along the raised cosine ``increasing(t; t0, t0 + transition_time)``. A transition that
interrupts another starts from the current values, so nothing jumps.

:meth:`ActionManager.levels` stacks the tasks into
:class:`youbot_hil.control.model.levels.TaskLevel` views of preallocated buffers (no allocation per
step beyond the TaskLevel objects), skipping levels whose a_p is 0 (an all-zero activation level
changes nothing in iCAT).

A :class:`MissionManager` sequences actions on events or conditions
(e.g. idle -> transport -> stop).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.activation import increasing
from youbot_hil.control.model.levels import N_DOF, FloatArray, TaskLevel
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.base import Task


class Level:
    """One priority level: a name and its tasks (stacked in this order)."""

    def __init__(self, name: str, tasks: Sequence[Task]) -> None:
        if not tasks:
            raise ConfigError(f"level {name!r} has no tasks")
        self.name = name
        self.tasks = tuple(tasks)
        self.dim = sum(t.dim for t in self.tasks)

    def __repr__(self) -> str:
        return f"Level({self.name!r}, {[t.name for t in self.tasks]})"


@dataclass(frozen=True)
class Action:
    """A named, prioritized list of levels (highest priority first)."""

    name: str
    levels: tuple[Level, ...]


def merge_priorities(actions: Sequence[Action]) -> list[Level]:
    """A single priority order of all levels that agrees with every action's order."""
    order: list[Level] = []
    for action in actions:
        last = -1
        for level in action.levels:
            if level in order:
                idx = order.index(level)
                if idx < last:
                    raise ConfigError(
                        f"action {action.name!r} orders level {level.name!r} against "
                        f"another action: {[lv.name for lv in order]}"
                    )
                last = idx
            else:
                last += 1
                order.insert(last, level)
    return order


class LevelStack:
    """Preallocated stacked J, x_dot and A of a list of levels, shared with the tasks.

    At construction every task's ``J``, ``xdot``, ``x``-independent ``a_int`` arrays are
    rebound to views of this stack's buffers (tasks always write in place), so a step
    copies nothing: the tasks update straight into the stacked matrices. A task can
    therefore belong to ONE stack (ConfigError otherwise); the vehicle-arm controller uses
    one stack for both TPIK1 and TPIK2.
    """

    def __init__(self, levels: Sequence[Level]) -> None:
        self.levels = list(levels)
        rows = sum(lv.dim for lv in self.levels)
        self.J = np.zeros((rows, N_DOF))
        self.xdot = np.zeros(rows)
        self.a_int = np.zeros(rows)
        self.A = np.zeros(rows)
        self.slices: list[slice] = []
        self._task_levels: list[TaskLevel] = []
        r = 0
        for lv in self.levels:
            sl = slice(r, r + lv.dim)
            for task in lv.tasks:
                r = self._adopt(task, r)
            self.slices.append(sl)
            self._task_levels.append(_level(lv.name, self.J[sl], self.xdot[sl], self.A[sl]))
        self._row_level = np.repeat(
            np.arange(len(self.levels), dtype=np.int64), [lv.dim for lv in self.levels]
        )
        self._sums = np.zeros(len(self.levels))
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernel (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""
        self._starts = np.array([sl.start for sl in self.slices], dtype=np.intp)
        self._row_starts = np.array([sl.start for sl in self.slices], dtype=np.int64)
        self._row_ends = np.array([sl.stop for sl in self.slices], dtype=np.int64)
        self._ranges: dict[tuple[int, ...], tuple[NDArray[np.int64], NDArray[np.int64]]] = {}

    def _adopt(self, task: Task, r: int) -> int:
        if getattr(task, "_stack", None) is not None:
            raise ConfigError(f"task {task.name!r} already belongs to another level stack")
        e = r + task.dim
        self.J[r:e] = task.J
        self.xdot[r:e] = task.xdot
        self.a_int[r:e] = task.a_int
        task.J, task.xdot, task.a_int = self.J[r:e], self.xdot[r:e], self.a_int[r:e]
        task._stack = self  # type: ignore[attr-defined]
        return e

    @property
    def task_levels(self) -> list[TaskLevel]:
        """The TaskLevel views of every level (index = level index)."""
        return self._task_levels

    def fill(self, model: YoubotModel, a_p: FloatArray) -> list[TaskLevel]:
        """Update the tasks of levels with a_p > 0 and return the TaskLevels of those with
        some activation (a level with all A = 0 changes nothing in the hierarchy: it is
        left out). Raises SolverError on a non-finite Jacobian or reference rate."""
        return [self._task_levels[i] for i in self.fill_indices(model, a_p)]

    def fill_indices(self, model: YoubotModel, a_p: FloatArray) -> list[int]:
        """Like :meth:`fill`, returning the indices of the levels to solve.

        The activations A = a_int * a_p of the whole stack are formed in one pass after the
        task updates (rows of a level with a_p = 0 get A = 0; it is not returned either).
        """
        aps = a_p.tolist()
        if len(aps) != len(self.levels):
            raise SolverError(f"{len(aps)} action activations for {len(self.levels)} levels")
        for lv, ap in zip(self.levels, aps, strict=True):
            if ap > 0.0:
                for task in lv.tasks:
                    task.update(model)
        if self.jit and type(a_p) is np.ndarray and a_p.dtype == np.float64:
            finite = kernels.stack_activations_c(
                self.a_int, a_p, self._row_level, self.A, self._sums, self.J, self.xdot
            )
            sums = self._sums.tolist()
        else:
            np.multiply(self.a_int, a_p[self._row_level], out=self.A)
            sums = np.add.reduceat(self.A, self._starts).tolist()
            finite = math.isfinite(float(self.J.sum()) + float(self.xdot.sum()))
        if not finite:
            self._check_finite()
        # "not <= 0" keeps a level whose activation is NaN (the solver then rejects it)
        return [
            i for i, (ap, s) in enumerate(zip(aps, sums, strict=True)) if ap > 0.0 and not s <= 0.0
        ]

    def row_ranges(self, indices: Sequence[int]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(starts, ends) of the stack rows of the levels ``indices`` (for
        :meth:`youbot_hil.control.solvers.icat.IcatSolver.solve_rows`)."""
        key = tuple(indices)
        ranges = self._ranges.get(key)
        if ranges is None:  # a handful of level sets occur; each is built once
            # writeable, as the arrays jit.warmup compiles for (a read-only array is
            # another numba signature: compiled or loaded in the first control tick)
            ranges = (self._row_starts[list(key)], self._row_ends[list(key)])
            self._ranges[key] = ranges
        return ranges

    def _check_finite(self) -> None:
        """Raise SolverError naming the levels with a non-finite J or x_dot (the fast sum
        test can also trip on a finite overflow: then nothing is raised)."""
        bad = [
            lv.name
            for lv, sl in zip(self.levels, self.slices, strict=True)
            if not (np.isfinite(self.J[sl]).all() and np.isfinite(self.xdot[sl]).all())
        ]
        if bad:
            raise SolverError(f"levels {bad}: non-finite Jacobian or reference rate")


def _level(name: str, j: FloatArray, xdot: FloatArray, a: FloatArray) -> TaskLevel:
    """A TaskLevel over buffer views. Its checks are done once for the whole stack by
    :meth:`LevelStack.fill` (activations lie in [0, 1] by construction)."""
    lv = TaskLevel.__new__(TaskLevel)
    lv.name, lv.J, lv.xdot, lv.A = name, j, xdot, a
    return lv


class ActionManager:
    """The unified hierarchy of all actions, and the action activations a_p(t).

    Args:
        actions: every action the mission may run.
        initial: name of the action active at start (its levels at a_p = 1).
        transition_time: duration of a smooth action change [s].
    """

    def __init__(
        self, actions: Sequence[Action], initial: str, transition_time: float = 1.0
    ) -> None:
        if transition_time <= 0.0 or not np.isfinite(transition_time):
            raise ConfigError(f"transition_time must be > 0 s, got {transition_time}")
        self.actions = {a.name: a for a in actions}
        if initial not in self.actions:
            raise ConfigError(f"unknown action {initial!r}; actions: {list(self.actions)}")
        self.hierarchy = merge_priorities(actions)
        self.transition_time = float(transition_time)
        self.current = initial
        self._t0 = -np.inf
        target = self._targets(initial)
        self._from = target.copy()
        self._to = target

    def _targets(self, name: str) -> FloatArray:
        members = self.actions[name].levels
        return np.array([1.0 if lv in members else 0.0 for lv in self.hierarchy])

    def request(self, name: str, t: float) -> None:
        """Start the smooth change to action ``name`` at time ``t`` [s]."""
        if name not in self.actions:
            raise ConfigError(f"unknown action {name!r}; actions: {list(self.actions)}")
        if name == self.current:
            return
        self._from = self.activations(t)
        self._to = self._targets(name)
        self._t0 = t
        self.current = name

    def activations(self, t: float) -> FloatArray:
        """a_p of every hierarchy level at time ``t`` [s]."""
        if t >= self._t0 + self.transition_time:
            return self._to.copy()
        s = increasing(float(t), self._t0, self._t0 + self.transition_time)
        out: FloatArray = self._from + (self._to - self._from) * s
        return out

    def in_transition(self, t: float) -> bool:
        """True while an action change is still blending."""
        return bool(t < self._t0 + self.transition_time)


@dataclass(frozen=True)
class MissionStep:
    """Run ``action`` until ``event`` is posted or ``done(t_in_step)`` is true (either)."""

    action: str
    event: str | None = None
    done: Callable[[float], bool] | None = None


class MissionManager:
    """Sequences actions: step i runs until its event or condition, then step i + 1.

    The last step runs forever. :meth:`tick` returns the current action name.
    """

    def __init__(self, actions: ActionManager, steps: Sequence[MissionStep]) -> None:
        if not steps:
            raise ConfigError("a mission needs at least one step")
        for st in steps:
            if st.action not in actions.actions:
                raise ConfigError(f"mission step uses unknown action {st.action!r}")
        self.actions = actions
        self.steps = list(steps)
        self.index = 0
        self._events: set[str] = set()
        self._t_step: float | None = None

    def post(self, event: str) -> None:
        """Deliver an event (consumed by the step that waits for it)."""
        self._events.add(event)

    def tick(self, t: float) -> str:
        """Advance the mission at time ``t`` [s]; returns the current action's name."""
        if self._t_step is None:
            self._t_step = t
            self.actions.request(self.steps[0].action, t)
        step = self.steps[self.index]
        if self.index < len(self.steps) - 1 and self._finished(step, t - self._t_step):
            self.index += 1
            self._t_step = t
            self.actions.request(self.steps[self.index].action, t)
        return self.steps[self.index].action

    def _finished(self, step: MissionStep, elapsed: float) -> bool:
        if step.event is not None and step.event in self._events:
            self._events.discard(step.event)
            return True
        return step.done is not None and step.done(elapsed)

    @property
    def finished(self) -> bool:
        """True once the last step is running."""
        return self.index == len(self.steps) - 1
