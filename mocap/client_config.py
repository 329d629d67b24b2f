"""Configuration of the NatNet client: where Motive is, which body is which robot."""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from youbot_hil.common.errors import ConfigError
from youbot_hil.mocap.natnet import Version
from youbot_hil.mocap.transform import MocapTransform

DEFAULT_MULTICAST_GROUP = "239.255.42.99"
DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511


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
        natnet_version: stream version to assume before (or without) server info.
    """

    server_address: str = "127.0.0.1"
    local_address: str = "127.0.0.1"
    multicast_group: str | None = DEFAULT_MULTICAST_GROUP
    command_port: int = DEFAULT_COMMAND_PORT
    data_port: int = DEFAULT_DATA_PORT
    bodies: tuple[BodyMapping, ...] = ()
    transform: MocapTransform = field(default_factory=MocapTransform.y_up)
    stale_after: float = 0.1
    network_latency: float = 0.0005
    keepalive_period: float = 1.0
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
        for name in ("stale_after", "network_latency", "keepalive_period"):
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
    def from_mapping(cls, table: Mapping[str, object]) -> ClientConfig:
        """From a TOML ``[mocap]`` table (keys as the attributes; ``unicast = true`` or
        ``multicast_group``; ``[[mocap.bodies]]`` with ``robot`` and ``id`` or ``name``;
        ``[youbot_hil.mocap.transform]`` as :meth:`MocapTransform.from_mapping`)."""
        known = {*cls.__dataclass_fields__, "unicast"}
        unknown = set(table) - known
        if unknown:
            raise ConfigError(f"mocap: unknown keys {sorted(unknown)}; valid: {sorted(known)}")
        kwargs: dict[str, object] = {
            k: v for k, v in table.items() if k not in ("bodies", "transform", "unicast")
        }
        if table.get("unicast"):
            kwargs["multicast_group"] = None
        kwargs["bodies"] = tuple(_body_of(b) for b in _seq(table.get("bodies", ()), "bodies"))
        transform = table.get("transform", {})
        if not isinstance(transform, Mapping):
            raise ConfigError("mocap: transform must be a table")
        kwargs["transform"] = MocapTransform.from_mapping(transform)
        version = table.get("natnet_version")
        if version is not None:
            kwargs["natnet_version"] = _version_of(version)
        try:
            return cls(**kwargs)  # type: ignore[arg-type]
        except TypeError as exc:
            raise ConfigError(f"mocap: {exc}") from None


def _check_ipv4(text: object, name: str) -> ipaddress.IPv4Address:
    try:
        return ipaddress.IPv4Address(str(text))
    except ValueError:
        raise ConfigError(f"mocap: {name} {text!r} is not an IPv4 address") from None


def _seq(value: object, name: str) -> Sequence[object]:
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ConfigError(f"mocap: {name} must be a list")
    return value


def _body_of(item: object) -> BodyMapping:
    if not isinstance(item, Mapping) or not isinstance(item.get("robot"), str):
        raise ConfigError(f"mocap body {item!r}: needs a table with a 'robot' name")
    body_id, name = item.get("id"), item.get("name")
    if body_id is not None and (isinstance(body_id, bool) or not isinstance(body_id, int)):
        raise ConfigError(f"mocap body {item!r}: id must be an integer")
    if name is not None and not isinstance(name, str):
        raise ConfigError(f"mocap body {item!r}: name must be a string")
    return BodyMapping(str(item["robot"]), body_id, name)


def _version_of(value: object) -> Version:
    try:
        parts = [int(p) for p in str(value).split(".")]
        return Version(*parts[:4])
    except (TypeError, ValueError):
        raise ConfigError(f"mocap: natnet_version {value!r} is not like '4.1'") from None
