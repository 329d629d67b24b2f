"""The agent/coordinator wire format: versioned, signed, little-endian binary packets.

One codec shared by the agents and the coordinator (ARCHITECTURE.md). A packet is::

    header (44 bytes) | payload (payload_len bytes) | tag (16 bytes)

Header, ``struct`` format ``<2sBBHHHHQQQQ`` (docs/link-protocol.md has the full protocol):

    ====== ===== ==================================================================
    offset bytes field
    ====== ===== ==================================================================
    0      2     magic ``b"YH"``
    2      1     version (:data:`VERSION` = 2)
    3      1     message type (:class:`MsgType`)
    4      2     key id (which key of the sender/receiver pair signed it)
    6      2     sender id (coordinator 0 by convention, agents 1..)
    8      2     receiver id (the one node this packet is for)
    10     2     payload length [bytes]
    12     8     session: random u64 the sender picked at its start (never 0)
    20     8     counter: strictly increasing within the sender's session, u64, from 1
    28     8     echo session: the receiver's session the sender last heard (0: none yet)
    36     8     echo counter: the newest counter of that session the sender accepted
    ====== ===== ==================================================================

Tag: the first 16 bytes of HMAC-SHA256(pair secret, header + payload), under the pairwise
key of (sender, receiver) (youbot_hil.control.link.keys). No field holds a time: freshness comes
from the echo (youbot_hil.control.link.session), so no clock is ever compared between two computers.

This module is pure (:func:`seal`, :func:`unseal`); the per-session state (counters, replay
window, freshness, who may send what) is youbot_hil.control.link.session. Payloads carry the
sender's own times (``time_s``) for logs only; no receiver compares them with its clock.

Vectors and frames: velocities are 6-vectors ``[vx, vy, vz, wx, wy, wz]`` [m/s, rad/s] of the
object frame origin, components in the world frame; H_i is 6x6 in the same coordinates, sent
row-major; quaternions are ``(x, y, z, w)`` (Pinocchio's XYZQUAT order), world frame.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from youbot_hil.common.errors import AuthError, WireError
from youbot_hil.control.link.keys import Key

MAGIC = b"YH"
VERSION = 2
HEADER = struct.Struct("<2sBBHHHHQQQQ")
HEADER_SIZE = HEADER.size
TAG_SIZE = 16
MAX_PACKET = 1024
MAX_REASON_BYTES = 64
MAX_NAME_BYTES = 32
COUNTER_MAX = (1 << 64) - 1

Vec = tuple[float, ...]


class MsgType(enum.IntEnum):
    """Message type byte of the header."""

    REGISTER = 1
    REPORT = 2
    COMMAND = 3
    HEARTBEAT = 4


class AgentStatus(enum.IntEnum):
    """An agent's state as it reports it."""

    IDLE = 0  # up, not ready to move
    READY = 1  # holding the object, ready for transport
    ACTIVE = 2  # executing the cooperative command
    STOPPED = 3  # stopped on command, no fault
    FAULT = 4  # stopped on a fault of its own (fault_code, reason say which)


class Action(enum.IntEnum):
    """The group action the coordinator commands."""

    IDLE = 0
    TRANSPORT = 1
    STOP = 2


class DropReason(enum.Enum):
    """Why a received packet was dropped; values are the :class:`WireStats` field names."""

    OVERSIZED = "oversized"
    TRUNCATED = "truncated"
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_LENGTH = "bad_length"
    UNKNOWN_SENDER = "unknown_sender"  # no key for the sender id it claims
    UNKNOWN_KEY = "unknown_key"  # the pair has no key with that key id
    BAD_TAG = "bad_tag"  # does not verify under the claimed sender's key
    BAD_TYPE = "bad_type"
    MISDIRECTED = "misdirected"  # authentic, but for another receiver
    FORBIDDEN = "forbidden"  # a message kind its sender may not send (agent commanding)
    UNPROVEN = "unproven"  # authentic, but echoes no packet of this session yet (handshake)
    STALE = "stale"  # echoes a packet of ours older than the freshness window
    FUTURE = "future"  # echoes a counter this session never sent to it
    OLD_SESSION = "old_session"  # a sender session older than the one accepted last
    REPLAYED = "replayed"
    REORDERED = "reordered"
    NON_FINITE = "non_finite"
    BAD_VALUE = "bad_value"


_AUTH_REASONS = frozenset(
    {
        DropReason.UNKNOWN_SENDER,
        DropReason.UNKNOWN_KEY,
        DropReason.BAD_TAG,
        DropReason.MISDIRECTED,
        DropReason.FORBIDDEN,
        DropReason.UNPROVEN,
        DropReason.STALE,
        DropReason.FUTURE,
        DropReason.OLD_SESSION,
        DropReason.REPLAYED,
        DropReason.REORDERED,
    }
)


class PacketError(WireError):
    """A packet was refused. ``sender_id`` is set only when its tag was verified."""

    def __init__(self, reason: DropReason, detail: str, sender_id: int | None = None) -> None:
        self.reason = reason
        self.sender_id = sender_id
        super().__init__(f"{reason.value}: {detail}")


class PacketAuthError(PacketError, AuthError):
    """A packet failed authentication, permission, freshness or replay checks."""


class NonFiniteError(WireError):
    """A message field holds NaN or inf."""


def _drop(reason: DropReason, detail: str, sender_id: int | None = None) -> PacketError:
    cls = PacketAuthError if reason in _AUTH_REASONS else PacketError
    return cls(reason, detail, sender_id)


# --- messages -------------------------------------------------------------------------------
def vec(values: ArrayLike, n: int, name: str = "vector") -> Vec:
    """``values`` flattened to a tuple of ``n`` finite floats; WireError otherwise."""
    arr = np.asarray(values, dtype=np.float64).ravel()
    if arr.size != n:
        raise WireError(f"{name}: need {n} values, got {arr.size}")
    out = tuple(arr.tolist())
    if not all(map(math.isfinite, out)):  # one C loop over Python floats: no ufunc calls
        raise NonFiniteError(f"{name}: NaN or inf in {list(out)}")
    return out


def _text(value: str, limit: int) -> str:
    """``value`` cut to at most ``limit`` UTF-8 bytes on a character boundary."""
    raw = value.encode("utf-8")[:limit]
    return raw.decode("utf-8", errors="ignore")


def _finite_scalar(value: float, name: str) -> float:
    if not math.isfinite(value):
        raise NonFiniteError(f"{name}: {value} is not finite")
    return float(value)


def _uint(value: int, bits: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < (1 << bits):
        raise WireError(f"{name}: {value!r} is not an unsigned {bits}-bit integer")
    return value


@dataclass(frozen=True)
class Register:
    """An agent announces itself (sender id = agent id).

    Attributes:
        name: a short label, at most 32 UTF-8 bytes (longer is cut).
        base_rate_hz: the agent's base (slow) loop rate [Hz].
    """

    name: str
    base_rate_hz: float
    TYPE: ClassVar[MsgType] = MsgType.REGISTER

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", _text(self.name, MAX_NAME_BYTES))
        _finite_scalar(self.base_rate_hz, "base_rate_hz")


@dataclass(frozen=True)
class AgentReport:
    """An agent's slow-tick report (sender id = agent id).

    Attributes:
        tick: the agent's base tick number.
        time_s: the agent's sample time of these values [s].
        tool_velocity: x_dot_t,i, the non-cooperative tool (object) velocity, 6 [m/s, rad/s].
        admissible: H_i, the 6x6 projector on the tool velocities the agent can produce,
            row-major, 36 values.
        object_position: the agent's estimate of the object frame origin, world [m], 3.
        object_quaternion: its orientation, (x, y, z, w), world frame, 4.
        status: the agent's state.
        fault_code: 0 when no fault; otherwise the agent's own fault number.
        reason: a short text, at most 64 UTF-8 bytes (longer is cut).
    """

    tick: int
    time_s: float
    tool_velocity: Vec
    admissible: Vec
    object_position: Vec
    object_quaternion: Vec
    status: AgentStatus
    fault_code: int = 0
    reason: str = ""
    TYPE: ClassVar[MsgType] = MsgType.REPORT

    def __post_init__(self) -> None:
        _uint(self.tick, 64, "tick")
        _finite_scalar(self.time_s, "time_s")
        object.__setattr__(self, "tool_velocity", vec(self.tool_velocity, 6, "tool_velocity"))
        object.__setattr__(self, "admissible", vec(self.admissible, 36, "admissible"))
        object.__setattr__(self, "object_position", vec(self.object_position, 3, "position"))
        object.__setattr__(
            self, "object_quaternion", vec(self.object_quaternion, 4, "object_quaternion")
        )
        object.__setattr__(self, "status", AgentStatus(self.status))
        _uint(self.fault_code, 16, "fault_code")
        object.__setattr__(self, "reason", _text(self.reason, MAX_REASON_BYTES))

    @classmethod
    def from_arrays(
        cls,
        tick: int,
        time_s: float,
        tool_velocity: ArrayLike,
        admissible: ArrayLike,
        object_position: ArrayLike,
        object_quaternion: ArrayLike,
        status: AgentStatus,
        fault_code: int = 0,
        reason: str = "",
    ) -> AgentReport:
        """Build from numpy arrays (H as a 6x6 matrix); WireError on wrong sizes or NaN
        (``__post_init__`` flattens and checks every vector, once)."""
        return cls(
            tick,
            time_s,
            tool_velocity,  # type: ignore[arg-type]
            admissible,  # type: ignore[arg-type]
            object_position,  # type: ignore[arg-type]
            object_quaternion,  # type: ignore[arg-type]
            status,
            fault_code,
            reason,
        )

    def velocity_array(self) -> NDArray[np.float64]:
        """x_dot_t,i as a (6,) array [m/s, rad/s]."""
        return np.array(self.tool_velocity)

    def admissible_matrix(self) -> NDArray[np.float64]:
        """H_i as a (6, 6) array."""
        return np.array(self.admissible).reshape(6, 6)


@dataclass(frozen=True)
class CoordinatorCommand:
    """The coordinator's command to every agent of the group (sender id = coordinator id).

    Attributes:
        tick: the coordinator's base tick number.
        time_s: the coordinator's time of this command [s].
        action: the group action.
        stop: True when the agents must stop (fault or end of mission): velocity is zero.
        stop_code: 0, or the number of the fault that caused the stop.
        velocity: x_tilde, the feasible cooperative object velocity, 6 [m/s, rad/s].
        desired_velocity: x_dot_d, the desired object velocity of the mission, 6.
        reason: why it stops, at most 64 UTF-8 bytes (longer is cut).
    """

    tick: int
    time_s: float
    action: Action
    stop: bool
    velocity: Vec
    desired_velocity: Vec
    stop_code: int = 0
    reason: str = ""
    TYPE: ClassVar[MsgType] = MsgType.COMMAND

    def __post_init__(self) -> None:
        _uint(self.tick, 64, "tick")
        _finite_scalar(self.time_s, "time_s")
        object.__setattr__(self, "action", Action(self.action))
        object.__setattr__(self, "stop", bool(self.stop))
        object.__setattr__(self, "velocity", vec(self.velocity, 6, "velocity"))
        object.__setattr__(
            self, "desired_velocity", vec(self.desired_velocity, 6, "desired_velocity")
        )
        _uint(self.stop_code, 16, "stop_code")
        object.__setattr__(self, "reason", _text(self.reason, MAX_REASON_BYTES))

    def velocity_array(self) -> NDArray[np.float64]:
        """x_tilde as a (6,) array [m/s, rad/s]."""
        return np.array(self.velocity)


@dataclass(frozen=True)
class Heartbeat:
    """A liveness beat from either side.

    Attributes:
        tick: the sender's tick number.
        time_s: the sender's time [s].
        status: the sender's state (an :class:`AgentStatus` value for agents).
    """

    tick: int
    time_s: float
    status: int
    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT

    def __post_init__(self) -> None:
        _uint(self.tick, 64, "tick")
        _finite_scalar(self.time_s, "time_s")
        _uint(self.status, 8, "status")


Message = Union[Register, AgentReport, CoordinatorCommand, Heartbeat]  # noqa: UP007

_REGISTER = struct.Struct("<dB")
_REPORT = struct.Struct("<Qd6d36d3d4dBHB")
_COMMAND = struct.Struct("<QdBBH6d6dB")
_HEARTBEAT = struct.Struct("<QdB")


def _encode_text(text: str) -> bytes:
    return text.encode("utf-8")


def encode_payload(msg: Message) -> bytes:
    """The payload bytes of ``msg`` (no header, no tag)."""
    if isinstance(msg, Register):
        name = _encode_text(msg.name)
        return _REGISTER.pack(msg.base_rate_hz, len(name)) + name
    if isinstance(msg, AgentReport):
        reason = _encode_text(msg.reason)
        return (
            _REPORT.pack(
                msg.tick,
                msg.time_s,
                *msg.tool_velocity,
                *msg.admissible,
                *msg.object_position,
                *msg.object_quaternion,
                int(msg.status),
                msg.fault_code,
                len(reason),
            )
            + reason
        )
    if isinstance(msg, CoordinatorCommand):
        reason = _encode_text(msg.reason)
        return (
            _COMMAND.pack(
                msg.tick,
                msg.time_s,
                int(msg.action),
                int(msg.stop),
                msg.stop_code,
                *msg.velocity,
                *msg.desired_velocity,
                len(reason),
            )
            + reason
        )
    return _HEARTBEAT.pack(msg.tick, msg.time_s, msg.status)


def _split_text(payload: bytes, fixed: struct.Struct, limit: int) -> tuple[tuple[Any, ...], str]:
    """Unpack the fixed part and the trailing length-prefixed UTF-8 text."""
    if len(payload) < fixed.size:
        raise _drop(DropReason.BAD_LENGTH, f"payload {len(payload)} < {fixed.size} bytes")
    values = fixed.unpack_from(payload)
    n = int(values[-1])
    if n > limit or len(payload) != fixed.size + n:
        raise _drop(DropReason.BAD_LENGTH, f"text length {n} does not fit payload")
    try:
        text = payload[fixed.size :].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _drop(DropReason.BAD_VALUE, "text is not UTF-8") from exc
    return values[:-1], text


def _build(msg_type: MsgType, payload: bytes) -> Message:
    if msg_type is MsgType.REGISTER:
        (rate,), name = _split_text(payload, _REGISTER, MAX_NAME_BYTES)
        return Register(name, rate)
    if msg_type is MsgType.REPORT:
        v, reason = _split_text(payload, _REPORT, MAX_REASON_BYTES)
        return AgentReport(
            v[0],
            v[1],
            v[2:8],
            v[8:44],
            v[44:47],
            v[47:51],
            AgentStatus(v[51]),
            v[52],
            reason,
        )
    if msg_type is MsgType.COMMAND:
        v, reason = _split_text(payload, _COMMAND, MAX_REASON_BYTES)
        if v[3] not in (0, 1):
            raise _drop(DropReason.BAD_VALUE, f"stop flag {v[3]} is not 0 or 1")
        return CoordinatorCommand(
            v[0],
            v[1],
            Action(v[2]),
            bool(v[3]),
            v[5:11],
            v[11:17],
            v[4],
            reason,
        )
    if len(payload) != _HEARTBEAT.size:
        raise _drop(DropReason.BAD_LENGTH, f"heartbeat payload is {len(payload)} bytes")
    tick, time_s, status = _HEARTBEAT.unpack(payload)
    return Heartbeat(tick, time_s, status)


def decode_payload(msg_type: MsgType, payload: bytes) -> Message:
    """Parse a payload; PacketError (BAD_LENGTH, BAD_VALUE, NON_FINITE) when invalid."""
    try:
        return _build(msg_type, payload)
    except NonFiniteError as exc:
        raise _drop(DropReason.NON_FINITE, str(exc)) from exc
    except PacketError:
        raise
    except (WireError, ValueError) as exc:
        raise _drop(DropReason.BAD_VALUE, str(exc)) from exc


# --- sealing --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Header:
    """The authenticated header fields of a packet (see the module docstring)."""

    msg_type: MsgType
    key_id: int
    sender_id: int
    receiver_id: int
    session: int
    counter: int
    echo_session: int = 0
    echo_counter: int = 0


@dataclass(frozen=True)
class Packet:
    """A verified packet: who sent it to whom, in which session, and the message."""

    header: Header
    message: Message

    @property
    def sender_id(self) -> int:
        """The authenticated sender id."""
        return self.header.sender_id


KeyLookup = Mapping[int, Mapping[int, Key]]  # sender id -> key id -> key


def _tag(secret: bytes, signed: bytes) -> bytes:
    return hmac.new(secret, signed, hashlib.sha256).digest()[:TAG_SIZE]


def seal(msg: Message, key: Key, header: Header) -> bytes:
    """The signed packet bytes of ``msg`` (pure: the caller owns sessions and counters).

    ``header.msg_type`` and ``header.key_id`` are taken from ``msg`` and ``key``.
    """
    payload = encode_payload(msg)
    try:
        head = HEADER.pack(
            MAGIC,
            VERSION,
            int(msg.TYPE),
            key.key_id,
            _uint(header.sender_id, 16, "sender_id"),
            _uint(header.receiver_id, 16, "receiver_id"),
            len(payload),
            _uint(header.session, 64, "session"),
            _uint(header.counter, 64, "counter"),
            _uint(header.echo_session, 64, "echo_session"),
            _uint(header.echo_counter, 64, "echo_counter"),
        )
    except struct.error as exc:
        raise WireError(f"cannot pack header: {exc}") from exc
    return head + payload + _tag(key.secret, head + payload)


def unseal(data: bytes, keys: KeyLookup) -> Packet:
    """Check size, header and tag (under the claimed sender's key), then parse.

    PacketError when anything is wrong. No session state: youbot_hil.control.link.session adds the
    receiver, permission, freshness and replay checks.
    """
    fields = _open_header(data, keys)
    payload = data[HEADER_SIZE : len(data) - TAG_SIZE]
    try:
        msg_type = MsgType(data[3])
    except ValueError as exc:
        raise _drop(DropReason.BAD_TYPE, f"type {data[3]}", fields[1]) from exc
    header = Header(msg_type, *fields)
    try:
        message = decode_payload(msg_type, payload)
    except PacketError as exc:
        raise _drop(exc.reason, str(exc), header.sender_id) from exc
    return Packet(header, message)


def _open_header(data: bytes, keys: KeyLookup) -> tuple[int, int, int, int, int, int, int]:
    """Validate framing and tag; the header's fields after its type (not yet checked):
    key id, sender, receiver, session, counter, echo session, echo counter."""
    if len(data) > MAX_PACKET:
        raise _drop(DropReason.OVERSIZED, f"{len(data)} bytes > {MAX_PACKET}")
    if len(data) < HEADER_SIZE + TAG_SIZE:
        raise _drop(DropReason.TRUNCATED, f"{len(data)} bytes < {HEADER_SIZE + TAG_SIZE}")
    (magic, version, _type, key_id, sender, receiver, length,
     session, counter, echo_session, echo_counter) = HEADER.unpack_from(data)  # fmt: skip
    if magic != MAGIC:
        raise _drop(DropReason.BAD_MAGIC, f"magic {magic!r}")
    if version != VERSION:
        raise _drop(DropReason.BAD_VERSION, f"version {version}, this end speaks {VERSION}")
    expected = HEADER_SIZE + length + TAG_SIZE
    if len(data) != expected:
        reason = DropReason.TRUNCATED if len(data) < expected else DropReason.BAD_LENGTH
        raise _drop(reason, f"{len(data)} bytes, header says {expected}")
    pair = keys.get(sender)
    if pair is None:
        raise _drop(DropReason.UNKNOWN_SENDER, f"no key for sender {sender}")
    key = pair.get(key_id)
    if key is None:
        raise _drop(DropReason.UNKNOWN_KEY, f"sender {sender}: no key id {key_id}")
    if not hmac.compare_digest(_tag(key.secret, data[:-TAG_SIZE]), data[-TAG_SIZE:]):
        raise _drop(DropReason.BAD_TAG, f"tag mismatch from sender {sender}, key {key_id}")
    return key_id, sender, receiver, session, counter, echo_session, echo_counter


@dataclass
class WireStats:
    """Counters of a receiving end: accepted packets, drops per reason, sessions taken."""

    accepted: int = 0
    sessions: int = 0  # peer sessions accepted (first contact and every restart of a peer)
    oversized: int = 0
    truncated: int = 0
    bad_magic: int = 0
    bad_version: int = 0
    bad_length: int = 0
    unknown_sender: int = 0
    unknown_key: int = 0
    bad_tag: int = 0
    bad_type: int = 0
    misdirected: int = 0
    forbidden: int = 0
    unproven: int = 0
    stale: int = 0
    future: int = 0
    old_session: int = 0
    replayed: int = 0
    reordered: int = 0
    non_finite: int = 0
    bad_value: int = 0
    by_sender: dict[int, int] = field(default_factory=dict)  # drops of authenticated senders

    def count(self, reason: DropReason) -> int:
        """Drops counted for ``reason``."""
        value: int = getattr(self, reason.value)
        return value

    def add(self, reason: DropReason, sender_id: int | None) -> None:
        """Count one drop (and its sender when it was authenticated)."""
        setattr(self, reason.value, self.count(reason) + 1)
        if sender_id is not None:
            self.by_sender[sender_id] = self.by_sender.get(sender_id, 0) + 1

    @property
    def dropped(self) -> int:
        """All drops (the handshake's UNPROVEN packets included)."""
        return sum(self.count(r) for r in DropReason)

    def as_dict(self) -> dict[str, int]:
        """Flat counters for tables and JSON (``by_sender`` left out)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "by_sender"}
