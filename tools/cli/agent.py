"""``youbot-hil agent --config robot.toml``: the onboard agent on the wall clock.

Opens the driver (CAN: one bus object per device, the base on ``base_bus`` when set;
EtherCAT: one shared transport), the
NatNet client (connects to Motive), the signed UDP link to the coordinator; loads the
compiled control kernels (before any motor is enabled); configures the devices, applies
the optional real-time settings (a clear message when refused), then runs the dual-rate loop
until the group stops, ``--duration`` passes or SIGINT/SIGTERM (an operator stop,
reported to the coordinator). Exit 0 unless the agent faulted.

``--summary FILE`` writes the run's summary at exit (JSON: state, fault records, both
loops' timing, link, MoCap and driver counters, the EtherCAT link, warm-up and prepare
times); ``--status-to HOST:PORT`` sends one JSON status datagram per base tick (a
monitoring station; the rehearsal's simulated robot records it with its samples).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbot_hil.common.clock import Clock, WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.control import jit
from youbot_hil.control.agent.config import AgentConfig, load_agent_config
from youbot_hil.control.agent.realtime import apply_realtime, lock_memory
from youbot_hil.control.agent.runtime import Agent, AgentState
from youbot_hil.control.link.agent_link import CoordinatorLink
from youbot_hil.control.link.keys import NodeKeys, Role, load_node_keys
from youbot_hil.control.link.udp import UdpTransport, parse_address
from youbot_hil.driver.config import open_transport
from youbot_hil.driver.devices import BASE_CONFIG, Arm, Base
from youbot_hil.driver.transport import Transport
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.estimator import PoseEstimator
from youbot_hil.mocap.transform import MocapTransform
from youbot_hil.tools.bench.phases import instrument, summaries
from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli import status
from youbot_hil.tools.cli.check import run_check


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil agent``."""
    p.add_argument("--config", type=Path, required=True, help="robot TOML file")
    p.add_argument(
        "--duration", type=cli_args.DURATION, default=None, help="stop after this long [s]"
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="validate the config and its key file (no bus, no socket); list every problem",
    )
    p.add_argument(
        "--summary", type=Path, default=None, metavar="FILE",
        help="at exit write the run's summary here (JSON: state, fault records, loop timing, "
             "link, MoCap and driver counters, the EtherCAT link)",
    )  # fmt: skip
    p.add_argument(
        "--profile-phases", action="store_true",
        help="time each arm and base tick phase by phase while the agent is ACTIVE (bus "
             "read, TPIK, bus write, ...) and add the figures to --summary (a benchmark's "
             "option: keeps every sample; youbot-hil bench agent uses it)",
    )  # fmt: skip
    p.add_argument(
        "--status-to", type=_address, default=None, metavar="HOST:PORT",
        help="send one JSON status datagram per base tick to HOST:PORT over UDP (time [s, "
             "this host's monotonic clock], state, avoidance activation, fault records so "
             "far): for a monitoring station or a simulated robot",
    )  # fmt: skip
    p.set_defaults(func=run)


def _address(text: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def encode_status(now: float, state: str, activation: float, records: int) -> bytes:
    """One ``--status-to`` datagram (JSON): ``t`` [s], ``slow`` (always true: a base tick),
    ``state``, ``act`` (obstacle-avoidance activation), ``records`` (fault records so far)."""
    doc = {"t": now, "slow": True, "state": state, "act": activation, "records": records}
    return json.dumps(doc).encode()


def decode_status(data: bytes) -> tuple[float, bool, str, float, int]:
    """(``t``, ``slow``, ``state``, ``act``, ``records``) of an :func:`encode_status`
    datagram; ValueError for anything else (not JSON, a key missing, a wrong type)."""
    try:
        doc = json.loads(data)
        return (float(doc["t"]), bool(doc["slow"]), str(doc["state"]), float(doc["act"]),
                int(doc["records"]))  # fmt: skip
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not a status datagram: {exc!r}") from exc


class RunMonitor:
    """``before_tick`` of the command's loop: when the loop started and when the group
    started moving (for ``--summary``), and the ``--status-to`` datagram on base ticks."""

    def __init__(self, agent: Agent, status_to: tuple[str, int] | None) -> None:
        self.agent, self.status_to = agent, status_to
        self.first_tick_s: float | None = None
        self.active_since_s: float | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if status_to else None

    def before_tick(self, now: float, slow: bool) -> None:
        """Record; on a base tick send the status (a lost datagram is not an error)."""
        a = self.agent
        if self.first_tick_s is None:
            self.first_tick_s = now
        if self.active_since_s is None and a.state is AgentState.ACTIVE:
            self.active_since_s = now
        if slow and self.sock is not None and self.status_to is not None:
            data = encode_status(now, a.state.value, a.sample.avoidance_activation,
                                 len(a.records))  # fmt: skip
            with contextlib.suppress(OSError):
                self.sock.sendto(data, self.status_to)

    def close(self) -> None:
        """Close the socket (never raises)."""
        if self.sock is not None:
            self.sock.close()


def transport_summary(parts: AgentParts) -> dict[str, Any] | None:
    """The EtherCAT link as the agent saw it at the end (interface, state, cycle counters);
    None on CAN."""
    from youbot_hil.driver.ethercat import EthercatTransport

    t = parts.agent.arm.transport
    if not isinstance(t, EthercatTransport):
        return None
    st = t.cycle_stats
    return {"interface": t.interface, "link": t.link.value, "cycles": st.cycles,
            "wkc_failures": st.wkc_failures,
            "connection_losses": st.connection_losses}  # fmt: skip


@dataclass
class AgentParts:
    """An agent composed from its config, with the transports it opened."""

    agent: Agent
    transports: list[Transport]

    def close(self) -> None:
        """Close the agent and its driver transports (never raises)."""
        self.agent.close()
        for t in self.transports:
            t.close()


def agent_keys(cfg: AgentConfig) -> NodeKeys:
    """This robot's key file, checked against its config; ConfigError naming both."""
    keys = load_node_keys(cfg.key_file)
    where = f"key file {cfg.key_file} (node {keys.name!r}, id {keys.node_id})"
    if keys.role is not Role.AGENT:
        raise ConfigError(f"{where} is the coordinator's file; this robot needs its own")
    if keys.node_id != cfg.params.agent_id:
        raise ConfigError(f"{where} is not robot id {cfg.params.agent_id}'s ([agent].id)")
    keys.coordinator.signing_key(cfg.key_id)  # a configured key id must exist
    return keys


def compose(
    cfg: AgentConfig,
    clock: Clock,
    connect_timeout_s: float | None = None,
    transports: tuple[Transport, Transport] | None = None,
) -> AgentParts:
    """Open the driver, connect the NatNet client, open the signed link; the agent.

    ``transports`` (arm, base): use these instead of opening the configured driver
    transport (a host that simulates the robot in-process: tools/demo/processes/agent.py).
    ``connect_timeout_s``: how long to keep asking Motive [s] (default ``[mocap]
    connect_timeout``).
    """
    keys = agent_keys(cfg)
    if transports is not None:
        arm_transport, base_transport = transports
    else:
        arm_transport = open_transport(cfg.driver)
        base_transport = (
            open_transport(cfg.driver, device="base")
            if cfg.driver.transport == "can"
            else arm_transport
        )
    opened = [arm_transport] if base_transport is arm_transport else [arm_transport, base_transport]
    arm = Arm(arm_transport, config=cfg.driver.device_config(), specs=cfg.driver.arm_specs())
    base = Base(
        base_transport, config=cfg.driver.device_config(BASE_CONFIG), specs=cfg.driver.base_specs()
    )
    client = NatNetClient(cfg.mocap, clock)
    try:
        wait_s = cfg.mocap.connect_timeout if connect_timeout_s is None else connect_timeout_s
        client.connect(wait_s)
        link = CoordinatorLink(
            UdpTransport(cfg.listen), keys, cfg.coordinator, clock, key_id=cfg.key_id,
            freshness_window_s=cfg.freshness_window_s,
        )  # fmt: skip
    except BaseException:
        client.close()
        for t in opened:
            t.close()
        raise
    agent = Agent(cfg.params, arm, base, client, PoseEstimator(clock), link, clock, poll_mocap=True)
    return AgentParts(agent, opened)


def warm_up() -> float:
    """Compile or load the control kernels (youbot_hil.control.jit.warmup) before any
    motor is enabled, so the loop's first tick does not pay for it; returns the time it took [s]."""
    t0 = time.perf_counter()
    jit.warmup()
    return time.perf_counter() - t0


def describe(cfg: AgentConfig) -> str:
    """One line: who this robot is, what it opens and where it talks (for ``--check``)."""
    keys = agent_keys(cfg)
    d, m = cfg.driver, cfg.mocap
    bus = f"EtherCAT on {d.interface}" if d.transport == "ethercat" else f"CAN {d.bus}"
    data = "unicast" if m.unicast else f"multicast {m.multicast_group}"
    presets = {MocapTransform.z_up().rotation: "z", MocapTransform.y_up().rotation: "y"}
    up = presets.get(m.transform.rotation, "custom rotation")
    return (
        f"robot {cfg.params.name!r} (id {cfg.params.agent_id}), {bus}, coordinator "
        f"{cfg.coordinator[0]}:{cfg.coordinator[1]}, listening on {cfg.listen[0]}:{cfg.listen[1]}, "
        f"MoCap {m.server_address} ({data}, up {up}), key file {cfg.key_file} "
        f"(node {keys.name!r})"
    )


def run(args: argparse.Namespace) -> int:
    """Compose the agent from its config and run it (``--check``: validate only)."""
    if args.check:
        return run_check("agent", args.config, load_agent_config, describe, load_node_keys,
                         "agent")  # fmt: skip
    cfg = load_agent_config(args.config)
    warm_s = warm_up()
    print(f"control kernels ready in {warm_s:.2f} s", flush=True)
    early = lock_memory(cfg.realtime)  # before the bus and its threads run
    clock = WallClock()
    parts = compose(cfg, clock)
    agent = parts.agent
    stop: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, _f: stop.append(signum))
    report, gc_control = apply_realtime(cfg.realtime, early)
    for line in report.lines():
        print(line, flush=True)
    monitor = RunMonitor(agent, args.status_to)
    phases = None
    if args.profile_phases:
        phases = instrument(agent, lambda: agent.state is AgentState.ACTIVE)
    ctrl_c = False
    t_prepare = time.perf_counter()
    prepare_s: float | None = None
    try:
        agent.prepare()
        prepare_s = time.perf_counter() - t_prepare
        agent.run(args.duration, should_stop=lambda: bool(stop), gc_control=gc_control,
                  before_tick=monitor.before_tick)  # fmt: skip
    except KeyboardInterrupt:
        ctrl_c = True
        agent.stop("interrupted")
    finally:
        gc_control.restore()
        signal.signal(signal.SIGTERM, previous)
        link = transport_summary(parts)
        parts.close()
        monitor.close()
        if args.summary is not None:
            _write_summary(args.summary, agent, {
                "ethercat": link, "warmup_s": warm_s, "prepare_s": prepare_s,
                "first_tick_s": monitor.first_tick_s, "active_since_s": monitor.active_since_s,
                "phases": None if phases is None else summaries(*phases),
                "realtime": {"applied": report.applied, "refused": report.refused},
            })  # fmt: skip
    for record in agent.records:
        print(f"t={record.time_s:.3f} s {record.code.name}: {record.reason}", flush=True)
    if ctrl_c:
        return status.INTERRUPTED
    return status.FAULT if agent.state is AgentState.FAULT else status.OK


def _write_summary(path: Path, agent: Agent, extra: dict[str, Any]) -> None:
    """The run's summary (tools.demo.results.agent_summary plus ``extra``), atomically."""
    from youbot_hil.tools.demo.results import agent_summary

    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({**agent_summary(agent, None), **extra}), encoding="utf-8")
    tmp.replace(path)
