"""The agent/coordinator wire format: versioned, signed, little-endian binary packets.

One codec shared by the agents and the coordinator (ARCHITECTURE.md). A packet is::

    header (26 bytes) | payload (payload_len bytes) | tag (16 bytes)

Header, ``struct`` format ``<2sBBHHHQq``:

    ====== ===== ==================================================================
    offset bytes field
    ====== ===== ==================================================================
    0      2     magic ``b"YH"``
    2      1     version (:data:`VERSION` = 1)
    3      1     message type (:class:`MsgType`)
    4      2     key id (which shared secret signed it)
    6      2     sender id (coordinator 0 by convention, agents 1..)
    8      2     payload length [bytes]
    10     8     counter: strictly increasing per (sender, key) stream, u64
    18     8     timestamp: the sender's clock [us], i64
    ====== ===== ==================================================================

Tag: the first 16 bytes of HMAC-SHA256(secret, header + payload).

Receiving (:class:`Verifier`) follows MAVLink 2's signing rules with HMAC-SHA256: a packet is
dropped, counted per reason in :class:`WireStats` and never returned when it is oversized
(> :data:`MAX_PACKET` bytes), truncated, malformed, signed with an unknown key id, carries a
bad tag, a counter not above the last accepted one of its stream (replayed or reordered), a
timestamp behind the last accepted one, or a timestamp lagging the receiver's clock by more
than the replay window (default 1 s; MAVLink uses 60 s) or ahead of it by more than the
future window. NaN/inf in a payload is dropped too. Sender and receiver clocks must share a
time base: one VirtualClock in lockstep, ``time.monotonic`` (system-wide) for processes on
one machine, a synchronised clock (PTP/NTP) across machines.

A sender that restarts with its counter at 1 is accepted again once its new timestamps are
more than one replay window past the last accepted packet of the old run: no captured packet
of the old run can satisfy that and still pass the window check.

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

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import AuthError, WireError
from youbot_hil.control.link.keys import Key

MAGIC = b"YH"
VERSION = 1
HEADER = struct.Struct("<2sBBHHHQq")
HEADER_SIZE = HEADER.size
TAG_SIZE = 16
MAX_PACKET = 1024
MAX_REASON_BYTES = 64
MAX_NAME_BYTES = 32
COUNTER_MAX = (1 << 64) - 1
_REPLAY_BITS = 64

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
    UNKNOWN_KEY = "unknown_key"
    BAD_TAG = "bad_tag"
    BAD_TYPE = "bad_type"
    REPLAYED = "replayed"
    REORDERED = "reordered"
    STALE = "stale"
    FUTURE = "future"
    NON_FINITE = "non_finite"
    BAD_VALUE = "bad_value"


_AUTH_REASONS = frozenset(
    {
        DropReason.UNKNOWN_KEY,
        DropReason.BAD_TAG,
        DropReason.REPLAYED,
        DropReason.REORDERED,
        DropReason.STALE,
        DropReason.FUTURE,
    }
)


class PacketError(WireError):
    """A packet was refused. ``sender_id`` is set only when its tag was verified."""

    def __init__(self, reason: DropReason, detail: str, sender_id: int | None = None) -> None:
        self.reason = reason
        self.sender_id = sender_id
        super().__init__(f"{reason.value}: {detail}")


class PacketAuthError(PacketError, AuthError):
    """A packet failed authentication, replay or timestamp checks."""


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
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name}: NaN or inf in {arr.tolist()}")
    return tuple(float(v) for v in arr)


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
        """Build from numpy arrays (H as a 6x6 matrix); WireError on wrong sizes or NaN."""
        return cls(
            tick,
            time_s,
            vec(tool_velocity, 6, "tool_velocity"),
            vec(admissible, 36, "admissible"),
            vec(object_position, 3, "object_position"),
            vec(object_quaternion, 4, "object_quaternion"),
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
    """The authenticated header fields of a packet."""

    msg_type: MsgType
    key_id: int
    sender_id: int
    counter: int
    timestamp_us: int


@dataclass(frozen=True)
class Packet:
    """A verified packet: who sent it, when, and the message."""

    header: Header
    message: Message

    @property
    def sender_id(self) -> int:
        """The authenticated sender id."""
        return self.header.sender_id


def _tag(secret: bytes, signed: bytes) -> bytes:
    return hmac.new(secret, signed, hashlib.sha256).digest()[:TAG_SIZE]


def seal(msg: Message, key: Key, sender_id: int, counter: int, timestamp_us: int) -> bytes:
    """The signed packet bytes of ``msg`` (pure: the caller owns counter and time)."""
    payload = encode_payload(msg)
    try:
        header = HEADER.pack(
            MAGIC,
            VERSION,
            int(msg.TYPE),
            key.key_id,
            _uint(sender_id, 16, "sender_id"),
            len(payload),
            _uint(counter, 64, "counter"),
            timestamp_us,
        )
    except struct.error as exc:
        raise WireError(f"cannot pack header: {exc} (timestamp {timestamp_us} us)") from exc
    return header + payload + _tag(key.secret, header + payload)


def unseal(data: bytes, keys: Mapping[int, Key]) -> Packet:
    """Check size, header and tag, then parse; PacketError when anything is wrong.

    No replay state: :class:`Verifier` adds the counter and timestamp checks.
    """
    header = _open_header(data, keys)
    payload = data[HEADER_SIZE : len(data) - TAG_SIZE]
    try:
        msg_type = MsgType(data[3])
    except ValueError as exc:
        raise _drop(DropReason.BAD_TYPE, f"type {data[3]}", header.sender_id) from exc
    header = Header(msg_type, header.key_id, header.sender_id, header.counter, header.timestamp_us)
    try:
        message = decode_payload(msg_type, payload)
    except PacketError as exc:
        raise _drop(exc.reason, str(exc), header.sender_id) from exc
    return Packet(header, message)


def _open_header(data: bytes, keys: Mapping[int, Key]) -> Header:
    """Validate framing and tag; the header with msg_type not yet checked."""
    if len(data) > MAX_PACKET:
        raise _drop(DropReason.OVERSIZED, f"{len(data)} bytes > {MAX_PACKET}")
    if len(data) < HEADER_SIZE + TAG_SIZE:
        raise _drop(DropReason.TRUNCATED, f"{len(data)} bytes < {HEADER_SIZE + TAG_SIZE}")
    magic, version, _type, key_id, sender, length, counter, ts = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise _drop(DropReason.BAD_MAGIC, f"magic {magic!r}")
    if version != VERSION:
        raise _drop(DropReason.BAD_VERSION, f"version {version}, this end speaks {VERSION}")
    expected = HEADER_SIZE + length + TAG_SIZE
    if len(data) != expected:
        reason = DropReason.TRUNCATED if len(data) < expected else DropReason.BAD_LENGTH
        raise _drop(reason, f"{len(data)} bytes, header says {expected}")
    key = keys.get(key_id)
    if key is None:
        raise _drop(DropReason.UNKNOWN_KEY, f"key id {key_id}")
    if not hmac.compare_digest(_tag(key.secret, data[:-TAG_SIZE]), data[-TAG_SIZE:]):
        raise _drop(DropReason.BAD_TAG, f"tag mismatch from sender {sender}, key {key_id}")
    return Header(MsgType.HEARTBEAT, key_id, sender, counter, ts)


# --- stateful ends ----------------------------------------------------------------------------
def _to_us(t: float) -> int:
    return round(t * 1e6)


class Signer:
    """Signs outgoing messages of one sender: a counter per packet, the clock's timestamp."""

    def __init__(self, key: Key, sender_id: int, clock: Clock, counter_start: int = 1) -> None:
        self.key = key
        self.sender_id = _uint(sender_id, 16, "sender_id")
        self._clock = clock
        self._counter = _uint(counter_start, 64, "counter_start")
        self._last_us = -(1 << 63)

    def sign(self, msg: Message) -> bytes:
        """The signed bytes of ``msg``; WireError if the message is invalid."""
        if self._counter > COUNTER_MAX:
            raise WireError("counter exhausted: generate a new key")
        ts = max(self._last_us, _to_us(self._clock.now()))
        data = seal(msg, self.key, self.sender_id, self._counter, ts)
        self._counter += 1
        self._last_us = ts
        return data


@dataclass
class WireStats:
    """Counters of a receiving end: accepted packets and drops per reason."""

    accepted: int = 0
    stream_resets: int = 0
    oversized: int = 0
    truncated: int = 0
    bad_magic: int = 0
    bad_version: int = 0
    bad_length: int = 0
    unknown_key: int = 0
    bad_tag: int = 0
    bad_type: int = 0
    replayed: int = 0
    reordered: int = 0
    stale: int = 0
    future: int = 0
    non_finite: int = 0
    bad_value: int = 0
    by_sender: dict[int, int] = field(default_factory=dict)  # drops of authenticated senders

    def count(self, reason: DropReason) -> int:
        """Drops counted for ``reason``."""
        value: int = getattr(self, reason.value)
        return value

    @property
    def dropped(self) -> int:
        """All drops."""
        return sum(self.count(r) for r in DropReason)

    def as_dict(self) -> dict[str, int]:
        """Flat counters for tables and JSON (``by_sender`` left out)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "by_sender"}


@dataclass
class _Stream:
    counter: int
    timestamp_us: int
    seen: int  # bit d set: counter - d was accepted


class Verifier:
    """Receives packets: authentication, replay window, timestamps, parsing; counts drops.

    Args:
        keys: the accepted keys by id.
        clock: the local clock [s]; must share the senders' time base.
        window_s: largest accepted lag of a timestamp behind local time [s].
        future_s: largest accepted lead of a timestamp ahead of local time [s].
    """

    def __init__(
        self, keys: Mapping[int, Key], clock: Clock, window_s: float = 1.0, future_s: float = 1.0
    ) -> None:
        if not (window_s > 0 and future_s >= 0):
            raise WireError(f"replay windows must be positive, got {window_s}, {future_s}")
        self._keys = keys
        self._clock = clock
        self._window_us = _to_us(window_s)
        self._future_us = _to_us(future_s)
        self._streams: dict[tuple[int, int], _Stream] = {}
        self.stats = WireStats()

    def check(self, data: bytes) -> Packet:
        """The verified packet; PacketError (counted) when refused."""
        try:
            packet = unseal(bytes(data), self._keys)
            self._check_fresh(packet.header)
        except PacketError as exc:
            self._count(exc)
            raise
        self.stats.accepted += 1
        return packet

    def accept(self, data: bytes) -> Packet | None:
        """The verified packet, or None when dropped (and counted)."""
        try:
            return self.check(data)
        except PacketError:
            return None

    def _count(self, exc: PacketError) -> None:
        setattr(self.stats, exc.reason.value, self.stats.count(exc.reason) + 1)
        if exc.sender_id is not None:
            by = self.stats.by_sender
            by[exc.sender_id] = by.get(exc.sender_id, 0) + 1

    def _check_fresh(self, h: Header) -> None:
        lag = _to_us(self._clock.now()) - h.timestamp_us
        if lag > self._window_us:
            raise _drop(DropReason.STALE, f"timestamp {lag} us behind", h.sender_id)
        if -lag > self._future_us:
            raise _drop(DropReason.FUTURE, f"timestamp {-lag} us ahead", h.sender_id)
        key = (h.sender_id, h.key_id)
        st = self._streams.get(key)
        if st is None:
            self._streams[key] = _Stream(h.counter, h.timestamp_us, 1)
        elif h.counter > st.counter:
            if h.timestamp_us < st.timestamp_us:
                raise _drop(DropReason.REORDERED, "timestamp went backwards", h.sender_id)
            shift = h.counter - st.counter
            seen = ((st.seen << shift) | 1) & ((1 << _REPLAY_BITS) - 1) if shift < 64 else 1
            self._streams[key] = _Stream(h.counter, h.timestamp_us, seen)
        elif h.timestamp_us > st.timestamp_us + self._window_us:
            self.stats.stream_resets += 1  # the sender restarted its counter
            self._streams[key] = _Stream(h.counter, h.timestamp_us, 1)
        else:
            raise self._old(st, h)

    @staticmethod
    def _old(st: _Stream, h: Header) -> PacketError:
        diff = st.counter - h.counter
        if diff >= _REPLAY_BITS or (st.seen >> diff) & 1:
            return _drop(DropReason.REPLAYED, f"counter {h.counter} seen", h.sender_id)
        return _drop(DropReason.REORDERED, f"counter {h.counter} < {st.counter}", h.sender_id)
