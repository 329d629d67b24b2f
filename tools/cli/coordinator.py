"""``youbot-hil coordinator --config FILE``: the group's coordinator over signed UDP.

Binds the configured address (127.0.0.1 by default), prints ``listening on HOST:PORT``, then
ticks at the base rate until the mission ends (goal or coordinated stop), ``max_ticks``
passes, or it is interrupted (Ctrl-C: a stop is sent to every agent before exit). Exit code
(tools/cli/status.py): 0 the goal reached, 3 after a fault stop (the records are printed),
130 Ctrl-C, 1 the run ended otherwise (max_ticks, SIGTERM) without reaching the goal.
``--summary PATH`` writes a JSON summary at exit (outcome, stop records, counters, per agent
the sessions it took (first packet and acceptance, time [s, monotonic] and tick) and the
refused packets of replaced sessions, and per tick: time [s, monotonic], action, weights,
goal distance [m]), which ``youbot-hil demo --processes`` merges into its results. With
``linger_after_stop_s`` the coordinator stays up that long after a coordinated stop (until
SIGTERM), sending the stop and answering the agents.

Telemetry (youbot_hil.tools.telemetry options
``--rerun-save/--rerun-spawn/--rerun-connect/--plot``): desired and cooperative object velocity and
the weights at every tick, action changes and fault records as text events, on ``sim_time`` from
the first tick. ``--agent-name ID=NAME`` names the agents in it. The process demo adds
``--recording-id`` (one recording shared with the agents), ``--time-origin-file`` (sim_time counts
from the t0 in that file; nothing is logged before it appears) and ``--telemetry-dump``
(counters and series as JSON at exit).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.common.threads import freeze_heap
from youbot_hil.control.cooperation.coordinator import (
    Coordinator,
    FaultRecord,
    TickRecord,
    check_group_keys,
)
from youbot_hil.control.cooperation.coordinator_config import (
    OBJECT,
    CoordinatorSetup,
    load_coordinator_config,
)
from youbot_hil.control.link.keys import load_node_keys
from youbot_hil.control.link.udp import UdpTransport
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.client_config import ClientConfig
from youbot_hil.tools.cli import status
from youbot_hil.tools.cli.check import run_check
from youbot_hil.tools.demo.processes.telemetry import PartSpec, PartTelemetry
from youbot_hil.tools.telemetry import add_rerun_arguments


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil coordinator``."""
    p.add_argument("--config", type=Path, required=True, help="coordinator TOML file")
    p.add_argument("--summary", type=Path, default=None, help="write a JSON summary here")
    p.add_argument(
        "--check",
        action="store_true",
        help="validate the config and its key file (no socket); list every problem",
    )
    add_rerun_arguments(p)
    p.add_argument(
        "--agent-name", action="append", default=[], metavar="ID=NAME",
        help="name of an agent in the telemetry (repeatable; default: its id)",
    )  # fmt: skip
    p.add_argument("--recording-id", default=None, help="Rerun recording id (shared)")
    p.add_argument("--time-origin-file", type=Path, default=None, help="JSON with t0 [s]")
    p.add_argument("--telemetry-dump", type=Path, default=None, help="counters/series at exit")
    p.set_defaults(func=run)


class CoordinatorTelemetry:
    """The coordinator's part of the recording, from each tick's record (``after_tick``).

    Args:
        part: the sink and time origin; names: agent id -> name; coordinator: its faults.
    """

    def __init__(self, part: PartTelemetry, names: dict[int, str], coordinator: Coordinator):
        self.part, self.names, self.coordinator = part, names, coordinator
        self._action: str | None = None
        self._faults = 0

    def tick(self, r: TickRecord) -> None:
        """Log one tick (never blocks: the sink queues or drops)."""
        t = self.part.time(r.time_s)
        if t is None:
            return
        tel = self.part.tel
        if r.tick > 0:
            tel.desired_velocity(t, r.desired.tolist())
            tel.cooperative_velocity(t, r.cooperative.tolist())
            if r.weights:
                tel.weights(t, {self.names.get(i, str(i)): w for i, w in r.weights.items()})
                ranks = {self.names.get(i, str(i)): v for i, v in r.admissible_ranks.items()}
                tel.projection(t, r.projected, ranks)
        if r.action.name != self._action:
            self._action = r.action.name
            tel.text_event(t, "INFO", f"coordinator: action {r.action.name}")
        for f in self.coordinator.faults[self._faults :]:
            who = self.names.get(f.agent_id, str(f.agent_id)) if f.agent_id is not None else "group"
            ft = self.part.time(f.time_s)
            tel.text_event(t if ft is None else ft, "ERROR",
                           f"coordinator: {f.code.name} ({who}): {f.reason}")  # fmt: skip
        self._faults = len(self.coordinator.faults)


def _names(args: argparse.Namespace, ids: list[int]) -> dict[int, str]:
    names = {i: str(i) for i in ids}
    for item in args.agent_name:
        key, sep, name = str(item).partition("=")
        if not sep or not key.strip().isdigit() or not name.strip():
            raise ConfigError(f"--agent-name {item!r}: expected ID=NAME, e.g. 1=a")
        names[int(key)] = name.strip()
    return names


def _part(args: argparse.Namespace, names: dict[int, str]) -> PartTelemetry | None:
    wanted = (args.rerun_save, args.rerun_connect, args.plot, args.telemetry_dump)
    if all(w is None for w in wanted) and not args.rerun_spawn:
        return None
    spec = PartSpec(
        recording_id=args.recording_id,
        agents=tuple(names[i] for i in sorted(names)),
        save=args.rerun_save,
        connect=args.rerun_connect,
        origin_file=args.time_origin_file,
        dump=args.telemetry_dump,
        series=args.telemetry_dump is not None,
    )
    return PartTelemetry(spec, plot=args.plot, spawn=args.rerun_spawn)


def describe(setup: CoordinatorSetup) -> str:
    """One line: the group, where it listens and its key file (for ``--check``)."""
    keys = load_node_keys(setup.key_file)
    check_group_keys(setup.config, keys)
    agents = ", ".join(
        f"{a.agent_id}" + (f"@{a.address[0]}:{a.address[1]}" if a.address else "")
        for a in setup.config.agents
    )
    host, port = setup.listen
    tracking = ""
    if setup.mocap is not None:
        body = setup.mocap.bodies[0].rigid_body_id
        tracking = f", object rigid body {body} from MoCap {setup.mocap.server_address}"
    return (f"coordinator listening on {host}:{port}, agents {agents}, goal "
            f"{list(setup.config.mission.goal_position)} m{tracking}, key file "
            f"{setup.key_file}")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Load config and keys, bind, tick until done; print the stop records."""
    if args.check:
        return run_check("coordinator", args.config, load_coordinator_config, describe,
                         load_node_keys, "coordinator")  # fmt: skip
    setup = load_coordinator_config(args.config)
    keys = load_node_keys(setup.key_file)
    check_group_keys(setup.config, keys)  # before binding: a wrong file fails here
    names = _names(args, [a.agent_id for a in setup.config.agents])
    part = _part(args, names)
    transport = UdpTransport(setup.listen)
    host, port = transport.address
    print(f"listening on {host}:{port}", flush=True)
    interrupted: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        interrupted.append(signum)

    previous = signal.signal(signal.SIGTERM, on_signal)
    clock = WallClock()
    coordinator = Coordinator(setup.config, keys, transport, clock)
    try:
        tracker = ObjectTracker.open(setup.mocap, clock, coordinator) if setup.mocap else None
    except BaseException:
        transport.close()
        raise
    # one JSON line per tick, streamed to a file next to the summary: a long run (the soak)
    # does not hold every tick in memory
    ticks_path = ticks_file(args.summary) if args.summary is not None else None
    ticks = ticks_path.open("w", encoding="utf-8") if ticks_path is not None else None
    tel = CoordinatorTelemetry(part, names, coordinator) if part is not None else None

    def record(r: TickRecord) -> None:
        if ticks is not None:
            ticks.write(json.dumps(_tick_row(r)) + "\n")
        if tel is not None:
            tel.tick(r)

    ctrl_c = False
    freeze_heap()  # no full collection over the start-up objects during the 50 Hz loop
    try:
        coordinator.run(setup.max_ticks, should_stop=lambda: bool(interrupted), after_tick=record,
                        before_tick=None if tracker is None else tracker.poll)  # fmt: skip
    except KeyboardInterrupt:
        ctrl_c = True
        coordinator.stop("interrupted")
        coordinator.run(coordinator.config.stop_repeats)
    finally:
        signal.signal(signal.SIGTERM, previous)
        transport.close()
        if tracker is not None:
            tracker.close()
        if ticks is not None:
            ticks.close()
        if args.summary is not None:
            _write_summary(args.summary, coordinator, tracker)
        if part is not None:
            part.close()
    code = _report(coordinator)
    return status.INTERRUPTED if ctrl_c else code


def _tick_row(r: TickRecord) -> dict[str, Any]:
    return {
        "t": r.time_s,
        "action": r.action.name,
        "weights": {str(k): float(v) for k, v in r.weights.items()},
        "projected": float(r.projected),
        "admissible_ranks": {str(k): float(v) for k, v in r.admissible_ranks.items()},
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


def _sessions(coordinator: Coordinator) -> dict[str, dict[str, Any]]:
    """Per agent id: every session taken (times [s] on the coordinator's clock, ticks) and
    the refused packets of its replaced sessions by reason."""
    out: dict[str, dict[str, Any]] = {
        str(aid): {"sessions": [], "retired_refused": coordinator.session.retired_refusals(aid)}
        for aid in coordinator.agents
    }
    for s in coordinator.agent_sessions():
        out[str(s.agent_id)]["sessions"].append({
            "session": f"{s.session:#018x}", "first_packet_s": s.first_packet_s,
            "first_packet_tick": s.first_packet_tick, "accepted_s": s.accepted_s,
            "accepted_tick": s.accepted_tick, "first_counter": s.first_counter,
            "accepted_counter": s.accepted_counter,
        })  # fmt: skip
    return out


class ObjectTracker:
    """The object's own MoCap pose for the coordinator's cross-check: a NatNet client
    (the ``[mocap]`` table; its one body, the ``[group]`` object) polled before each tick.

    Args:
        client: connected client; coordinator: takes the poses.
    """

    def __init__(self, client: NatNetClient, coordinator: Coordinator) -> None:
        self.client, self.coordinator = client, coordinator

    @classmethod
    def open(cls, cfg: ClientConfig, clock: WallClock, coordinator: Coordinator) -> ObjectTracker:
        """Connect to Motive (MocapError naming it when it does not answer)."""
        client = NatNetClient(cfg, clock)
        try:
            print(f"asking Motive {cfg.server_address}:{cfg.command_port} for its server "
                  f"info (up to {cfg.connect_timeout:g} s)", flush=True)  # fmt: skip
            client.connect(cfg.connect_timeout)
        except BaseException:
            client.close()
            raise
        body = cfg.bodies[0]
        print(f"tracking the object: Motive {cfg.server_address}, rigid body "
              f"{body.rigid_body_id}", flush=True)  # fmt: skip
        return cls(client, coordinator)

    def poll(self, _now: float) -> None:
        """Take every object pose that arrived (times: this host's clock at receipt)."""
        for pose in self.client.poll(0.0):
            if pose.robot == OBJECT:
                self.coordinator.take_object_pose(pose.position, pose.orientation,
                                                  pose.received_at)  # fmt: skip

    def close(self) -> None:
        """Close the client (never raises)."""
        with contextlib.suppress(Exception):
            self.client.close()


def ticks_file(summary: Path) -> Path:
    """Where the coordinator streams its tick rows (JSON lines) next to ``summary``."""
    return summary.with_name(summary.stem + ".ticks.jsonl")


def read_ticks(summary: Path) -> list[dict[str, Any]]:
    """The tick rows streamed next to ``summary`` (a torn last line is left out)."""
    path = ticks_file(summary)
    rows: list[dict[str, Any]] = []
    if not path.exists():
        return rows
    with path.open(encoding="utf-8") as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except ValueError:
                break
    return rows


def _write_summary(path: Path, coordinator: Coordinator,
                   tracker: ObjectTracker | None = None) -> None:  # fmt: skip
    cause = coordinator.stop_cause
    doc = {
        "finished": coordinator.finished,
        "action": coordinator.action.name,
        "tick": coordinator.tick,
        "stop_cause": _fault_dict(cause) if cause is not None else None,
        "faults": [_fault_dict(f) for f in coordinator.faults],
        "stats": coordinator.stats.as_dict(),
        "unexpected": coordinator.unexpected,
        "period_s": coordinator.config.period_s,
        "sessions": _sessions(coordinator),
        "object_check": coordinator.object_check.as_dict() if tracker is not None else None,
        "ticks_file": ticks_file(path).name,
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
    skip = ("accepted", "sessions")
    drops = {k: v for k, v in coordinator.stats.as_dict().items() if v and k not in skip}
    print(f"packets accepted {coordinator.stats.accepted}, dropped {drops or 0}", flush=True)
    if coordinator.finished:
        return status.OK
    return status.FAULT if coordinator.faults else status.GOAL_NOT_REACHED
