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

The carried object is seen the same way: each robot's simulator sends where its gripper
holds the object (its true tool -> object offset applied to its true arm and base), a
:class:`HeldObject` (little-endian, 72 bytes): magic ``b"YBGO"``, object body id (u16),
robot id (u16), time [s] (f64), x, y, z [m], qx, qy, qz, qw (f64 each), world frame. The
simulated Motive shows the object between the grasps: the mean of the robots' latest.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from youbot_hil.common.errors import MocapError

MAGIC = b"YBGT"
_FORMAT = struct.Struct("<4sHdddd")
SIZE = _FORMAT.size
HELD_MAGIC = b"YBGO"
_HELD = struct.Struct("<4sHHd7d")
HELD_SIZE = _HELD.size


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


class HeldObject(NamedTuple):
    """Where one robot's gripper holds the object: object body id, robot id, time [s],
    position [m] and quaternion (x, y, z, w), world frame."""

    body_id: int
    robot_id: int
    time_s: float
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]


def encode_held(h: HeldObject) -> bytes:
    """Pack one held-object sample."""
    return _HELD.pack(HELD_MAGIC, h.body_id, h.robot_id, h.time_s, *h.position, *h.quaternion)


def decode_held(data: bytes) -> HeldObject:
    """Unpack one; MocapError when it is not one (size, magic, non-finite, zero quaternion)."""
    if len(data) != HELD_SIZE:
        raise MocapError(f"held-object datagram of {len(data)} bytes, expected {HELD_SIZE}")
    magic, body_id, robot_id, t, *v = _HELD.unpack(data)
    if magic != HELD_MAGIC:
        raise MocapError(f"held-object datagram magic {magic!r}")
    if not all(math.isfinite(x) for x in (t, *v)) or math.hypot(*v[3:]) < 0.5:
        raise MocapError("held-object datagram with a non-finite value or no rotation")
    return HeldObject(body_id, robot_id, t, (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6]))
