"""The process demo's "cameras see the robot" channel: a simulated base's true pose over UDP.

In ``youbot-hil demo --processes`` each agent process owns its SimulatedYoubot; the simulated
Motive runs in its own process and must see where the robots really are, as real cameras
see real robots. Each agent process sends its simulator's ground-truth base pose (never the
driver's or the estimator's view) to the MoCap server process, one small datagram per arm
tick. This is the physics of the simulation, not a side door into the driver: the agent
still gets its pose only as NatNet frames, with the simulated Motive's noise, latency and
dropouts.

Datagram (little-endian, 38 bytes): magic ``b"YBGT"``, body id (u16), capture time [s]
(f64, monotonic), x [m], y [m], yaw [rad] (f64 each), world frame.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from youbot_hil.common.errors import MocapError

MAGIC = b"YBGT"
_FORMAT = struct.Struct("<4sHdddd")
SIZE = _FORMAT.size


class TruthSample(NamedTuple):
    """A base's true pose: body id, time [s], x [m], y [m], yaw [rad]."""

    body_id: int
    time_s: float
    x: float
    y: float
    yaw: float


def encode_truth(sample: TruthSample) -> bytes:
    """Pack one sample."""
    return _FORMAT.pack(MAGIC, *sample)


def decode_truth(data: bytes) -> TruthSample:
    """Unpack one sample; MocapError when it is not one (size, magic, non-finite)."""
    if len(data) != SIZE:
        raise MocapError(f"truth datagram of {len(data)} bytes, expected {SIZE}")
    magic, body_id, t, x, y, yaw = _FORMAT.unpack(data)
    if magic != MAGIC:
        raise MocapError(f"truth datagram magic {magic!r}")
    if not all(math.isfinite(v) for v in (t, x, y, yaw)):
        raise MocapError("truth datagram with a non-finite value")
    return TruthSample(body_id, t, x, y, yaw)
