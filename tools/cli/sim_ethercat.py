"""``youbot-hil sim --ethercat IFACE``: the emulated youBot EtherCAT chain on an interface.

Serves frames on ``IFACE`` through a raw socket (needs CAP_NET_RAW) until SIGINT/SIGTERM,
``--duration`` or a ``quit`` line. With ``--commands`` it reads control lines on stdin:

- ``fault SPEC``: replace the injected faults (``youbot_hil.sim_backend.ethercat.faults``), e.g.
  ``fault cut=5`` (cable cut after slave 5), ``fault none`` (replugged);
- ``powercycle``: every slave and controller back to power-up;
- ``stats``: one line ``stats {json}`` (frames, bad frames, latency, per-node controller state);
- ``quit``.

Each command is answered with a line starting ``ok`` (or ``error``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any

from youbot_hil.common.errors import YoubotHilError
from youbot_hil.common.threads import freeze_heap
from youbot_hil.sim_backend.ethercat import (
    ChainSpec,
    EmulatedChain,
    EthercatFaults,
    EthercatServer,
    build_chain,
)
from youbot_hil.sim_backend.motor_controller import ControllerConfig
from youbot_hil.tools.cli import status


def chain_spec(args: argparse.Namespace) -> ChainSpec:
    """The chain the command-line options describe."""
    arms = 0 if args.base_only else (2 if getattr(args, "two_arms", False) else 1)
    return ChainSpec(base=not args.arm_only, arms=arms,
                     power_boards=bool(getattr(args, "power_boards", False)))  # fmt: skip


def run(
    args: argparse.Namespace,
    stop_on_signals: Callable[[Callable[[int], None]], AbstractContextManager[None]],
) -> int:
    """Serve until stopped; the exit codes of ``youbot-hil sim`` (2 when the server failed,
    130 after Ctrl-C).

    ``stop_on_signals(stop)`` is the ``sim`` command's SIGINT/SIGTERM handling.
    """
    spec = chain_spec(args)
    config = ControllerConfig(timeout_ms=args.timeout_ms, initialized=not args.uninitialized)
    faults = EthercatFaults.parse(args.fault)
    chain = EmulatedChain(build_chain(spec, config, now=time.monotonic()), faults, args.seed)
    server = EthercatServer(args.ethercat, chain, rt_priority=args.rt_priority)
    freeze_heap()  # the set-up objects never need collecting: fewer pauses while serving
    done = threading.Event()
    signals: list[int] = []

    def stop(signum: int) -> None:
        signals.append(signum)
        done.set()

    state = _State(server, spec, config)
    with stop_on_signals(stop), server:
        server.start()
        nodes = ",".join(str(n) for n in chain.built.positions)
        print(f"youbot-hil sim: EtherCAT chain of {len(chain.escs)} slaves (nodes {nodes}) on "
              f"{args.ethercat} (faults {faults.describe()}, seed {args.seed}); ready",
              flush=True)  # fmt: skip
        if args.commands:
            threading.Thread(target=_read_commands, args=(state, done), daemon=True).start()
        _serve(state, done, args.status_every, args.duration)
    with contextlib.suppress(BrokenPipeError):  # the controlling process may be gone
        print(f"youbot-hil sim: stopped; {status_line(state.server)}", flush=True)
        if server.error is not None:
            print(f"youbot-hil sim: failed: {server.error!r}", flush=True)
    if server.error is not None:
        return status.USAGE
    return status.INTERRUPTED if signal.SIGINT in signals else status.OK


class _State:
    def __init__(self, server: EthercatServer, spec: ChainSpec, config: ControllerConfig):
        self.server, self.spec, self.config = server, spec, config


def _serve(state: _State, done: threading.Event, every: float, duration: float | None) -> None:
    start = time.monotonic()
    period = every if every > 0 else 0.5
    while not done.is_set() and state.server.error is None:
        elapsed = time.monotonic() - start
        if duration is not None and elapsed >= duration:
            return
        wait = period if duration is None else min(period, duration - elapsed)
        if done.wait(max(wait, 0.001)):
            return
        if every > 0:
            print(status_line(state.server), flush=True)


def status_line(server: EthercatServer) -> str:
    """Frames, bad frames, latency, latched controllers."""
    s = server.chain.stats
    latched = [n for n, c in server.chain.built.controllers.items() if c.timed_out]
    return (f"frames={s.frames} answered={s.answered} bad={s.bad_frames} dropped={s.dropped} "
            f"{server.latency.describe()} | " + (f"timed out {latched}" if latched
                                                  else "no timeouts"))  # fmt: skip


def stats(server: EthercatServer) -> dict[str, Any]:
    """Everything a test wants to know, JSON-ready."""
    chain, lat = server.chain, server.latency
    return {
        "chain": vars(chain.stats),
        "latency_us": {
            "mean": lat.mean_us,
            "p50": lat.percentile_us(0.5),
            "p99": lat.percentile_us(0.99),
            "max": lat.max_ns / 1000.0,
            "count": lat.count,
            "firmware_mean": server.firmware_ns / max(lat.count, 1) / 1000.0,
        },
        "states": [esc.state for esc in chain.escs],
        "faults": chain.faults.describe(),
        "nodes": {
            str(n): {
                "timed_out": c.timed_out,
                "commands": chain.built.firmware[n].commands,
                "mailbox": chain.built.firmware[n].mailbox_requests,
                "timeout_ms": c.timeout_ms,
                "angle": c.angle,
            }
            for n, c in chain.built.controllers.items()
        },
    }


def _read_commands(state: _State, done: threading.Event) -> None:
    for raw in sys.stdin:
        line = raw.strip()
        if line:
            print(_run_in_server(state, line, done), flush=True)
        if done.is_set():
            return
    done.set()  # stdin closed: the controlling process is gone


def _run_in_server(state: _State, line: str, done: threading.Event) -> str:
    """Run one control line in the serving thread (between two frames); its answer."""
    finished = threading.Event()
    answer: list[str] = []

    def execute() -> None:
        answer.append(_execute(state, line, done))
        finished.set()

    state.server.call(execute)
    if not finished.wait(5.0):
        return f"error {line}: the server did not run the command"
    return answer[0]


def _execute(state: _State, line: str, done: threading.Event) -> str:
    word, _, rest = line.partition(" ")
    chain = state.server.chain
    try:
        if word == "fault":
            chain.set_faults(EthercatFaults.parse(rest))
            return f"ok fault {chain.faults.describe()}"
        if word == "powercycle":
            fresh = build_chain(state.spec, state.config, now=time.monotonic())
            chain.built, chain.escs = fresh, fresh.escs
            chain.set_faults(chain.faults)
            return "ok powercycle"
        if word == "stats":
            return "stats " + json.dumps(stats(state.server))
        if word == "quit":
            done.set()
            return "ok quit"
    except YoubotHilError as exc:
        return f"error {line}: {exc}"
    return f"error unknown command {line!r} (fault SPEC, powercycle, stats, quit)"
