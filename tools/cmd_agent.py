"""``youbot-hil agent --config robot.toml``: the onboard agent on the wall clock.

Opens the driver (CAN: one bus object per device; EtherCAT: one shared transport), the
NatNet client (connects to Motive), the signed UDP link to the coordinator; configures the
devices, applies the optional real-time settings (a clear message when refused), then runs
the dual-rate loop until the group stops, ``--duration`` passes or SIGINT/SIGTERM (an
operator stop, reported to the coordinator). Exit 0 unless the agent faulted.
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from typing import Any

from control.agent import Agent, AgentState
from control.agent_config import load_agent_config
from control.agent_link import CoordinatorLink
from control.keys import load_keys
from control.realtime import apply_realtime
from control.udp import UdpTransport
from mocap.client import NatNetClient
from mocap.estimator import PoseEstimator
from youbot_common.clock import WallClock
from youbot_driver.config import open_transport
from youbot_driver.devices import BASE_CONFIG, Arm, Base


def register(sub: Any) -> None:
    """Add the ``agent`` subcommand."""
    p = sub.add_parser("agent", help="run one robot's onboard agent")
    p.add_argument("--config", type=Path, required=True, help="robot TOML file")
    p.add_argument("--duration", type=float, default=None, help="stop after this long [s]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Compose the agent from its config and run it."""
    cfg = load_agent_config(args.config)
    keys = load_keys(cfg.key_file)
    clock = WallClock()
    arm_transport = open_transport(cfg.driver)
    base_transport = open_transport(cfg.driver) if cfg.driver.transport == "can" else arm_transport
    arm = Arm(arm_transport, config=cfg.driver.device_config(), specs=cfg.driver.arm_specs())
    base = Base(
        base_transport, config=cfg.driver.device_config(BASE_CONFIG), specs=cfg.driver.base_specs()
    )
    client = NatNetClient(cfg.mocap, clock)
    client.connect()
    link = CoordinatorLink(
        UdpTransport(cfg.listen), keys.signing_key(cfg.key_id), cfg.params.agent_id,
        cfg.coordinator, clock, keys=keys,
    )  # fmt: skip
    agent = Agent(cfg.params, arm, base, client, PoseEstimator(clock), link, clock, poll_mocap=True)
    stop: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, _f: stop.append(signum))
    report, gc_control = apply_realtime(cfg.realtime)
    for line in report.lines():
        print(line, flush=True)
    try:
        agent.prepare()
        agent.run(args.duration, should_stop=lambda: bool(stop), gc_control=gc_control)
    except KeyboardInterrupt:
        agent.stop("interrupted")
    finally:
        gc_control.restore()
        signal.signal(signal.SIGTERM, previous)
        agent.close()
        for t in {id(arm_transport): arm_transport, id(base_transport): base_transport}.values():
            t.close()
    for record in agent.records:
        print(f"t={record.time_s:.3f} s {record.code.name}: {record.reason}", flush=True)
    return 1 if agent.state is AgentState.FAULT else 0
