"""The driver part of a robot config: the ``[driver]`` table of a robot TOML file.

Self-contained: the agent-level keys of the file live in other tables. Unknown keys are
errors (a typo must not silently fall back to a default). Format, with the defaults::

    [driver]
    transport = "ethercat"        # "can" | "ethercat"
    interface = "eth1"            # EtherCAT: the network interface the robot hangs on
    bus = "socketcan:can0"        # CAN: a python-can bus URL (youbot_hil.driver.bus)
    base_bus = ""                 # CAN: the wheels' own bus, e.g. "socketcan:can1" ("": `bus`)
    arm = true                    # the 5 arm joint controllers are present
    base = true                   # the 4 wheel controllers are present (first on the chain)
    arm_nodes = [5, 6, 7, 8, 9]   # node numbers of the joints, chain order
    base_nodes = [1, 2, 3, 4]     # node numbers of the wheels (LF, RF, LB, RB)
    controller_timeout_ms = 100   # controllers' communication timeout, TMCL param 90 (20..500)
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

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import Key, Problems, Section
from youbot_hil.common.toml import read_toml
from youbot_hil.driver.devices.types import DeviceConfig
from youbot_hil.driver.ethercat.chain import DEFAULT_ARM_NODES, DEFAULT_BASE_NODES, ChainLayout
from youbot_hil.driver.ethercat.soem import MasterLike
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS, JointSpec
from youbot_hil.driver.transport import Transport

TRANSPORTS = ("can", "ethercat")

SECTION = Section(
    "driver",
    (
        Key("transport", "choice", "can", choices=TRANSPORTS, doc="which bus the robot is on"),
        Key("bus", "str", "virtual:youbot", doc="CAN: python-can bus INTERFACE:CHANNEL"),
        Key("base_bus", "str", "",
            doc='CAN: the wheels\' own bus when they are not on `bus` ("": on `bus`)'),
        Key("interface", "str", doc="EtherCAT: the NIC the robot's chain hangs on (eth1)"),
        Key("arm", "bool", True, doc="the 5 arm joint controllers are present"),
        Key("base", "bool", True, doc="the 4 wheel controllers are present (first on chain)"),
        Key("arm_nodes", "ints", list(DEFAULT_ARM_NODES), lo=1, hi=255, length=5,
            doc="node numbers of joints 1-5, chain order"),
        Key("base_nodes", "ints", list(DEFAULT_BASE_NODES), lo=1, hi=255, length=4,
            doc="node numbers of the wheels LF, RF, LB, RB"),
        Key("controller_timeout_ms", "int", 100, "ms", 20, 500, safety=True,
            doc="controllers' own communication timeout (TMCL param 90); > watchdog"),
        Key("watchdog_timeout_ms", "int", 50, "ms", 5, 250, safety=True,
            doc="driver ramps to zero after this long without an application command"),
        Key("cycle_hz", "float", 1000.0, "Hz", 100, 2000, safety=True,
            doc="EtherCAT process-data rate"),
        Key("receive_timeout_us", "int", 500, "us", 50, 10_000,
            doc="EtherCAT: wait for one frame"),
        Key("lost_after_cycles", "int", 100, "cycles", 1, 1000, safety=True,
            doc="EtherCAT: more failed cycles than this = link lost"),
        Key("recovery_every_cycles", "int", 100, "cycles", 1, 10_000,
            doc="EtherCAT: one recovery pass every this many cycles while lost"),
        Key("rt_priority", "int", 0, "", 0, 98,
            doc="EtherCAT thread SCHED_FIFO priority (0: normal scheduling; 99 is the kernel's)"),
    ),
    doc="the driver (youbot_driver/config.py)",
)  # fmt: skip
"""The ``[driver]`` table: every key, unit, default and allowed range."""


@dataclass(frozen=True)
class DriverConfig:
    """The ``[driver]`` table (see the module docstring for every key and its unit)."""

    transport: str = "can"
    bus: str = "virtual:youbot"
    base_bus: str = ""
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
        if self.transport == "can":  # a typo is refused here, not when the bus is opened
            from youbot_hil.driver.bus import parse_bus_url

            for name, url in (("bus", self.bus), ("base_bus", self.base_bus)):
                if url:
                    try:
                        parse_bus_url(url)
                    except ConfigError as exc:
                        raise ConfigError(f"[driver] {name}: {exc}") from None
        self.layout()  # node numbers and presence
        for key in SECTION.keys:
            if key.kind in ("int", "float"):
                _, error = key.check(getattr(self, key.name))
                if error is not None:
                    raise ConfigError(f"[driver] {error}")
        if self.controller_timeout_ms <= self.watchdog_timeout_ms:
            raise ConfigError(
                f"[driver] controller_timeout_ms {self.controller_timeout_ms} must exceed "
                f"watchdog_timeout_ms {self.watchdog_timeout_ms}: the driver ramps to zero "
                "first, the controllers' own timeout is the last line"
            )

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], where: str = "[driver]") -> DriverConfig:
        """Build from a parsed TOML table; ConfigError listing every bad key and what is valid."""
        source, _, section = where.rpartition(" ")
        problems = Problems(source.rstrip(":") or "driver config")
        cfg = cls.checked(table, problems, section or where)
        problems.raise_if_any()
        return assert_config(cfg)

    @classmethod
    def checked(
        cls, table: Any, problems: Problems, where: str = "[driver]"
    ) -> DriverConfig | None:
        """The config of ``table``, or None with every problem recorded in ``problems``."""
        values = SECTION.check(table, problems, where)
        if values is None or problems:
            return None
        for key in ("arm_nodes", "base_nodes"):
            if key in values:
                values[key] = tuple(values[key])
        try:
            return cls(**values)
        except ConfigError as exc:
            problems.add(f"{where} {exc}".replace("[driver] ", ""))
            return None

    def bus_of(self, device: str) -> str:
        """CAN: the bus URL of ``device`` ("arm" or "base"): ``base_bus`` for the base when
        it is set, else ``bus``."""
        if device not in ("arm", "base"):
            raise ConfigError(f"device {device!r}: expected 'arm' or 'base'")
        return self.base_bus if device == "base" and self.base_bus else self.bus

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
    problems = Problems(str(path))
    cfg = DriverConfig.checked(table, problems, where.removeprefix(f"{path} "))
    problems.raise_if_any()
    return assert_config(cfg)


def open_transport(
    cfg: DriverConfig,
    *,
    device: str = "arm",
    master: MasterLike | None = None,
    start: bool = True,
) -> Transport:
    """Open the transport ``cfg`` names; Arm and Base then work the same over either.

    Args:
        cfg: the driver config.
        device: CAN only: whose bus to open, "arm" (``bus``) or "base" (``base_bus`` when
            set, else ``bus``); on EtherCAT one chain carries both.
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

        return CanTransport(open_bus(cfg.bus_of(device)))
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


def assert_config(cfg: DriverConfig | None) -> DriverConfig:
    """``cfg``, known to be set once the problems were raised (typing aid)."""
    if cfg is None:  # pragma: no cover - checked() recorded a problem
        raise ConfigError("[driver]: invalid")
    return cfg
