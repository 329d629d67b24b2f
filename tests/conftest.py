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


class StallWatch:
    """How long this process went without running Python code, measured by a thread that
    asks to wake every ``period`` seconds: ``worst`` is the longest gap [s] between two
    wake-ups. A wall-clock test uses it to tell a machine stall (which must trip the
    configured timeouts: the robot stops, correctly) from a defect."""

    def __init__(self, period: float = 0.005) -> None:
        import threading
        import time

        self.worst = 0.0
        self._stop = threading.Event()

        def watch() -> None:
            last = time.monotonic()
            while not self._stop.wait(period):
                now = time.monotonic()
                self.worst = max(self.worst, now - last - period)
                last = now

        self._thread = threading.Thread(target=watch, name="stall-watch", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


@pytest.fixture
def stalls() -> Iterator[StallWatch]:
    """A :class:`StallWatch` running for the test."""
    watch = StallWatch()
    yield watch
    watch.close()


TIMING_BUDGET_S = 0.016
"""A stall shorter than this cannot have tripped a timeout: the shortest is the node
watchdog's 5 cycles of 4 ms (20 ms), less the one cycle a status may already be late."""
TIMING_WORDS = ("TIMEOUT", "silent", "watchdog")
"""How the driver names a timing stop (controller timeout flag, node silent, application
watchdog)."""


def assert_timing_stop(stalls: StallWatch, what: object) -> None:
    """A stop on the wall clock is right only as a timing stop after a measured stall."""
    assert stalls.worst > TIMING_BUDGET_S, (stalls.worst, what)
    assert any(w in str(what) for w in TIMING_WORDS), what
