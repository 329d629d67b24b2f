"""Open a python-can bus from a ``--bus INTERFACE:CHANNEL`` string.

Examples: ``virtual:youbot`` (in-process), ``socketcan:vcan0`` or ``socketcan:can0``,
``udp_multicast:239.74.163.2`` (across processes; keep it inside a private network
namespace in tests), or any python-can interface such as ``pcan:PCAN_USBBUS1``. Extra
keyword arguments follow after commas: ``pcan:PCAN_USBBUS1,bitrate=1000000``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can

from youbot_hil.common.errors import BusError, ConfigError


@dataclass(frozen=True)
class BusUrl:
    """A parsed bus address: python-can interface, channel and extra keyword arguments."""

    interface: str
    channel: str
    options: dict[str, str | int] = field(default_factory=dict)

    def __str__(self) -> str:
        extra = "".join(f",{k}={v}" for k, v in self.options.items())
        return f"{self.interface}:{self.channel}{extra}"


def parse_bus_url(url: str) -> BusUrl:
    """Parse ``INTERFACE:CHANNEL[,key=value...]``; the channel may itself contain colons."""
    head, *extras = url.split(",")
    interface, sep, channel = head.partition(":")
    if not sep or not interface or not channel:
        raise ConfigError(
            f"bus {url!r}: expected INTERFACE:CHANNEL, e.g. virtual:youbot, socketcan:vcan0, "
            "udp_multicast:239.74.163.2"
        )
    known = sorted(can.VALID_INTERFACES)
    if interface not in known:
        raise ConfigError(f"bus {url!r}: unknown python-can interface {interface!r} ({known})")
    options: dict[str, str | int] = {}
    for item in extras:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ConfigError(f"bus {url!r}: option {item!r} is not key=value")
        options[key] = int(value) if value.isdigit() else value
    return BusUrl(interface, channel, options)


def open_bus(url: str | BusUrl) -> can.BusABC:
    """Open the python-can bus ``url`` names.

    Raises:
        ConfigError: the string is malformed or names an unknown interface.
        BusError: python-can could not open it (no such device, no kernel support...).
    """
    parsed = url if isinstance(url, BusUrl) else parse_bus_url(url)
    kwargs: dict[str, Any] = dict(parsed.options)
    try:
        return can.Bus(interface=parsed.interface, channel=parsed.channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        raise BusError(f"cannot open bus {parsed}: {exc}") from exc
