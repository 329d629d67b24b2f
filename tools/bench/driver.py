"""``youbot-hil bench driver``: codec throughput, cycle timing against the simulated youBot,
and the bus load measured from the frames actually sent.

Figures only, never pass/fail: the machines are noisy. Baselines run in the same process:
cantools with the shipped DBC for the codec, the computed worst-case budget for the load.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.can_layout import budget
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.devices import Arm, Base, DeviceState
from youbot_hil.driver.transport import Transport
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.bench.codec import codec_throughput
from youbot_hil.tools.bench.stats import summarize, table, write_json
from youbot_hil.tools.cli import args as cli_args

RATES = (250.0, 500.0, 1000.0)
BASE_RATE = 50.0
BITRATE = 1_000_000


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil bench driver``."""
    p.add_argument("--json", type=Path, help="also write the figures as JSON")
    p.add_argument(
        "--seconds",
        type=cli_args.real(0.0, 3600.0, lo_open=True, unit="s"),
        default=2.0,
        help="run time per rate [s]",
    )
    p.add_argument(
        "--frames",
        type=cli_args.integer(1, 10**8),
        default=20000,
        help="frames for the codec figure",
    )
    p.set_defaults(func=run)


def cycle_timing(rate: float, seconds: float, channel: str) -> dict[str, Any]:
    """Arm at ``rate`` and base at 50 Hz against a real-time simulated youBot on a CAN bus.

    The device loop is :func:`_device_cycles`. The simulated youBot runs in this process, so
    it shares the interpreter with the driver: the figures are an upper bound of the
    driver's own cost.
    """
    sim = SimulatedYoubot(open_bus(channel), owns_bus=True, tick=min(0.001, 1.0 / rate))
    transport = CanTransport(open_bus(channel))
    try:
        sim.start()
        fig = _device_cycles(transport, rate, seconds)
    finally:
        sim.close()
    stats = transport.stats
    fig.update({
        "frames_sent": stats.frames_sent,
        "frames_received": stats.frames_received,
        "decode_errors": stats.decode_errors,
        "measured_bus_load": (stats.bits_sent + stats.bits_received) / fig.pop("elapsed_s")
        / BITRATE,
    })  # fmt: skip
    return fig


ETHERCAT_RATES = (250.0, 1000.0)
"""Arm rates timed over EtherCAT (the exchange itself runs at its own 1 kHz)."""


def ethercat_timing(rates: tuple[float, ...], seconds: float) -> dict[str, Any]:
    """The driver over real SOEM against the emulated youBot chain in its own process, on a
    veth pair in a private network namespace (root only; the reason otherwise).

    Per arm rate: the device cycle as for CAN (step, jitter, misses); and the transport's
    1 kHz exchange (cycles, incomplete ones, overruns, measured period and jitter). Both the
    emulator and the exchange thread run SCHED_FIFO (priority 20), as on the robot.
    """
    from youbot_hil.tools.rehearse.veth import (
        EMULATOR_IF,
        MASTER_IF,
        NetNamespace,
        unavailable_reason,
    )

    why = unavailable_reason()
    if why is None and importlib.util.find_spec("pysoem") is None:
        why = "pysoem is not installed (pip install 'youbot-hil[ethercat]')"
    if why is not None:
        return {"skipped": why}
    from youbot_hil.driver.ethercat import EthercatTransport

    out: dict[str, Any] = {"cycles": []}
    with NetNamespace("ybbench") as ns:
        for rate in rates:  # a fresh emulator (a robot just powered on) for every rate
            emulator = ns.popen([sys.executable, "-m", "youbot_hil.tools", "sim", "--ethercat",
                                 EMULATOR_IF, "--status-every", "0", "--rt-priority", "20"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
            try:
                banner = emulator.stdout.readline() if emulator.stdout else ""
                if "ready" not in banner:
                    return {"skipped": f"the emulator did not start: {banner.strip()!r}"}
                with ns.entered():
                    transport = EthercatTransport(MASTER_IF, rt_priority=20)
                fig = _device_cycles(transport, rate, seconds)
                del fig["elapsed_s"]
                st = transport.cycle_stats
                fig["exchange"] = {
                    "cycles": st.cycles,
                    "incomplete": st.wkc_failures,
                    "overruns": st.overruns,
                    "period_mean_us": st.period_mean * 1e6,
                    "jitter_max_us": st.jitter_max * 1e6,
                    "jitter_rms_us": st.jitter_rms * 1e6,
                    "wkc": [st.last_wkc, st.expected_wkc],
                }
                out["cycles"].append(fig)
            finally:
                emulator.kill()
                emulator.wait(10)
    return out


def _device_cycles(transport: Transport, rate: float, seconds: float) -> dict[str, Any]:
    """Arm at ``rate`` and base at 50 Hz on ``transport`` for ``seconds``; closes it.

    Per arm cycle: step time (write + read until every node answered), start jitter
    (start - its absolute deadline), and a deadline miss when a cycle ends after the next
    deadline, or its read waited the whole timeout for a node (a missing status), or a
    device faulted. The GC is off while timing. ``elapsed_s`` is the timed span [s].
    """
    period = 1.0 / rate
    arm = Arm(transport)
    arm.config = replace(arm.config, period=period)
    base = Base(transport)
    every = max(1, round(rate / BASE_RATE))
    clock = WallClock()
    steps: list[float] = []
    jitter: list[float] = []
    misses = late = 0
    gc_was = gc.isenabled()
    try:
        for dev in (arm, base):
            dev.configure()
            dev.cycle(clock.now(), timeout=0.1)
            dev.enable()
        gc.disable()
        t0 = clock.now() + 0.01
        for k in range(int(seconds * rate)):
            deadline = t0 + k * period
            clock.sleep_until(deadline)
            start = clock.now()
            jitter.append(start - deadline)
            if arm.state is DeviceState.ENABLED:  # a fault (late statuses) is a figure too
                arm.set_joint_velocities([0.05, -0.05, 0.05, -0.05, 0.05])
            devices = (arm, base) if k % every == 0 else (arm,)
            if k % every == 0 and base.state is DeviceState.ENABLED:
                base.set_twist(0.05, 0.0, 0.05)
            for dev in devices:
                dev.write(start)
            timed_out = False
            for dev in devices:
                t_read = clock.now()
                dev.read(start, timeout=period * 0.8)
                timed_out |= clock.now() - t_read >= period * 0.8 or dev.fault is not None
            end = clock.now()
            steps.append(end - start)
            late += end > deadline + period
            misses += end > deadline + period or timed_out
        elapsed = clock.now() - t0
    finally:
        if gc_was:
            gc.enable()
        for dev in (arm, base):
            dev.stop()
            dev.close()
        transport.close()
    return {
        "rate_hz": rate,
        "cycles": len(steps),
        "step_s": summarize(steps),
        "jitter_s": summarize(jitter),
        "deadline_miss_ratio": misses / max(1, len(steps)),
        "late_cycles": late,
        "elapsed_s": elapsed,
        "arm_fault": str(arm.fault) if arm.fault else None,
        "base_fault": str(base.fault) if base.fault else None,
    }


def run(args: argparse.Namespace) -> int:
    """Entry point of ``youbot-hil bench driver``."""
    if not 0 < args.seconds <= 60:
        raise ConfigError(f"--seconds {args.seconds}: give 0 < S <= 60")
    print("codec: struct hot path vs cantools (same frames, decode + encode)", file=sys.stderr)
    codec = codec_throughput(args.frames)
    cycles = []
    for rate in RATES:
        print(f"cycle timing at {rate:.0f} Hz for {args.seconds:.1f} s ...", file=sys.stderr)
        cycles.append(cycle_timing(rate, args.seconds, f"virtual:bench-{rate:.0f}"))
    print("EtherCAT: real SOEM against the emulated chain (own process, veth in a netns) ...",
          file=sys.stderr)  # fmt: skip
    ethercat = ethercat_timing(ETHERCAT_RATES, args.seconds)
    arm, base = budget(5, 250.0), budget(4, BASE_RATE)
    default = next(c for c in cycles if c["rate_hz"] == 250.0)
    result = {
        "codec": codec,
        "cycles": cycles,
        "ethercat": ethercat,
        "bus_load": {
            "computed_arm_250hz": arm.load,
            "computed_base_50hz": base.load,
            "computed_total": arm.load + base.load,
            "measured_total_at_defaults": default["measured_bus_load"],
            "bitrate": BITRATE,
        },
    }
    _print(result)
    write_json(args.json, result)
    return 0


def _print(r: dict[str, Any]) -> None:
    c = r["codec"]
    print(table(["codec", "frames/s"], [
        ["struct (youbot_hil.driver.can_codec)", c["struct_frames_per_s"]],
        ["cantools + youbot.dbc (baseline)", c["cantools_frames_per_s"]],
        ["ratio struct / cantools", c["ratio_struct_vs_cantools"]],
    ]))  # fmt: skip
    print()
    rows = [
        [
            f"{x['rate_hz']:.0f} Hz",
            x["cycles"],
            x["step_s"]["median"] * 1e6,
            x["step_s"]["p99"] * 1e6,
            x["jitter_s"]["p99"] * 1e6,
            x["deadline_miss_ratio"],
            x["measured_bus_load"] * 100,
        ]
        for x in r["cycles"]
    ]
    heads = ["arm rate", "cycles", "step med [us]", "step p99 [us]", "jitter p99 [us]",
             "miss ratio", "bus load [%]"]  # fmt: skip
    print(table(heads, rows))
    e = r.get("ethercat", {})
    if "skipped" in e:
        print(f"\nEtherCAT against the emulator: not measured ({e['skipped']})")
    elif e:
        erows = [
            [f"{x['rate_hz']:.0f} Hz", x["cycles"], x["step_s"]["median"] * 1e6,
             x["step_s"]["p99"] * 1e6, x["deadline_miss_ratio"], x["exchange"]["cycles"],
             x["exchange"]["incomplete"], x["exchange"]["jitter_max_us"]]
            for x in e["cycles"]
        ]  # fmt: skip
        print("\nEtherCAT (real SOEM, emulated chain in its own process, 1 kHz exchange):")
        print(table(["arm rate", "cycles", "step med [us]", "step p99 [us]", "miss ratio",
                     "exchanges", "incomplete", "jitter max [us]"], erows))  # fmt: skip
    for x in r["cycles"]:
        for dev in ("arm", "base"):
            if x[f"{dev}_fault"]:
                print(f"  {x['rate_hz']:.0f} Hz: the {dev} faulted: {x[f'{dev}_fault']}")
    b = r["bus_load"]
    print()
    measured = b["measured_total_at_defaults"] * 100
    print(
        f"bus load at the defaults (arm 250 Hz + base 50 Hz, 1 Mbit/s): computed "
        f"{b['computed_total'] * 100:.1f} % (arm {b['computed_arm_250hz'] * 100:.1f} %, base "
        f"{b['computed_base_50hz'] * 100:.1f} %), measured from the frames sent {measured:.1f} %"
    )
