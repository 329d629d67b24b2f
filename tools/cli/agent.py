"""``youbot-hil agent --config robot.toml``: the onboard agent on the wall clock.

Opens the driver (CAN: one bus object per device; EtherCAT: one shared transport), the
NatNet client (connects to Motive), the signed UDP link to the coordinator; loads the
compiled control kernels (before any motor is enabled); configures the devices, applies
the optional real-time settings (a clear message when refused), then runs the dual-rate loop
until the group stops, ``--duration`` passes or SIGINT/SIGTERM (an operator stop,
reported to the coordinator). Exit 0 unless the agent faulted.
"""

from __future__ import annotations

import argparse
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from youbot_hil.common.clock import Clock, WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.control import jit
from youbot_hil.control.agent.config import AgentConfig, load_agent_config
from youbot_hil.control.agent.realtime import apply_realtime
from youbot_hil.control.agent.runtime import Agent, AgentState
from youbot_hil.control.link.agent_link import CoordinatorLink
from youbot_hil.control.link.keys import NodeKeys, Role, load_node_keys
from youbot_hil.control.link.udp import UdpTransport
from youbot_hil.driver.config import open_transport
from youbot_hil.driver.devices import BASE_CONFIG, Arm, Base
from youbot_hil.driver.transport import Transport
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.estimator import PoseEstimator
from youbot_hil.mocap.transform import MocapTransform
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
    p.set_defaults(func=run)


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
    connect_timeout_s: float = 2.0,
    transports: tuple[Transport, Transport] | None = None,
) -> AgentParts:
    """Open the driver, connect the NatNet client, open the signed link; the agent.

    ``transports`` (arm, base): use these instead of opening the configured driver
    transport (a host that simulates the robot in-process: tools/demo/processes/agent.py).
    """
    keys = agent_keys(cfg)
    if transports is not None:
        arm_transport, base_transport = transports
    else:
        arm_transport = open_transport(cfg.driver)
        base_transport = (
            open_transport(cfg.driver) if cfg.driver.transport == "can" else arm_transport
        )
    opened = [arm_transport] if base_transport is arm_transport else [arm_transport, base_transport]
    arm = Arm(arm_transport, config=cfg.driver.device_config(), specs=cfg.driver.arm_specs())
    base = Base(
        base_transport, config=cfg.driver.device_config(BASE_CONFIG), specs=cfg.driver.base_specs()
    )
    client = NatNetClient(cfg.mocap, clock)
    try:
        client.connect(connect_timeout_s)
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
    clock = WallClock()
    parts = compose(cfg, clock)
    agent = parts.agent
    stop: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, _f: stop.append(signum))
    report, gc_control = apply_realtime(cfg.realtime)
    for line in report.lines():
        print(line, flush=True)
    ctrl_c = False
    try:
        agent.prepare()
        agent.run(args.duration, should_stop=lambda: bool(stop), gc_control=gc_control)
    except KeyboardInterrupt:
        ctrl_c = True
        agent.stop("interrupted")
    finally:
        gc_control.restore()
        signal.signal(signal.SIGTERM, previous)
        parts.close()
    for record in agent.records:
        print(f"t={record.time_s:.3f} s {record.code.name}: {record.reason}", flush=True)
    if ctrl_c:
        return status.INTERRUPTED
    return status.FAULT if agent.state is AgentState.FAULT else status.OK
