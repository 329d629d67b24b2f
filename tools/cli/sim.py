"""``youbot-hil sim``: a simulated youBot on a python-can bus, as its own process.

Runs the simulated motor controllers in real time until SIGINT or SIGTERM (or
``--duration``), printing one startup line and then a status line every ``--status-every``
seconds. Example: ``youbot-hil sim --bus udp_multicast:239.74.163.2 --fault drop=0.2``.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

from youbot_hil.driver.bus import open_bus
from youbot_hil.sim_backend.faults import FaultConfig
from youbot_hil.sim_backend.motor_controller import ControllerConfig
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli import status


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil sim``."""
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--bus", metavar="URL",
                       help="python-can bus INTERFACE:CHANNEL (virtual:NAME, socketcan:vcan0, "
                            "udp_multicast:239.74.163.2, ...)")  # fmt: skip
    where.add_argument("--ethercat", metavar="IFACE",
                       help="serve the emulated EtherCAT chain on this network interface "
                            "(raw socket, CAP_NET_RAW; docs/ethercat-emulator.md)")  # fmt: skip
    p.add_argument("--two-arms", action="store_true", help="EtherCAT: a second arm (nodes 10-14)")
    p.add_argument("--power-boards", action="store_true",
                   help="EtherCAT: add the KR-845/KR-843 power boards before the wheels and "
                        "the arm (11 slaves; default: the 9 motor controllers)")  # fmt: skip
    p.add_argument("--rt-priority", type=cli_args.integer(0, 99), default=0, metavar="N",
                   help="EtherCAT: serve with SCHED_FIFO priority N (0: off)")  # fmt: skip
    p.add_argument("--commands", action="store_true",
                   help="EtherCAT: read control lines on stdin (fault SPEC, powercycle, stats, "
                        "quit)")  # fmt: skip
    p.add_argument("--base-bus", metavar="URL", default=None,
                   help="a separate bus for the base wheels (default: --bus)")  # fmt: skip
    which = p.add_mutually_exclusive_group()
    which.add_argument("--arm-only", action="store_true", help="simulate the arm alone")
    which.add_argument("--base-only", action="store_true", help="simulate the base alone")
    p.add_argument("--fault", default="", metavar="SPEC",
                   help="fault injection, e.g. drop=0.2,delay=0.05,delay_time=0.01,"
                        "duplicate=0.01,corrupt=0.01,bus_error=0.01,silent=5+6,stuck=7,"
                        "incoming=1; EtherCAT: drop=P,cut=N,silent=5+6,safeop=7,wkc=K")  # fmt: skip
    p.add_argument(
        "--seed", type=cli_args.SEED, default=0, help="fault-injection RNG seed (%(default)s)"
    )
    p.add_argument("--timeout-ms", type=cli_args.integer(0, 65535, unit="ms"), default=100,
                   metavar="MS",
                   help="controllers' communication timeout at power-up, TMCL 90 "
                        "(%(default)s; 0 = off)")  # fmt: skip
    p.add_argument("--uninitialized", action="store_true",
                   help="controllers start uninitialized and need mode 7 (initialize)")  # fmt: skip
    p.add_argument("--status-every", type=cli_args.real(0.0, 3600.0, unit="s"), default=1.0,
                   metavar="S",
                   help="print a status line this often [s] (%(default)s; 0 = never)")  # fmt: skip
    p.add_argument("--duration", type=cli_args.DURATION, default=None, metavar="S",
                   help="stop after this long [s] (default: run until interrupted)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM or ``--duration``; 0, or 1 when the simulator failed."""
    if args.ethercat:
        from youbot_hil.tools.cli import sim_ethercat

        return sim_ethercat.run(args, _stop_on_signals)
    faults = FaultConfig.parse(args.fault)
    config = ControllerConfig(timeout_ms=args.timeout_ms, initialized=not args.uninitialized)
    bus = open_bus(args.bus)
    try:
        base_bus = open_bus(args.base_bus) if args.base_bus else None
        sim = SimulatedYoubot(bus, base_bus=base_bus, arm=not args.base_only,
                              base=not args.arm_only, faults=faults, seed=args.seed,
                              config=config, owns_bus=True)  # fmt: skip
    except BaseException:
        bus.shutdown()
        raise
    done = threading.Event()
    signals: list[int] = []

    def stop(signum: int) -> None:
        signals.append(signum)
        done.set()

    with _stop_on_signals(stop), sim:
        sim.start()
        nodes = ",".join(str(n) for n in sim.nodes)
        where = args.bus + (f" + base on {args.base_bus}" if args.base_bus else "")
        print(f"youbot-hil sim: nodes {nodes} on {where} (faults {faults.describe()}, "
              f"seed {args.seed}); ready, SIGINT/SIGTERM stops", flush=True)  # fmt: skip
        _serve(sim, done, args.status_every, args.duration)
    print(f"youbot-hil sim: stopped at t={sim.time:.3f} s; {_counters(sim)}", flush=True)
    if sim.error is not None:
        print(f"youbot-hil sim: failed: {sim.error!r}", flush=True)
        return status.USAGE
    # Ctrl-C ends it as it ends every command; SIGTERM (a service stop) is a normal end
    return status.INTERRUPTED if signal.SIGINT in signals else status.OK


def _serve(sim: SimulatedYoubot, done: threading.Event, every: float,
           duration: float | None) -> None:  # fmt: skip
    start = sim.time
    period = every if every > 0 else 0.5
    while not done.is_set() and sim.error is None:
        elapsed = sim.time - start
        if duration is not None and elapsed >= duration:
            return
        wait = period if duration is None else min(period, duration - elapsed)
        if done.wait(max(wait, 0.001)):
            return
        if every > 0:
            print(status_line(sim), flush=True)


def status_line(sim: SimulatedYoubot) -> str:
    """One line: time, frame counters, base pose, joint angles, latched nodes."""
    pose = sim.base_pose()
    joints = " ".join(f"{a:+.3f}" for a in sim.joint_angles())
    latched = [n for n in sim.nodes if sim.controller(n).timed_out]
    parts = [f"sim t={sim.time:.1f}s", _counters(sim)]
    if sim.wheel_angles():
        parts.append(f"base x={pose.x:+.3f} y={pose.y:+.3f} yaw={pose.yaw:+.3f}")
    if joints:
        parts.append(f"joints [{joints}]")
    parts.append(f"timed out {latched}" if latched else "no timeouts")
    return " | ".join(parts)


def _counters(sim: SimulatedYoubot) -> str:
    s = sim.stats
    return (f"commands={s.commands} mailbox={s.mailbox_requests} in={s.frames_in} "
            f"out={s.frames_out} decode_errors={s.decode_errors}")  # fmt: skip


@contextlib.contextmanager
def _stop_on_signals(stop: Callable[[int], None]) -> Iterator[None]:
    """Call ``stop(signum)`` on SIGINT/SIGTERM (main thread only), restoring the old
    handlers."""

    def handler(signum: int, frame: FrameType | None) -> None:
        stop(signum)

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
