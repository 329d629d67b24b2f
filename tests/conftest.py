"""Shared fixtures: CAN bus interfaces present on this machine.

``bus_url`` is parametrized over every interface the bus-level tests run on: python-can's
``virtual`` always, ``socketcan:vcan0`` where the kernel has a vcan0 link (skipped with the
reason otherwise). Each test gets a fresh channel name, so tests never share a bus.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from youbot_hil.driver.bus import open_bus

_counter = itertools.count()


def _vcan_reason() -> str | None:
    if not Path("/sys/class/net/vcan0").exists():
        return "no vcan0 link on this machine (the kernel here has no vcan support)"
    return None


@pytest.fixture(params=["virtual", "socketcan"])
def bus_url(request: pytest.FixtureRequest) -> str:
    """A bus URL of each interface present; socketcan skipped without vcan0."""
    if request.param == "socketcan":
        reason = _vcan_reason()
        if reason:
            pytest.skip(reason)
        return "socketcan:vcan0"
    return f"virtual:test-{next(_counter)}"


@pytest.fixture
def bus_pair(bus_url: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two endpoints on one bus: (host side, device side)."""
    a, b = open_bus(bus_url), open_bus(bus_url)
    yield a, b
    a.shutdown()
    b.shutdown()


def exit_code(argv: list[str]) -> int:
    """The exit code of ``youbot-hil ARGV`` run in-process: what ``main`` returns, or the
    code of the SystemExit that argparse raises for a usage error."""
    from youbot_hil.tools.cli.main import main

    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
