"""The driver part of a robot config: the ``[driver]`` table of a robot TOML file.

Self-contained: the agent-level keys of the file live in other tables. Unknown keys are
errors (a typo must not silently fall back to a default). Format, with the defaults::

    [driver]
    transport = "ethercat"        # "can" | "ethercat"
    interface = "eth1"            # EtherCAT: the network interface the robot hangs on
    bus = "socketcan:can0"        # CAN: a python-can bus URL (youbot_hil.driver.bus)
    arm = true                    # the 5 arm joint controllers are present
    base = true                   # the 4 wheel controllers are present (first on the chain)
    arm_nodes = [5, 6, 7, 8, 9]   # node numbers of the joints, chain order
    base_nodes = [1, 2, 3, 4]     # node numbers of the wheels (LF, RF, LB, RB)
    controller_timeout_ms = 100   # controllers' communication timeout, TMCL param 90
    watchdog_timeout_ms = 50      # driver watchdog: longest gap between app commands
    cycle_hz = 1000.0             # EtherCAT process-data rate
    receive_timeout_us = 500      # EtherCAT: wait for one frame
    lost_after_cycles = 100       # EtherCAT: more failed cycles than this = link lost
    recovery_every_cycles = 100   # EtherCAT: recovery pass interval while lost
    rt_priority = 0               # EtherCAT thread SCHED_FIFO priority (0: none)

A file may hold one robot (``[driver]``) or several (``[robots.NAME.driver]``): pass
``robot=NAME`` to :func:`load_driver_config` for the latter.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.toml import read_toml
from youbot_hil.driver.devices.types import DeviceConfig
from youbot_hil.driver.ethercat.chain import DEFAULT_ARM_NODES, DEFAULT_BASE_NODES, ChainLayout
from youbot_hil.driver.ethercat.soem import MasterLike
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS, JointSpec
from youbot_hil.driver.transport import Transport

TRANSPORTS = ("can", "ethercat")
_KINDS = {"transport": "str", "bus": "str", "interface": "str", "arm": "bool", "base": "bool",
          "arm_nodes": "nodes", "base_nodes": "nodes", "cycle_hz": "float"}  # fmt: skip


@dataclass(frozen=True)
class DriverConfig:
    """The ``[driver]`` table (see the module docstring for every key and its unit)."""

    transport: str = "can"
    bus: str = "virtual:youbot"
    interface: str = ""
    arm: bool = True
    base: bool = True
    arm_nodes: tuple[int, ...] = DEFAULT_ARM_NODES
    base_nodes: tuple[int, ...] = DEFAULT_BASE_NODES
    controller_timeout_ms: int = 100
    watchdog_timeout_ms: int = 50
    cycle_hz: float = 1000.0
    receive_timeout_us: int = 500
    lost_after_cycles: int = 100
    recovery_every_cycles: int = 100
    rt_priority: int = 0

    def __post_init__(self) -> None:
        if self.transport not in TRANSPORTS:
            raise ConfigError(f"[driver] transport {self.transport!r}: use one of {TRANSPORTS}")
        if self.transport == "ethercat" and not self.interface:
            raise ConfigError('[driver] transport "ethercat" needs interface = "ethX"')
        if self.transport == "can" and not self.bus:
            raise ConfigError('[driver] transport "can" needs bus = "INTERFACE:CHANNEL"')
        self.layout()  # node numbers and presence
        _in_range("controller_timeout_ms", self.controller_timeout_ms, 0, 60_000)
        _in_range("watchdog_timeout_ms", self.watchdog_timeout_ms, 1, 10_000)
        _in_range("cycle_hz", self.cycle_hz, 10, 10_000)
        _in_range("receive_timeout_us", self.receive_timeout_us, 50, 100_000)
        _in_range("lost_after_cycles", self.lost_after_cycles, 1, 100_000)
        _in_range("recovery_every_cycles", self.recovery_every_cycles, 1, 100_000)
        _in_range("rt_priority", self.rt_priority, 0, 99)
        if 0 < self.controller_timeout_ms <= self.watchdog_timeout_ms:
            raise ConfigError(
                f"[driver] controller_timeout_ms {self.controller_timeout_ms} must exceed "
                f"watchdog_timeout_ms {self.watchdog_timeout_ms}: the driver ramps to zero "
                "first, the controllers' own timeout is the last line"
            )

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], where: str = "[driver]") -> DriverConfig:
        """Build from a parsed TOML table; ConfigError names the bad key and what is valid."""
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where} must be a table, got {type(table).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {unknown}; valid: {sorted(known)}")
        values: dict[str, Any] = {
            key: _typed(where, key, value, _KINDS.get(key, "int")) for key, value in table.items()
        }
        return cls(**values)

    def layout(self) -> ChainLayout:
        """The chain the EtherCAT transport must find."""
        return ChainLayout(self.base, self.arm, tuple(self.base_nodes), tuple(self.arm_nodes))

    def device_config(self, base: DeviceConfig | None = None) -> DeviceConfig:
        """``base`` (default: DeviceConfig()) with this config's watchdog and controller timeout."""
        return replace(
            base if base is not None else DeviceConfig(),
            app_timeout=self.watchdog_timeout_ms / 1000.0,
            controller_timeout=self.controller_timeout_ms / 1000.0,
        )

    def arm_specs(self) -> tuple[JointSpec, ...]:
        """The arm joints on this config's node numbers."""
        return tuple(s.with_node(n) for s, n in zip(ARM_JOINTS, self.arm_nodes, strict=True))

    def base_specs(self) -> tuple[JointSpec, ...]:
        """The wheels on this config's node numbers."""
        return tuple(s.with_node(n) for s, n in zip(BASE_WHEELS, self.base_nodes, strict=True))


def _in_range(key: str, value: float, lo: float, hi: float) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"[driver] {key} = {value!r} outside {lo}..{hi}")


def _typed(where: str, key: str, value: object, kind: str) -> object:
    bad = ConfigError(f"{where} {key} = {value!r}: expected {kind}")
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad
        return value
    if kind == "nodes":
        if not isinstance(value, list) or not all(_is_int(v) for v in value):
            raise ConfigError(f"{where} {key} = {value!r}: expected a list of node numbers")
        return tuple(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if not _is_int(value):
        raise bad
    return value


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def load_driver_config(path: str | Path, robot: str | None = None) -> DriverConfig:
    """Read the ``[driver]`` table (or ``[robots.ROBOT.driver]``) of a TOML file.

    Raises:
        ConfigError: unreadable file, bad TOML, missing table, or a bad value.
    """
    doc = read_toml(path, "robot config")
    if robot is None:
        where, table = f"{path} [driver]", doc.get("driver")
    else:
        robots = doc.get("robots", {})
        where = f"{path} [robots.{robot}.driver]"
        if not isinstance(robots, dict) or robot not in robots:
            names = sorted(robots) if isinstance(robots, dict) else []
            raise ConfigError(f"{path}: no robot {robot!r} (robots: {names})")
        table = robots[robot].get("driver") if isinstance(robots[robot], dict) else None
    if table is None:
        raise ConfigError(f"{where}: table missing")
    return DriverConfig.from_mapping(table, where)


def open_transport(
    cfg: DriverConfig, *, master: MasterLike | None = None, start: bool = True
) -> Transport:
    """Open the transport ``cfg`` names; Arm and Base then work the same over either.

    Args:
        cfg: the driver config.
        master: EtherCAT only: a pysoem-like master object (tests); None opens pysoem.
        start: EtherCAT only: start the exchange thread (False: the caller runs cycles).

    Raises:
        ConfigError: bad config, or pysoem missing for EtherCAT.
        BusError: the CAN bus or the EtherCAT chain could not be opened (EtherCATError
            says what was found when the chain is not the configured youBot).
    """
    if cfg.transport == "can":
        from youbot_hil.driver.bus import open_bus
        from youbot_hil.driver.can_transport import CanTransport

        return CanTransport(open_bus(cfg.bus))
    from youbot_hil.driver.ethercat import EthercatTransport

    return EthercatTransport(
        cfg.interface,
        cfg.layout(),
        master=master,
        cycle_period=1.0 / cfg.cycle_hz,
        receive_timeout_us=cfg.receive_timeout_us,
        lost_after=cfg.lost_after_cycles,
        recovery_every=cfg.recovery_every_cycles,
        rt_priority=cfg.rt_priority,
        start=start,
    )
