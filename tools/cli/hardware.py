"""Open what ``--bus`` / ``--ethercat`` / ``--config`` name, optionally with a simulated youBot.

Shared by ``jog`` and ``bench driver``: the same code talks to a real robot or to the
simulated one; ``--with-sim`` starts a :class:`SimulatedYoubot` in this process on the
same bus (the way to use an in-process ``virtual:`` bus from the command line).
"""

from __future__ import annotations

import argparse
import contextlib
import socket
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.optional import require
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.config import DriverConfig, load_driver_config, open_transport
from youbot_hil.driver.devices import DeviceConfig
from youbot_hil.driver.transport import Transport
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot

DEFAULT_BUS = "virtual:youbot"
SIM_NODE_TIMEOUT_CYCLES = 25


def add_hardware_arguments(p: Any) -> None:
    """``--bus``, ``--ethercat``, ``--config`` and ``--with-sim`` on a subcommand parser."""
    p.add_argument("--bus", help=f"python-can bus INTERFACE:CHANNEL (default {DEFAULT_BUS})")
    p.add_argument("--ethercat", metavar="IFACE", help="EtherCAT on this network interface")
    p.add_argument("--config", type=Path, help="robot TOML file; its [driver] table is used")
    p.add_argument(
        "--with-sim",
        action="store_true",
        help="start a simulated youBot in this process on the same bus (needed for virtual:)",
    )


@dataclass
class Hardware:
    """An open transport, and the in-process simulated youBot when one was asked for.

    ``base_transport`` is the base's: ``transport`` itself, except on CAN with a
    ``base_bus`` (the wheels on their own bus)."""

    transport: Transport
    sim: SimulatedYoubot | None
    description: str
    config: DriverConfig
    base_transport: Transport | None = None

    @property
    def base(self) -> Transport:
        """The transport the base's wheels are on."""
        return self.transport if self.base_transport is None else self.base_transport

    def device_config(self, base: DeviceConfig | None = None) -> DeviceConfig:
        """The devices' settings from the driver config. With the simulated youBot in this
        process (``--with-sim``) its threads share the interpreter with the driver, so the
        node watchdog allows ``SIM_NODE_TIMEOUT_CYCLES`` silent cycles instead of 5."""
        cfg = self.config.device_config(base)
        if self.sim is None:
            return cfg
        cycles = max(cfg.node_timeout_cycles, SIM_NODE_TIMEOUT_CYCLES)
        return replace(cfg, node_timeout_cycles=cycles)


def driver_config(args: argparse.Namespace) -> DriverConfig:
    """The driver config that ``--bus``, ``--ethercat`` or ``--config`` name."""
    given = [a for a in ("bus", "ethercat", "config") if getattr(args, a) is not None]
    if len(given) > 1:
        raise ConfigError(f"give one of --bus, --ethercat, --config (got {given})")
    if args.config is not None:
        return load_driver_config(args.config)
    if args.ethercat is not None:
        return DriverConfig(transport="ethercat", interface=args.ethercat)
    return DriverConfig(bus=args.bus or DEFAULT_BUS)


def check_ethercat_interface(interface: str) -> None:
    """Refuse an EtherCAT interface before any bus is opened: pysoem must be installed and
    the network interface must exist. ConfigError naming what is missing (exit 2)."""
    require("pysoem", f"EtherCAT on {interface!r}")
    try:
        socket.if_nametoindex(interface)
    except OSError:
        have = sorted(name for _, name in socket.if_nameindex())
        raise ConfigError(
            f"--ethercat {interface!r}: no such network interface on this machine "
            f"(interfaces: {', '.join(have)}; `ip -br link` lists them, docs/bring-up.md)"
        ) from None


@contextlib.contextmanager
def open_hardware(args: argparse.Namespace) -> Iterator[Hardware]:
    """Open the transport of ``args`` (and the simulation); close both on exit.

    ``--ethercat IFACE`` (or a config whose transport is ``"ethercat"``) opens the EtherCAT
    transport on that interface, never a virtual bus; a missing pysoem or interface is a
    ConfigError before anything is opened.
    """
    cfg = driver_config(args)
    if cfg.transport == "ethercat":
        check_ethercat_interface(cfg.interface)
    if args.with_sim and cfg.transport != "can":
        raise ConfigError("--with-sim needs a CAN bus (the simulated youBot speaks CAN)")
    split = cfg.transport == "can" and cfg.bus_of("base") != cfg.bus_of("arm")
    sim = None
    if args.with_sim:
        sim = SimulatedYoubot(open_bus(cfg.bus), owns_bus=True,
                              base_bus=open_bus(cfg.base_bus) if split else None)  # fmt: skip
    opened: list[Transport] = []
    try:
        opened.append(open_transport(cfg))
        if split:
            opened.append(open_transport(cfg, device="base"))
    except BaseException:
        for t in opened:
            t.close()
        if sim is not None:
            sim.close()
        raise
    where = cfg.bus if cfg.transport == "can" else f"ethercat:{cfg.interface}"
    if split:
        where += f" (base on {cfg.base_bus})"
    try:
        if sim is not None:
            sim.start()
        label = where + (" (simulated youBot in-process)" if sim else "")
        yield Hardware(opened[0], sim, label, cfg, opened[1] if split else None)
    finally:
        for t in opened:
            t.close()
        if sim is not None:
            sim.close()
