"""Fault injection for the simulated youBot: lossy, late, doubled and garbled frames, and more.

:class:`FaultConfig` says what goes wrong; :class:`FaultInjector` applies it, frame by frame,
with its own seeded RNG, so a lockstep run with a given seed is bit-for-bit repeatable.
Frame faults act on the simulator's outgoing frames (and on its incoming ones too when
``incoming`` is set). Node faults (a silent node, a stuck encoder) are applied by the
simulator itself.

A corrupted frame is one that passed CAN's CRC but is garbled anyway: its length is changed
by one byte or its identifier leaves the youBot mapping, so every receiver's decoder refuses
it (a flipped bit inside a valid frame would be caught by the CRC on a real bus and never
reach software).
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field, fields
from typing import NamedTuple

from youbot_hil.common.errors import ConfigError

FOREIGN_ID = 0x7F0  # outside every range of can_layout


class WireFrame(NamedTuple):
    """A frame as the simulator handles it; ``error`` marks a CAN error frame."""

    arbitration_id: int
    data: bytes
    error: bool = False


ERROR_FRAME = WireFrame(0, b"", True)


@dataclass(frozen=True)
class FaultConfig:
    """What goes wrong, with probabilities per frame (0..1).

    Attributes:
        drop: a frame is lost.
        delay: a frame is held back ``delay_time`` [s] (sent later, after newer ones).
        delay_time: how long a delayed frame is held [s].
        duplicate: a frame is sent twice.
        corrupt: a frame is garbled so that decoders refuse it.
        bus_error: an error frame is put on the bus before a frame.
        silent_nodes: nodes that neither receive nor send (their motors then time out).
        stuck_encoders: nodes whose reported position freezes (velocity reads 0).
        incoming: also drop/delay/duplicate/corrupt the frames the simulator receives.
    """

    drop: float = 0.0
    delay: float = 0.0
    delay_time: float = 0.005
    duplicate: float = 0.0
    corrupt: float = 0.0
    bus_error: float = 0.0
    silent_nodes: frozenset[int] = field(default_factory=frozenset)
    stuck_encoders: frozenset[int] = field(default_factory=frozenset)
    incoming: bool = False

    @property
    def per_frame(self) -> bool:
        """True when a bus frame can be lost, delayed, doubled, garbled or preceded by an
        error frame: only the CAN path carries these (sim_backend.direct does not)."""
        return any((self.drop, self.delay, self.duplicate, self.corrupt, self.bus_error))

    def __post_init__(self) -> None:
        for name in ("drop", "delay", "duplicate", "corrupt", "bus_error"):
            p = getattr(self, name)
            if not (isinstance(p, int | float) and math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ConfigError(f"fault {name}={p!r}: a probability in 0..1 is required")
        if not (math.isfinite(self.delay_time) and 0.0 <= self.delay_time <= 10.0):
            raise ConfigError(f"fault delay_time={self.delay_time!r}: 0..10 s required")
        for name in ("silent_nodes", "stuck_encoders"):
            nodes = getattr(self, name)
            if not all(isinstance(n, int) and 1 <= n <= 127 for n in nodes):
                raise ConfigError(f"fault {name}={sorted(nodes)!r}: nodes 1..127 required")

    @property
    def frame_faults(self) -> bool:
        """True when any per-frame fault has a non-zero probability."""
        return any((self.drop, self.delay, self.duplicate, self.corrupt, self.bus_error))

    def describe(self) -> str:
        """A short text, e.g. ``"drop=0.2,silent=5+6"``, or ``"none"``."""
        parts = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value == f.default or (f.name.endswith(("nodes", "encoders")) and not value):
                continue
            key = _KEYS_BY_FIELD.get(f.name, f.name)
            text = (
                "+".join(str(n) for n in sorted(value)) if isinstance(value, frozenset) else value
            )
            parts.append(f"{key}={int(text) if isinstance(text, bool) else text}")
        return ",".join(parts) if parts else "none"

    @classmethod
    def parse(cls, text: str) -> FaultConfig:
        """Parse ``key=value,...``: drop, delay, delay_time, duplicate, corrupt, bus_error
        (floats), silent and stuck (nodes joined by ``+``), incoming (0/1).

        Raises:
            ConfigError: an unknown key or a malformed value.
        """
        kwargs: dict[str, object] = {}
        for item in filter(None, (s.strip() for s in text.split(","))):
            key, eq, value = item.partition("=")
            name = _FIELDS_BY_KEY.get(key.strip())
            if not eq or name is None:
                known = ", ".join(sorted(_FIELDS_BY_KEY))
                raise ConfigError(f"fault {item!r}: expected KEY=VALUE with KEY in {known}")
            kwargs[name] = _parse_value(name, value.strip())
        return cls(**kwargs)  # type: ignore[arg-type]


_KEYS_BY_FIELD = {"silent_nodes": "silent", "stuck_encoders": "stuck"}
_FIELDS_BY_KEY = {
    "drop": "drop", "delay": "delay", "delay_time": "delay_time", "duplicate": "duplicate",
    "corrupt": "corrupt", "bus_error": "bus_error", "silent": "silent_nodes",
    "stuck": "stuck_encoders", "incoming": "incoming",
}  # fmt: skip


def _parse_value(name: str, value: str) -> object:
    try:
        if name in ("silent_nodes", "stuck_encoders"):
            return frozenset(int(n) for n in value.split("+") if n)
        if name == "incoming":
            return {"0": False, "1": True, "false": False, "true": True}[value.lower()]
        return float(value)
    except (ValueError, KeyError):
        raise ConfigError(f"fault {name}: cannot parse {value!r}") from None


@dataclass
class FaultCounters:
    """What the injector did so far."""

    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    corrupted: int = 0
    bus_errors: int = 0


class FaultInjector:
    """Applies a :class:`FaultConfig` to frames, deterministically for a given seed.

    Args:
        config: the faults.
        seed: RNG seed.
    """

    def __init__(self, config: FaultConfig | None = None, seed: int = 0) -> None:
        self.config = config if config is not None else FaultConfig()
        self.counters = FaultCounters()
        self._rng = random.Random(seed)
        self._held: list[tuple[float, int, WireFrame]] = []
        self._order = 0

    def apply(self, frame: WireFrame, now: float) -> list[WireFrame]:
        """The frames to pass on now in place of ``frame`` (possibly none)."""
        c = self.config
        if not c.frame_faults:
            return [frame]
        rnd = self._rng.random
        out: list[WireFrame] = []
        if c.bus_error and rnd() < c.bus_error:
            self.counters.bus_errors += 1
            out.append(ERROR_FRAME)
        if c.drop and rnd() < c.drop:
            self.counters.dropped += 1
            return out
        if c.corrupt and rnd() < c.corrupt:
            self.counters.corrupted += 1
            frame = self._garble(frame)
        copies = 1
        if c.duplicate and rnd() < c.duplicate:
            self.counters.duplicated += 1
            copies = 2
        if c.delay and rnd() < c.delay:
            self.counters.delayed += 1
            for _ in range(copies):
                self._order += 1
                heapq.heappush(self._held, (now + c.delay_time, self._order, frame))
            return out
        out.extend([frame] * copies)
        return out

    def _garble(self, frame: WireFrame) -> WireFrame:
        choice = self._rng.randrange(3)
        if choice == 0 and frame.data:
            return frame._replace(data=frame.data[:-1])
        if choice == 1 and len(frame.data) < 8:
            return frame._replace(data=frame.data + b"\x00")
        return frame._replace(arbitration_id=FOREIGN_ID)

    def due(self, now: float) -> list[WireFrame]:
        """Delayed frames whose time has come, oldest first."""
        out = []
        while self._held and self._held[0][0] <= now:
            out.append(heapq.heappop(self._held)[2])
        return out

    @property
    def pending(self) -> int:
        """Number of frames held back."""
        return len(self._held)
