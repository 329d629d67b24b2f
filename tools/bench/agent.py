"""``youbot-hil bench agent``: what one agent's arm tick and base tick cost, phase by phase.

The seed scenario runs in lockstep (the demo's world: coordinator, agents, simulated youBots,
simulated MoCap); agent ``a`` is measured. Each phase is timed with ``perf_counter`` around
the call the agent makes (the wrappers are put on that agent's objects only, so nothing of
the agent's code changes):

- arm tick (``fast_tick``, the arm rate): bus read (``arm.read``), TPIK2 (``ctrl.tpik2``),
  limits (the driver shaping the commands through its limits), bus write (the output
  images onto the bus), the rest (the MoCap poll, watchdogs, bookkeeping) = tick - the
  phases;
- base tick (``slow_tick``, the base rate): bus read (``base.read``), estimator (odometry
  and MoCap fusion), link (``link.poll`` + ``link.report``), TPIK (``ctrl.tpik1``: the
  non-cooperative and the cooperative solve), limits, bus write, the rest.

Also reported: the telemetry (in lockstep the world logs both robots, the coordinator and
the object once per base tick into a Rerun recording, as ``youbot-hil demo`` does; its
writer thread writes the file after the run, so that it takes no interpreter time from the
ticks; the agent's own tick logs nothing, tools.bench.phases),
the simulator's step (``sim.step``: the simulated firmware and its bus end), which a real
robot does not pay, and the real-time settings in force (none in lockstep: the GC is the
interpreter's default). Figures: median / p99 / max [us] over the ticks after the
first ``--skip`` seconds (start-up and compile excluded).
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import BusError, ConfigError
from youbot_hil.tools.bench.phases import ARM_PHASES, BASE_PHASES, Phases, instrument
from youbot_hil.tools.bench.stats import table, write_json
from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.rehearse.netns import NotPermittedError

LOCKSTEP_BACKENDS = ("direct", "can-virtual")
"""In-process backends timed in lockstep (tools.demo.world): the firmware below the CAN
framing, and CAN frames on a python-can virtual bus."""
REHEARSED_BACKENDS = {"can-udp": "can", "ethercat": "ethercat"}
"""Backends timed in a rehearsal (``youbot-hil rehearse --robot-bus BUS``): every host in
its own network namespace, on the wall clock, each robot's own agent command with the robot
config's real-time settings and ``--profile-phases``; the ticks of robot ``a`` while it is
ACTIVE are timed. ``can-udp``: CAN across processes, the agent's CAN transport against the
robot's simulated controllers in their own process, over udp_multicast routed to the robot
host's loopback. ``ethercat``: the agent on real pysoem against the robot's emulated
EtherCAT chain in another process. Need root (namespaces; ethercat also pysoem): skipped
with the reason otherwise."""
BACKENDS = (*LOCKSTEP_BACKENDS, *REHEARSED_BACKENDS)


RECORDS_PER_BASE_TICK = 40
"""Room in the bench's telemetry queue per base tick (the seed scenario logs about 18)."""


def run(duration_s: float = 8.0, skip_s: float = 1.0, backend: str = "direct") -> dict[str, Any]:
    """Measure agent ``a`` of the seed scenario over ``duration_s`` simulated seconds, its
    driver reaching the simulated firmware through ``backend`` (tools.demo.world.BACKENDS)."""
    from youbot_hil.tools.demo.lockstep import LockstepDemo
    from youbot_hil.tools.demo.scenario import load_scenario
    from youbot_hil.tools.telemetry import Telemetry, TelemetryOutputs

    scenario = load_scenario(None)
    with tempfile.TemporaryDirectory(prefix="youbot-bench-") as folder:
        # the writer thread sleeps until close() (records do not wake it): it writes the
        # recording after the run, so the ticks' figures are the agent's alone, as on a
        # robot, whose agent logs no recording; room for every record of the run
        records = int(RECORDS_PER_BASE_TICK * scenario.base_rate_hz * (duration_s + 1.0))
        tel = Telemetry("youbot-hil-bench", TelemetryOutputs(save=Path(folder) / "bench.rrd"),
                        agents=[r.name for r in scenario.robots],
                        queue_size=max(65536, records), poll_interval=duration_s + 3600.0,
                        close_timeout=120.0)  # fmt: skip
        demo = LockstepDemo(scenario, seed=0, backend=backend, telemetry=tel)
        member = demo.members[0]
        agent, sim = member.agent, member.rig.sim

        def keep() -> bool:
            return demo.clock.now() >= skip_s

        arm, base = instrument(agent, keep)
        sim_step, logging = Phases(()), Phases(())
        sim.step = sim_step.tick(sim.step, keep)  # type: ignore[method-assign]
        demo._telemetry = logging.tick(demo._telemetry, keep)  # type: ignore[method-assign]
        wall0 = time.perf_counter()
        try:
            demo.start()
            demo.run(duration_s)
        finally:
            demo.close()
            tel.close()
        wall = time.perf_counter() - wall0
    return {
        "scenario": demo.scenario.name,
        "agent": member.name,
        "backend": member.rig.backend,
        "duration_s": duration_s,
        "skipped_s": skip_s,
        "wall_s": wall,
        "arm_rate_hz": demo.scenario.arm_rate_hz,
        "base_rate_hz": demo.scenario.base_rate_hz,
        "arm_tick": arm.summary(),
        "base_tick": base.summary(),
        "simulator_step": sim_step.summary().get("tick", {}),
        "telemetry": logging.summary().get("tick", {})
        | {"logged": tel.stats.logged, "dropped": tel.stats.dropped},
        "realtime": {
            "mode": "lockstep (virtual clock)",
            "gc_enabled": gc.isenabled(),
            "gc_thresholds": list(gc.get_threshold()),
        },
    }


def run_rehearsed(duration_s: float = 8.0, backend: str = "ethercat") -> dict[str, Any]:
    """Robot ``a``'s ticks, phase by phase, in a rehearsal of the seed scenario with the
    robot bus of ``backend`` (:data:`REHEARSED_BACKENDS`) lasting ``duration_s`` [s] of wall
    time after the start-up. Raises NotPermittedError (namespaces) or ConfigError (ethercat
    without pysoem)."""
    from youbot_hil.common.optional import require
    from youbot_hil.tools.demo.scenario import load_scenario
    from youbot_hil.tools.rehearse.run import run_rehearsal

    bus = REHEARSED_BACKENDS[backend]
    if bus == "ethercat":
        require("pysoem", "ethercat")
    scenario = load_scenario(None)
    args = argparse.Namespace(clock_skew=0.0, seed=0, quiet=True, duration=duration_s,
                              robot_bus=bus, profile_phases=True)  # fmt: skip
    wall0 = time.perf_counter()
    results = run_rehearsal(scenario, args)
    phases = (results.get("phases") or {}).get("a") or {}
    if not phases.get("arm_tick"):
        raise BusError("the rehearsal's robot a never became ACTIVE: no tick was timed")
    rt = (results.get("realtime") or {}).get("a")
    return {
        "scenario": scenario.name,
        "agent": "a",
        "backend": backend,
        "duration_s": duration_s,
        "skipped_s": 0.0,
        "wall_s": time.perf_counter() - wall0,
        "arm_rate_hz": scenario.arm_rate_hz,
        "base_rate_hz": scenario.base_rate_hz,
        "arm_tick": phases["arm_tick"],
        "base_tick": phases["base_tick"],
        "simulator_step": {},
        "realtime": {
            "mode": f"wall clock (rehearsal, robot host a, robot bus {bus})",
            "settings": rt,
        },
        "deadline_misses": results.get("timing", {}).get("a_arm"),
        "faults": [
            f"{f.get('source')}: {f.get('code')}: {f.get('reason')}"
            for f in results.get("faults") or []
        ],
        "end": (results.get("run") or {}).get("end"),
    }


def _rows(summary: dict[str, dict[str, float]], names: tuple[str, ...]) -> list[list[Any]]:
    rows = []
    for name in (*names, "rest", "tick"):
        if name in summary:
            s = summary[name]
            rows.append([name, f"{s['median_us']:.1f}", f"{s['p99_us']:.1f}", f"{s['max_us']:.0f}"])
    return rows


def _print(res: dict[str, Any]) -> None:
    span = (f"{res['duration_s']:g} s wall clock (ACTIVE ticks only)"
            if res["backend"] in REHEARSED_BACKENDS else
            f"{res['duration_s']:g} s simulated ({res['skipped_s']:g} s skipped)")  # fmt: skip
    print(f"agent bench: agent {res['agent']} of {res['scenario']}, backend {res['backend']}, "
          f"{span}, {res['wall_s']:.1f} s wall")  # fmt: skip
    heads = ["phase", "median [us]", "p99 [us]", "max [us]"]
    print(f"arm tick ({res['arm_rate_hz']:g} Hz):")
    print(table(heads, _rows(res["arm_tick"], ARM_PHASES)))
    print(f"base tick ({res['base_rate_hz']:g} Hz):")
    print(table(heads, _rows(res["base_tick"], BASE_PHASES)))
    logged = res.get("telemetry") or {}
    if "median_us" in logged:
        print(f"telemetry (the world's, per base tick, into a Rerun recording; not in the "
              f"agent's tick): {logged['median_us']:.1f} us median, {logged['p99_us']:.1f} us "
              f"p99; {logged['logged']} records logged, {logged['dropped']} dropped")  # fmt: skip
    elif res["backend"] in REHEARSED_BACKENDS:
        print("telemetry: none on the robot host (the agent logs no recording; its status "
              "datagram to the body is in the base tick's rest)")  # fmt: skip
    s = res["simulator_step"]
    if s:
        print(f"simulator step (not paid on a robot): {s['median_us']:.1f} us median, "
              f"{s['p99_us']:.1f} us p99")  # fmt: skip
    late = res.get("deadline_misses")
    if late:
        print(f"deadline misses of the arm loop: {late['misses']} of {late['ticks']} ticks "
              f"({100.0 * late['miss_ratio']:.2f} %), at most {late['max_consecutive_misses']} "
              "in a row")  # fmt: skip
    if "faults" in res:
        print(f"rehearsal: ended by {res.get('end')}; faults: "
              + ("; ".join(res["faults"]) if res["faults"] else "none"))  # fmt: skip
    rt = res["realtime"]
    if "settings" in rt:
        got = rt["settings"] or {}
        applied = "; ".join(got.get("applied") or []) or "none"
        refused = "; ".join(got.get("refused") or [])
        print(f"real-time settings: {rt['mode']}: {applied}"
              + (f" (NOT applied: {refused})" if refused else ""))  # fmt: skip
    else:
        print(f"real-time settings: {rt['mode']}, GC enabled {rt['gc_enabled']}")


def _main(args: argparse.Namespace) -> int:
    from youbot_hil.tools.demo.processes.run import ProcessDemoError

    runs = {}
    skipped = {}
    failed = {}
    for backend in BACKENDS if args.backend == "all" else (args.backend,):
        if backend in REHEARSED_BACKENDS:
            how = "over EtherCAT (pysoem)" if backend == "ethercat" else "over CAN (udp_multicast)"
            print(f"agent bench: the seed scenario rehearsed {how} in namespaces (about 40 s) "
                  "...", file=sys.stderr)  # fmt: skip
            try:
                runs[backend] = run_rehearsed(args.duration, backend)
            except (NotPermittedError, ConfigError) as exc:
                if args.backend == backend:
                    raise
                skipped[backend] = str(exc)
                print(f"agent bench: backend {backend} skipped: {exc}")
                continue
            except (ProcessDemoError, BusError) as exc:  # a host failed, or no ACTIVE tick
                if args.backend == backend:
                    raise
                failed[backend] = str(exc)
                print(f"agent bench: backend {backend} FAILED: {exc}")
                continue
        else:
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
    res: dict[str, Any] = {"backends": runs, "skipped": skipped, "failed": failed}
    if args.json is not None:
        write_json(Path(args.json), res)
        print(f"wrote {args.json}")
    return 1 if failed else 0


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil bench agent``."""
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--duration", type=cli_args.real(1.0, 600.0, unit="s"), default=8.0,
                   help="simulated time to run [s] (default 8; ethercat: wall-clock time "
                        "after the rehearsal's start-up)")  # fmt: skip
    p.add_argument("--skip", type=cli_args.real(0.0, 60.0, unit="s"), default=1.0,
                   help="simulated start-up left out of the figures [s] (default 1)")  # fmt: skip
    p.add_argument("--backend", choices=("all", *BACKENDS), default="all",
                   help="how the driver reaches the firmware (default: each one)")  # fmt: skip
    p.set_defaults(func=_main)
