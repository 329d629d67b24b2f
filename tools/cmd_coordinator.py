"""``youbot-hil coordinator --config FILE``: the group's coordinator over signed UDP.

Binds the configured address (127.0.0.1 by default), prints ``listening on HOST:PORT``, then
ticks at the base rate until the mission ends (goal or coordinated stop), ``max_ticks``
passes, or it is interrupted (Ctrl-C: a stop is sent to every agent before exit). Exit code
0 when the goal was reached or the run was cut by max_ticks/interrupt without a fault, 1
after a fault stop (the records are printed). ``--summary PATH`` writes a JSON summary at
exit (outcome, stop records, counters, and per tick: time [s, monotonic], action, weights,
goal distance [m]), which ``youbot-hil demo --processes`` merges into its results.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from control.coordinator import Coordinator, FaultRecord, TickRecord
from control.coordinator_config import load_coordinator_config
from control.keys import load_keys
from control.udp import UdpTransport
from youbot_common.clock import WallClock


def register(sub: Any) -> None:
    """Add the ``coordinator`` subcommand."""
    p = sub.add_parser("coordinator", help="run the group coordinator (signed UDP)")
    p.add_argument("--config", type=Path, required=True, help="coordinator TOML file")
    p.add_argument("--summary", type=Path, default=None, help="write a JSON summary here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load config and keys, bind, tick until done; print the stop records."""
    setup = load_coordinator_config(args.config)
    keys = load_keys(setup.key_file)
    key = keys.signing_key(setup.config.key_id)
    transport = UdpTransport(setup.listen)
    host, port = transport.address
    print(f"listening on {host}:{port}", flush=True)
    interrupted: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        interrupted.append(signum)

    previous = signal.signal(signal.SIGTERM, on_signal)
    coordinator = Coordinator(setup.config, key, transport, WallClock(), keys=keys)
    ticks: list[dict[str, Any]] = []

    def record(r: TickRecord) -> None:
        if args.summary is not None:
            ticks.append(_tick_row(r))

    try:
        coordinator.run(setup.max_ticks, should_stop=lambda: bool(interrupted), after_tick=record)
    except KeyboardInterrupt:
        coordinator.stop("interrupted")
        coordinator.run(coordinator.config.stop_repeats)
    finally:
        signal.signal(signal.SIGTERM, previous)
        transport.close()
        if args.summary is not None:
            _write_summary(args.summary, coordinator, ticks)
    return _report(coordinator)


def _tick_row(r: TickRecord) -> dict[str, Any]:
    return {
        "t": r.time_s,
        "action": r.action.name,
        "weights": {str(k): float(v) for k, v in r.weights.items()},
        "distance_m": r.goal_distance_m,
    }


def _fault_dict(f: FaultRecord) -> dict[str, Any]:
    return {
        "time_s": f.time_s,
        "tick": f.tick,
        "agent_id": f.agent_id,
        "code": f.code.name,
        "reason": f.reason,
    }


def _write_summary(path: Path, coordinator: Coordinator, ticks: list[dict[str, Any]]) -> None:
    cause = coordinator.stop_cause
    doc = {
        "finished": coordinator.finished,
        "action": coordinator.action.name,
        "tick": coordinator.tick,
        "stop_cause": _fault_dict(cause) if cause is not None else None,
        "faults": [_fault_dict(f) for f in coordinator.faults],
        "stats": coordinator.stats.as_dict(),
        "unexpected": coordinator.unexpected,
        "ticks": ticks,
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc), encoding="utf-8")
    tmp.replace(path)


def _report(coordinator: Coordinator) -> int:
    cause = coordinator.stop_cause
    print(f"ticks {coordinator.tick}, action {coordinator.action.name}", flush=True)
    if cause is not None:
        who = f"agent {cause.agent_id}" if cause.agent_id is not None else "group"
        print(f"stopped at t={cause.time_s:.3f} s ({who}): {cause.code.name}: {cause.reason}")
    for record in coordinator.faults:
        print(
            f"fault t={record.time_s:.3f} agent={record.agent_id} {record.code.name}: "
            f"{record.reason}",
            file=sys.stderr,
        )
    drops = {k: v for k, v in coordinator.stats.as_dict().items() if v and k != "accepted"}
    print(f"packets accepted {coordinator.stats.accepted}, dropped {drops or 0}", flush=True)
    return 1 if coordinator.faults and not coordinator.finished else 0
