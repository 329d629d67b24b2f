"""The CAN mapping of the youBot process image: identifiers, sizes, node names, bus load.

One node per motor controller, numbered as the EtherCAT slaves are: base wheels 1-4
(LF, RF, LB, RB), arm joints 5-9. Per node, classic CAN, 11-bit identifiers:

=========  ===========  ===  ==================================================
message    identifier   DLC  content
=========  ===========  ===  ==================================================
COMMAND    0x100 + node  5   int32 value (LE), uint8 controller mode (= 5-byte out image)
STATUS     0x180 + node  8   int32 position [ticks], int16 velocity [rpm], int16 current [mA]
FLAGS      0x200 + node  4   uint32 error/status flags
TARGETS    0x280 + node  8   int32 target position [ticks], int32 target velocity [rpm]
RAMP       0x300 + node  8   int32 target current [mA], int32 ramp generator velocity [rpm]
MBX_REPLY  0x580 + node  7   uint8 status, uint8 command, uint8 type, int32 value (BE)
MBX_REQ    0x600 + node  7   uint8 command, uint8 type, uint8 motor, int32 value (BE)
=========  ===========  ===  ==================================================

A controller answers every COMMAND with one STATUS (velocity and current saturated to
int16, which covers every youBot axis: at most ~4200 rpm and a few amperes). FLAGS goes out
when the flags change and at least every ``FLAGS_EVERY`` commands; TARGETS and RAMP every
``EXTENDED_EVERY`` commands. FLAGS is sent before the STATUS that follows it, so a STATUS
closes one node's update. The DBC file ``youbot.dbc`` in this package says the same thing
to cantools, SavvyCAN and candump decoders.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

NODE_NAMES: dict[int, str] = {
    1: "WHEEL_LF", 2: "WHEEL_RF", 3: "WHEEL_LB", 4: "WHEEL_RB",
    5: "JOINT1", 6: "JOINT2", 7: "JOINT3", 8: "JOINT4", 9: "JOINT5",
}  # fmt: skip
MAX_NODE = 0x7F
FLAGS_EVERY = 10
EXTENDED_EVERY = 25


class MessageKind(IntEnum):
    """Message kinds; the value is the identifier base (identifier = base + node)."""

    COMMAND = 0x100
    STATUS = 0x180
    FLAGS = 0x200
    TARGETS = 0x280
    RAMP = 0x300
    MBX_REPLY = 0x580
    MBX_REQ = 0x600


DLC: dict[MessageKind, int] = {
    MessageKind.COMMAND: 5,
    MessageKind.STATUS: 8,
    MessageKind.FLAGS: 4,
    MessageKind.TARGETS: 8,
    MessageKind.RAMP: 8,
    MessageKind.MBX_REPLY: 7,
    MessageKind.MBX_REQ: 7,
}


def can_id(kind: MessageKind, node: int) -> int:
    """The 11-bit identifier of ``kind`` for ``node`` (1..127)."""
    return int(kind) + node


def split_id(arbitration_id: int) -> tuple[MessageKind, int] | None:
    """(kind, node) of an identifier, or None when it is not one of ours."""
    base, node = arbitration_id & ~MAX_NODE, arbitration_id & MAX_NODE
    if node == 0 or arbitration_id > 0x7FF:
        return None
    try:
        return MessageKind(base), node
    except ValueError:
        return None


def frame_bits(dlc: int) -> int:
    """Worst-case length [bits] of a classic CAN frame with an 11-bit identifier.

    Standard formula (Davis et al., 2007) with worst-case bit stuffing and the 3-bit
    interframe space: ``8 n + 47 + floor((34 + 8 n - 1) / 4)``.
    """
    return 8 * dlc + 47 + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class BusBudget:
    """Frames and bits per control cycle of one device, and the resulting bus load."""

    nodes: int
    rate_hz: float
    frames_per_cycle: float
    bits_per_cycle: float
    bitrate: int = 1_000_000

    @property
    def load(self) -> float:
        """Fraction of the bus bit rate used [0..1]."""
        return self.bits_per_cycle * self.rate_hz / self.bitrate


def budget(nodes: int, rate_hz: float, bitrate: int = 1_000_000) -> BusBudget:
    """Worst-case budget of ``nodes`` controllers commanded at ``rate_hz``."""
    per_node_frames = 2 + 1 / FLAGS_EVERY + 2 / EXTENDED_EVERY
    per_node_bits = (
        frame_bits(DLC[MessageKind.COMMAND])
        + frame_bits(DLC[MessageKind.STATUS])
        + frame_bits(DLC[MessageKind.FLAGS]) / FLAGS_EVERY
        + (frame_bits(DLC[MessageKind.TARGETS]) + frame_bits(DLC[MessageKind.RAMP]))
        / EXTENDED_EVERY
    )
    return BusBudget(nodes, rate_hz, nodes * per_node_frames, nodes * per_node_bits, bitrate)
