"""Configuration of the NatNet client: where Motive is, which body is which robot."""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.schema import REQUIRED, Key, Problems, Section
from youbot_hil.mocap.natnet import Version
from youbot_hil.mocap.transform import MocapTransform

DEFAULT_MULTICAST_GROUP = "239.255.42.99"
DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_UP = "z"
"""The MoCap up axis when the config does not say: what docs/bring-up.md tells the user to
set in Motive (Streaming, "Up Axis" Z). Configured in one place: ``[mocap.transform] up``."""

SECTION = Section(
    "mocap",
    (
        Key("server_address", "ipv4", "127.0.0.1", doc="Motive's address (its command port)"),
        Key("local_address", "ipv4", "127.0.0.1",
            doc="this machine's address on the MoCap network (binding, multicast membership)"),
        Key("multicast_group", "ipv4", DEFAULT_MULTICAST_GROUP,
            doc="Motive's data multicast group (ignored with unicast = true)"),
        Key("unicast", "bool", False, doc="data unicast on the command socket instead"),
        Key("command_port", "int", DEFAULT_COMMAND_PORT, "", 1, 65535, doc="Motive's command port"),
        Key("data_port", "int", DEFAULT_DATA_PORT, "", 1, 65535, doc="Motive's data port"),
        Key("stale_after", "float", 0.1, "s", 0.001, 1.0, safety=True,
            doc="a robot's pose older than this is stale"),
        Key("network_latency", "float", 0.0005, "s", 0.0, 0.1,
            doc="one-way network delay added to Motive's own latency"),
        Key("keepalive_period", "float", 1.0, "s", 0.1, 60.0, doc="unicast keep-alive period"),
        Key("connect_timeout", "float", 30.0, "s", 0.5, 600.0,
            doc="how long a command started before Motive answers keeps asking for it"),
        Key("natnet_version", "str", doc='stream version to assume before server info ("4.1")'),
    ),
    doc="the NatNet client (mocap/client_config.py)",
    subtables=("bodies", "transform"),
)  # fmt: skip
"""The ``[mocap]`` table."""
BODIES = Section(
    "mocap.bodies",
    (
        Key("robot", "str", REQUIRED, doc="the robot's name (its [agent] name)"),
        Key("id", "int", None, "", 0, 65535, doc="Motive streaming id of its rigid body"),
        Key("name", "str", doc="or: the rigid body's name in Motive"),
    ),
    array=True,
    doc="one per tracked rigid body (exactly one of id or name)",
)
"""One ``[[mocap.bodies]]`` entry."""


@dataclass(frozen=True)
class BodyMapping:
    """One robot's rigid body, by Motive streaming id or by name (resolved via model defs)."""

    robot: str
    rigid_body_id: int | None = None
    name: str | None = None

    def __post_init__(self) -> None:
        if (self.rigid_body_id is None) == (self.name is None):
            raise ConfigError(f"mocap body for {self.robot!r}: give exactly one of id or name")


@dataclass(frozen=True)
class ClientConfig:
    """NatNet client settings.

    Attributes:
        server_address: Motive's IPv4 address (commands go to its command port).
        local_address: this machine's interface address (multicast membership, binding).
        multicast_group: data multicast group, or None for unicast (data on the command socket).
        command_port / data_port: Motive's ports (1510 / 1511 by default).
        bodies: rigid body -> robot mapping.
        transform: MoCap -> world transform.
        stale_after: a robot's pose older than this is stale [s].
        network_latency: one-way network delay added to Motive's own latency [s].
        keepalive_period: unicast keep-alive period [s].
        connect_timeout: how long start-up keeps asking Motive for its server info before it
            gives up [s] (a host may come up before Motive, or Motive before its network).
        natnet_version: stream version to assume before (or without) server info.
    """

    server_address: str = "127.0.0.1"
    local_address: str = "127.0.0.1"
    multicast_group: str | None = DEFAULT_MULTICAST_GROUP
    command_port: int = DEFAULT_COMMAND_PORT
    data_port: int = DEFAULT_DATA_PORT
    bodies: tuple[BodyMapping, ...] = ()
    transform: MocapTransform = field(default_factory=MocapTransform.z_up)
    stale_after: float = 0.1
    network_latency: float = 0.0005
    keepalive_period: float = 1.0
    connect_timeout: float = 30.0
    natnet_version: Version | None = None

    def __post_init__(self) -> None:
        for name in ("server_address", "local_address"):
            _check_ipv4(getattr(self, name), name)
        if self.multicast_group is not None:
            group = _check_ipv4(self.multicast_group, "multicast_group")
            if not group.is_multicast:
                raise ConfigError(f"mocap: {self.multicast_group} is not a multicast group")
        for name in ("command_port", "data_port"):
            port = getattr(self, name)
            if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
                raise ConfigError(f"mocap: {name} must be 1..65535, got {port!r}")
        for name in ("stale_after", "network_latency", "keepalive_period", "connect_timeout"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"mocap: {name} must be a finite number >= 0, got {value!r}")
        robots = [b.robot for b in self.bodies]
        if len(set(robots)) != len(robots):
            raise ConfigError(f"mocap: a robot is mapped twice in {robots}")

    @property
    def unicast(self) -> bool:
        """True when data comes unicast on the command socket."""
        return self.multicast_group is None

    @classmethod
    def from_mapping(cls, table: Mapping[str, object], where: str = "[mocap]") -> ClientConfig:
        """From a TOML ``[mocap]`` table (keys as :data:`SECTION`; ``unicast = true`` or
        ``multicast_group``; ``[[mocap.bodies]]`` with ``robot`` and ``id`` or ``name``;
        ``[mocap.transform]`` as :data:`youbot_hil.mocap.transform.TRANSFORM`).
        ConfigError listing every problem."""
        problems = Problems("mocap config")
        cfg = cls.checked(table, problems, where)
        problems.raise_if_any()
        if cfg is None:  # pragma: no cover - a problem was recorded
            raise ConfigError(f"{where}: invalid")
        return cfg

    @classmethod
    def checked(
        cls, table: object, problems: Problems, where: str = "[mocap]"
    ) -> ClientConfig | None:
        """The config of ``table``, or None with every problem recorded in ``problems``."""
        values = SECTION.check(table, problems, where)
        if values is None or not isinstance(table, Mapping):
            return None
        bodies = []
        raw = table.get("bodies")
        for i, body in enumerate(BODIES.check_array(raw, problems)):
            given = raw[i] if isinstance(raw, list) and isinstance(raw[i], Mapping) else body
            if "robot" not in body:
                continue  # its problem is recorded
            if ("id" in given) == ("name" in given):
                problems.add(f"[[mocap.bodies]] #{i + 1}: give exactly one of id or name")
                continue
            bodies.append(BodyMapping(body["robot"], body.get("id"), body.get("name")))
        transform = MocapTransform.checked(table.get("transform", {}), problems)
        version = values.pop("natnet_version", None)
        if version is not None:
            try:
                values["natnet_version"] = _version_of(version)
            except ConfigError as exc:
                problems.add(f"{where} {exc}")
        if values.pop("unicast", False):
            values["multicast_group"] = None
        if problems or transform is None:
            return None
        try:
            return cls(bodies=tuple(bodies), transform=transform, **values)  # type: ignore[arg-type]
        except ConfigError as exc:
            problems.add(f"{where} {exc}")
            return None


def _check_ipv4(text: object, name: str) -> ipaddress.IPv4Address:
    try:
        return ipaddress.IPv4Address(str(text))
    except ValueError:
        raise ConfigError(f"mocap: {name} {text!r} is not an IPv4 address") from None


def _version_of(value: object) -> Version:
    try:
        parts = [int(p) for p in str(value).split(".")]
        if not 1 <= len(parts) <= 4 or not all(0 <= p <= 255 for p in parts):
            raise ValueError(value)
        return Version(*parts[:4])
    except (TypeError, ValueError):
        raise ConfigError(f"mocap: natnet_version {value!r} is not like '4.1'") from None
