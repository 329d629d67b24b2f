"""``youbot-hil bench agent``: what one agent's arm tick and base tick cost, phase by phase.

The seed scenario runs in lockstep (the demo's world: coordinator, agents, simulated youBots,
simulated MoCap); agent ``a`` is measured. Each phase is timed with ``perf_counter`` around
the call the agent makes (the wrappers are put on that agent's objects only, so nothing of
the agent's code changes):

- arm tick (``fast_tick``, the arm rate): bus read (``arm.read``), TPIK2 (``ctrl.tpik2``),
  bus write (``arm.write``, the driver's limits and the frames out), the rest (the MoCap
  poll, watchdogs, bookkeeping) = tick - the phases;
- base tick (``slow_tick``, the base rate): bus read (``base.read``), estimator (odometry
  and MoCap fusion), link (``link.poll`` + ``link.report``), TPIK (``ctrl.tpik1``: the
  non-cooperative and the cooperative solve), bus write (``base.write``), the rest.

Also reported: the simulator's step (``sim.step``: the simulated firmware and its bus end),
which a real robot does not pay, and the real-time settings in force (none in lockstep: the
GC is the interpreter's default). Figures: median / p99 / max [us] over the ticks after the
first ``--skip`` seconds (start-up and compile excluded).
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from youbot_hil.tools.bench.stats import summarize, table, write_json
from youbot_hil.tools.cli import args as cli_args

ARM_PHASES = ("bus_read", "tpik2", "bus_write")
BACKENDS = ("direct", "can-virtual")
"""In-process backends timed (tools.demo.world): the firmware below the CAN framing, and
CAN frames on a python-can virtual bus. EtherCAT against the emulator and CAN across
processes need a network namespace and a second process: not timed here."""
BASE_PHASES = ("bus_read", "estimator", "link", "tpik1", "bus_write")


class _Phases:
    """Per-phase wall times [s] of the current tick, appended to lists at tick end."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.current = dict.fromkeys(names, 0.0)
        self.samples: dict[str, list[float]] = {n: [] for n in (*names, "rest", "tick")}

    def timed(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        current = self.current

        def wrapper(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                current[name] += time.perf_counter() - t0

        return wrapper

    def tick(self, fn: Callable[..., Any], keep: Callable[[], bool]) -> Callable[..., Any]:
        def wrapper(*a: Any, **k: Any) -> Any:
            for n in self.names:
                self.current[n] = 0.0
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                total = time.perf_counter() - t0
                if keep():
                    parts = 0.0
                    for n in self.names:
                        self.samples[n].append(self.current[n])
                        parts += self.current[n]
                    self.samples["rest"].append(max(total - parts, 0.0))
                    self.samples["tick"].append(total)

        return wrapper

    def summary(self) -> dict[str, dict[str, float]]:
        """median_us, p99_us, max_us, mean_us and n per phase that has samples."""
        out: dict[str, dict[str, float]] = {}
        for name, values in self.samples.items():
            if values:
                s = summarize([v * 1e6 for v in values])
                out[name] = {f"{k}_us": v for k, v in s.items()} | {"n": len(values)}
        return out


def run(duration_s: float = 8.0, skip_s: float = 1.0, backend: str = "direct") -> dict[str, Any]:
    """Measure agent ``a`` of the seed scenario over ``duration_s`` simulated seconds, its
    driver reaching the simulated firmware through ``backend`` (tools.demo.world.BACKENDS)."""
    from youbot_hil.tools.demo.lockstep import LockstepDemo
    from youbot_hil.tools.demo.scenario import load_scenario

    demo = LockstepDemo(load_scenario(None), seed=0, backend=backend)
    member = demo.members[0]
    agent, sim = member.agent, member.rig.sim

    def keep() -> bool:
        return demo.clock.now() >= skip_s

    arm, base = _Phases(ARM_PHASES), _Phases(BASE_PHASES)
    agent.arm.read = arm.timed("bus_read", agent.arm.read)  # type: ignore[method-assign]
    agent.arm.write = arm.timed("bus_write", agent.arm.write)  # type: ignore[method-assign]
    agent.base.read = base.timed("bus_read", agent.base.read)  # type: ignore[method-assign]
    agent.base.write = base.timed("bus_write", agent.base.write)  # type: ignore[method-assign]
    ctrl = agent.ctrl
    # TPIK2 runs in the arm tick, TPIK1 in the base tick: one wrapper each
    ctrl.tpik2 = arm.timed("tpik2", ctrl.tpik2)  # type: ignore[method-assign]
    ctrl.tpik1 = base.timed("tpik1", ctrl.tpik1)  # type: ignore[method-assign]
    est = agent.estimator
    est.add_odometry = base.timed("estimator", est.add_odometry)  # type: ignore[method-assign]
    est.estimate = base.timed("estimator", est.estimate)  # type: ignore[method-assign]
    agent.link.poll = base.timed("link", agent.link.poll)  # type: ignore[method-assign]
    agent.link.report = base.timed("link", agent.link.report)  # type: ignore[method-assign]
    agent.fast_tick = arm.tick(agent.fast_tick, keep)  # type: ignore[method-assign]
    agent.slow_tick = base.tick(agent.slow_tick, keep)  # type: ignore[method-assign]
    sim_step = _Phases(())
    sim.step = sim_step.tick(sim.step, keep)  # type: ignore[method-assign]
    wall0 = time.perf_counter()
    try:
        demo.start()
        demo.run(duration_s)
    finally:
        demo.close()
    return {
        "scenario": demo.scenario.name,
        "agent": member.name,
        "backend": member.rig.backend,
        "duration_s": duration_s,
        "skipped_s": skip_s,
        "wall_s": time.perf_counter() - wall0,
        "arm_rate_hz": demo.scenario.arm_rate_hz,
        "base_rate_hz": demo.scenario.base_rate_hz,
        "arm_tick": arm.summary(),
        "base_tick": base.summary(),
        "simulator_step": sim_step.summary().get("tick", {}),
        "realtime": {
            "mode": "lockstep (virtual clock)",
            "gc_enabled": gc.isenabled(),
            "gc_thresholds": list(gc.get_threshold()),
        },
    }


def _rows(summary: dict[str, dict[str, float]], names: tuple[str, ...]) -> list[list[Any]]:
    rows = []
    for name in (*names, "rest", "tick"):
        if name in summary:
            s = summary[name]
            rows.append([name, f"{s['median_us']:.1f}", f"{s['p99_us']:.1f}", f"{s['max_us']:.0f}"])
    return rows


def _print(res: dict[str, Any]) -> None:
    print(f"agent bench: agent {res['agent']} of {res['scenario']}, backend {res['backend']}, "
          f"{res['duration_s']:g} s simulated ({res['skipped_s']:g} s skipped), "
          f"{res['wall_s']:.1f} s wall")  # fmt: skip
    heads = ["phase", "median [us]", "p99 [us]", "max [us]"]
    print(f"arm tick ({res['arm_rate_hz']:g} Hz):")
    print(table(heads, _rows(res["arm_tick"], ARM_PHASES)))
    print(f"base tick ({res['base_rate_hz']:g} Hz):")
    print(table(heads, _rows(res["base_tick"], BASE_PHASES)))
    s = res["simulator_step"]
    if s:
        print(f"simulator step (not paid on a robot): {s['median_us']:.1f} us median, "
              f"{s['p99_us']:.1f} us p99")  # fmt: skip
    print(f"real-time settings: {res['realtime']['mode']}, GC enabled "
          f"{res['realtime']['gc_enabled']}")  # fmt: skip


def _main(args: argparse.Namespace) -> int:
    runs = {}
    for backend in BACKENDS if args.backend == "all" else (args.backend,):
        print(f"agent bench: the seed scenario in lockstep, backend {backend} ...",
              file=sys.stderr)  # fmt: skip
        runs[backend] = run(args.duration, args.skip, backend)
        _print(runs[backend])
    if len(runs) > 1:
        pairs = [(b, r["arm_tick"]["tick"]["median_us"], r["base_tick"]["tick"]["median_us"])
                 for b, r in runs.items()]  # fmt: skip
        print(
            "side by side, median arm tick / base tick [us]: "
            + ", ".join(f"{b} {arm:.0f} / {base:.0f}" for b, arm, base in pairs)
        )
    res = {"backends": runs}
    if args.json is not None:
        write_json(Path(args.json), res)
        print(f"wrote {args.json}")
    return 0


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil bench agent``."""
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--duration", type=cli_args.real(1.0, 600.0, unit="s"), default=8.0,
                   help="simulated time to run [s] (default 8)")  # fmt: skip
    p.add_argument("--skip", type=cli_args.real(0.0, 60.0, unit="s"), default=1.0,
                   help="simulated start-up left out of the figures [s] (default 1)")  # fmt: skip
    p.add_argument("--backend", choices=("all", *BACKENDS), default="all",
                   help="how the driver reaches the firmware (default: each one)")  # fmt: skip
    p.set_defaults(func=_main)
