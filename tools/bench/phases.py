"""Phase timing of one agent's arm tick and base tick, wherever the agent runs.

:func:`instrument` wraps the calls an agent makes in its ticks with ``perf_counter`` (on that
agent's own objects: nothing of the agent's code changes, other agents are untouched):

- arm tick (``fast_tick``): bus read (``arm.read``), TPIK2 (``ctrl.tpik2``), limits (the
  driver shaping the commands through its limits: velocity, acceleration, position
  brake, watchdog ramps; ``Device._compute_commands``), bus write (the output images onto
  the bus, ``transport.send_commands``), the rest (the MoCap poll, watchdogs,
  bookkeeping) = tick - the phases;
- base tick (``slow_tick``): bus read (``base.read``), estimator (odometry and MoCap
  fusion), link (``link.poll`` + ``link.report``), TPIK (``ctrl.tpik1``), limits, bus
  write (as the arm's), the rest.

Telemetry is not a phase of an agent's tick: the agent fills its sample record in the tick
(in the rest), and its host logs it (the lockstep world after each base tick, the process
demo's agent host before the next one, a background thread writing the recording); ``bench
agent`` times that logging on its own (``telemetry``).

Used by ``youbot-hil bench agent`` in lockstep and by ``youbot-hil agent --profile-phases``
(a real-time agent, e.g. on a rehearsal's robot host over EtherCAT). The samples are kept in
lists: a profiled run is a benchmark of seconds to minutes, not a deployment.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from youbot_hil.tools.bench.stats import summarize

ARM_PHASES = ("bus_read", "tpik2", "limits", "bus_write")
BASE_PHASES = ("bus_read", "estimator", "link", "tpik1", "limits", "bus_write")


class Phases:
    """Per-phase wall times [s] of the current tick, appended to lists at tick end."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.current = dict.fromkeys(names, 0.0)
        self.samples: dict[str, list[float]] = {n: [] for n in (*names, "rest", "tick")}
        self._inside = [False]  # a half of this tick is running

    def timed(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` with its wall time added to phase ``name`` of the current tick, when it
        runs inside that tick: a call from the other loop's tick (the arm tick's estimator
        query between the base tick's halves) is that tick's, not this one's."""
        current, inside = self.current, self._inside

        def wrapper(*a: Any, **k: Any) -> Any:
            if not inside[0]:
                return fn(*a, **k)
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                current[name] += time.perf_counter() - t0

        return wrapper

    def tick(self, fn: Callable[..., Any], keep: Callable[[], bool]) -> Callable[..., Any]:
        """``fn`` as one tick: its phases reset before, recorded after while ``keep()`` (a
        :meth:`split_tick` whose second half is empty)."""
        begin, finish = self.split_tick(fn, _nothing, keep)

        def wrapper(*a: Any, **k: Any) -> Any:
            try:
                return begin(*a, **k)
            finally:
                finish()

        return wrapper

    def split_tick(
        self, begin: Callable[..., Any], finish: Callable[..., Any], keep: Callable[[], bool]
    ) -> tuple[Callable[..., Any], Callable[..., Any]]:
        """A tick run in two halves (the agent's base tick on the wall clock: sense and
        report, then after the next arm tick TPIK1 and the command): its phases reset
        before ``begin``, recorded after ``finish``; the tick is the two halves' sum."""
        first = [0.0]
        inside = self._inside

        def begin_wrapper(*a: Any, **k: Any) -> Any:
            for n in self.names:
                self.current[n] = 0.0
            inside[0] = True
            t0 = time.perf_counter()
            try:
                return begin(*a, **k)
            finally:
                first[0] = time.perf_counter() - t0
                inside[0] = False

        def finish_wrapper(*a: Any, **k: Any) -> Any:
            inside[0] = True
            t0 = time.perf_counter()
            try:
                return finish(*a, **k)
            finally:
                inside[0] = False
                if keep():
                    self._record(first[0] + time.perf_counter() - t0)

        return begin_wrapper, finish_wrapper

    def _record(self, total: float) -> None:
        parts = 0.0
        for n in self.names:
            self.samples[n].append(self.current[n])
            parts += self.current[n]
        self.samples["rest"].append(max(total - parts, 0.0))
        self.samples["tick"].append(total)

    def summary(self) -> dict[str, dict[str, float]]:
        """median_us, p99_us, max_us, mean_us and n per phase that has samples."""
        out: dict[str, dict[str, float]] = {}
        for name, values in self.samples.items():
            if values:
                s = summarize([v * 1e6 for v in values])
                out[name] = {f"{k}_us": v for k, v in s.items()} | {"n": len(values)}
        return out


def _nothing() -> None:
    return None


def instrument(agent: Any, keep: Callable[[], bool]) -> tuple[Phases, Phases]:
    """Time ``agent``'s arm and base ticks phase by phase (module docstring); ticks count
    while ``keep()`` is true. Returns the (arm, base) phases."""
    arm, base = Phases(ARM_PHASES), Phases(BASE_PHASES)
    for device, phases in ((agent.arm, arm), (agent.base, base)):
        device.read = phases.timed("bus_read", device.read)
        device._compute_commands = phases.timed("limits", device._compute_commands)
    # one transport may carry both devices (EtherCAT): each tick's wrapper records only
    # inside its own tick, the other passes the call through
    for device, phases in ((agent.arm, arm), (agent.base, base)):
        t = device.transport
        t.send_commands = phases.timed("bus_write", t.send_commands)
    ctrl = agent.ctrl
    # TPIK2 runs in the arm tick, TPIK1 in the base tick: one wrapper each
    ctrl.tpik2 = arm.timed("tpik2", ctrl.tpik2)
    ctrl.tpik1 = base.timed("tpik1", ctrl.tpik1)
    est = agent.estimator
    est.add_odometry = base.timed("estimator", est.add_odometry)
    est.estimate = base.timed("estimator", est.estimate)
    agent.link.poll = base.timed("link", agent.link.poll)
    agent.link.report = base.timed("link", agent.link.report)
    agent.fast_tick = arm.tick(agent.fast_tick, keep)
    agent.slow_tick = base.tick(agent.slow_tick, keep)  # lockstep: one piece
    # on the wall clock (Agent.run) the base tick runs in two halves
    agent._slow_begin, agent._slow_finish = base.split_tick(
        agent._slow_begin, agent._slow_finish, keep
    )
    return arm, base


def summaries(arm: Phases, base: Phases) -> dict[str, Any]:
    """``{"arm_tick": ..., "base_tick": ...}``: :meth:`Phases.summary` of both ticks."""
    return {"arm_tick": arm.summary(), "base_tick": base.summary()}
