"""The agent/coordinator wire format: exact bytes, round trips, and every way to be dropped."""

from __future__ import annotations

import hashlib
import hmac
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.clock import VirtualClock
from youbot_hil.common.errors import AuthError, WireError
from youbot_hil.control.link.keys import Key, KeyRing
from youbot_hil.control.link.wire import (
    MAX_PACKET,
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    DropReason,
    Heartbeat,
    Message,
    MsgType,
    NonFiniteError,
    PacketAuthError,
    PacketError,
    Register,
    Signer,
    Verifier,
    encode_payload,
    seal,
    unseal,
)

KEY = Key(1, bytes(range(32)))
OTHER = Key(1, bytes(range(1, 33)))
KEYS = KeyRing([KEY])

# IEEE-754 little-endian doubles, written out by hand.
D = {
    0.0: "0000000000000000",
    0.5: "000000000000e03f",
    1.0: "000000000000f03f",
    -1.0: "000000000000f0bf",
    2.0: "0000000000000040",
    50.0: "0000000000004940",
}


def doubles(*values: float) -> bytes:
    return bytes.fromhex("".join(D[v] for v in values))


def tag(secret: bytes, data: bytes) -> bytes:
    return hmac.new(secret, data, hashlib.sha256).digest()[:16]


def report(tick: int = 1, velocity: float = 1.0, reason: str = "") -> AgentReport:
    return AgentReport.from_arrays(
        tick=tick,
        time_s=0.5,
        tool_velocity=[velocity, 0, 0, 0, 0, 0],
        admissible=np.eye(6),
        object_position=[1.0, 2.0, 0.5],
        object_quaternion=[0, 0, 0, 1],
        status=AgentStatus.ACTIVE,
        reason=reason,
    )


def raw_packet(payload: bytes, msg_type: int = 2, key: Key = KEY, counter: int = 1) -> bytes:
    """A correctly signed packet around any payload (to reach the parser behind the tag)."""
    header = struct.pack("<2sBBHHHQq", b"YH", 1, msg_type, key.key_id, 7, len(payload), counter, 0)
    return header + payload + tag(key.secret, header + payload)


# --- exact bytes ------------------------------------------------------------------------------
def test_heartbeat_packet_exact_bytes() -> None:
    data = seal(Heartbeat(1, 0.5, 2), KEY, sender_id=2, counter=3, timestamp_us=1_000_000)
    header = bytes.fromhex("59480104010002001100030000000000000040420f0000000000")
    payload = bytes.fromhex("0100000000000000") + doubles(0.5) + b"\x02"
    assert data == header + payload + tag(KEY.secret, header + payload)
    assert len(data) == 26 + 17 + 16


def test_register_payload_exact_bytes() -> None:
    assert encode_payload(Register("a1", 50.0)) == doubles(50.0) + b"\x02a1"


def test_report_payload_exact_bytes() -> None:
    eye = [1.0 if r == c else 0.0 for r in range(6) for c in range(6)]
    expected = (
        bytes.fromhex("0100000000000000")
        + doubles(0.5)
        + doubles(1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        + doubles(*eye)
        + doubles(1.0, 2.0, 0.5)
        + doubles(0.0, 0.0, 0.0, 1.0)
        + bytes.fromhex("02000002")
        + b"ok"
    )
    assert encode_payload(report(reason="ok")) == expected


def test_command_payload_exact_bytes() -> None:
    cmd = CoordinatorCommand(
        tick=2,
        time_s=1.0,
        action=Action.STOP,
        stop=True,
        velocity=(0.0,) * 6,
        desired_velocity=(-1.0, 0.0, 0.0, 0.0, 0.0, 2.0),
        stop_code=258,
        reason="lost",
    )
    expected = (
        bytes.fromhex("0200000000000000")
        + doubles(1.0)
        + bytes.fromhex("02010201")
        + doubles(*(0.0,) * 6)
        + doubles(-1.0, 0.0, 0.0, 0.0, 0.0, 2.0)
        + b"\x04lost"
    )
    assert encode_payload(cmd) == expected


# --- round trips ------------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
text = st.text(max_size=80)


def vectors(n: int) -> st.SearchStrategy[tuple[float, ...]]:
    return st.tuples(*[finite] * n)


messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(Register, text, finite),
    st.builds(
        AgentReport,
        st.integers(0, 2**64 - 1),
        finite,
        vectors(6),
        vectors(36),
        vectors(3),
        vectors(4),
        st.sampled_from(AgentStatus),
        st.integers(0, 0xFFFF),
        text,
    ),
    st.builds(
        CoordinatorCommand,
        st.integers(0, 2**64 - 1),
        finite,
        st.sampled_from(Action),
        st.booleans(),
        vectors(6),
        vectors(6),
        st.integers(0, 0xFFFF),
        text,
    ),
    st.builds(Heartbeat, st.integers(0, 2**64 - 1), finite, st.integers(0, 255)),
)


@settings(max_examples=200)
@given(messages, st.integers(0, 0xFFFF), st.integers(0, 2**64 - 1), st.integers(-(2**62), 2**62))
def test_seal_unseal_round_trip(msg: Message, sender: int, counter: int, ts: int) -> None:
    data = seal(msg, KEY, sender, counter, ts)
    assert len(data) <= MAX_PACKET
    packet = unseal(data, KEYS)
    assert packet.message == msg
    assert packet.header.msg_type is msg.TYPE
    assert (packet.sender_id, packet.header.counter, packet.header.timestamp_us) == (
        sender,
        counter,
        ts,
    )


def test_signer_verifier_round_trip() -> None:
    clock = VirtualClock(10.0)
    signer, verifier = Signer(KEY, 3, clock), Verifier(KEYS, clock)
    for tick in range(5):
        packet = verifier.check(signer.sign(report(tick)))
        assert packet.message == report(tick) and packet.sender_id == 3
        assert packet.header.counter == tick + 1
        clock.advance(0.02)
    assert verifier.stats.accepted == 5 and verifier.stats.dropped == 0


def test_long_reason_is_cut_on_a_character_boundary() -> None:
    r = report(reason="é" * 40)
    assert r.reason == "é" * 32
    assert unseal(seal(r, KEY, 1, 1, 0), KEYS).message == r


# --- parsers never crash ------------------------------------------------------------------------
@settings(max_examples=500)
@given(st.binary(max_size=1200))
def test_random_bytes_never_crash(data: bytes) -> None:
    try:
        packet = unseal(data, KEYS)
    except PacketError:
        return
    assert packet.message.TYPE is packet.header.msg_type  # (practically unreachable)


@settings(max_examples=500)
@given(st.integers(0, 255), st.binary(max_size=600))
def test_random_authentic_payloads_parse_or_drop(msg_type: int, payload: bytes) -> None:
    try:
        packet = unseal(raw_packet(payload, msg_type), KEYS)
    except PacketError as exc:
        assert exc.sender_id == 7  # authenticated: the sender is known
        assert exc.reason in {
            DropReason.BAD_TYPE,
            DropReason.BAD_LENGTH,
            DropReason.BAD_VALUE,
            DropReason.NON_FINITE,
        }
        return
    assert encode_payload(packet.message) == payload


@settings(max_examples=300)
@given(st.data())
def test_any_flipped_bit_is_dropped(data: st.DataObject) -> None:
    packet = bytearray(seal(report(), KEY, 1, 1, 0))
    bit = data.draw(st.integers(0, len(packet) * 8 - 1))
    packet[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(PacketError):
        unseal(bytes(packet), KEYS)


# --- drops are counted --------------------------------------------------------------------------
@pytest.fixture
def ends() -> tuple[VirtualClock, Signer, Verifier]:
    clock = VirtualClock(100.0)
    return clock, Signer(KEY, 5, clock), Verifier(KEYS, clock, window_s=1.0, future_s=0.5)


def dropped(verifier: Verifier, data: bytes, reason: DropReason) -> PacketError:
    before = verifier.stats.count(reason)
    assert verifier.accept(data) is None
    assert verifier.stats.count(reason) == before + 1
    with pytest.raises(PacketError) as info:
        verifier.check(data)
    assert info.value.reason is reason
    return info.value


def test_forged_tag_wrong_secret_and_unknown_key(
    ends: tuple[VirtualClock, Signer, Verifier],
) -> None:
    clock, _, verifier = ends
    forged = bytearray(Signer(KEY, 5, clock).sign(report()))
    forged[-1] ^= 0xFF
    exc = dropped(verifier, bytes(forged), DropReason.BAD_TAG)
    assert isinstance(exc, AuthError) and exc.sender_id is None
    dropped(verifier, Signer(OTHER, 5, clock).sign(report()), DropReason.BAD_TAG)
    dropped(verifier, Signer(Key(9, KEY.secret), 5, clock).sign(report()), DropReason.UNKNOWN_KEY)
    assert verifier.stats.accepted == 0 and verifier.stats.by_sender == {}


def test_replayed_and_reordered(ends: tuple[VirtualClock, Signer, Verifier]) -> None:
    _, signer, verifier = ends
    p1, p2, p3 = (signer.sign(report(i)) for i in range(3))
    assert verifier.accept(p1) is not None
    exc = dropped(verifier, p1, DropReason.REPLAYED)
    assert isinstance(exc, PacketAuthError) and exc.sender_id == 5
    assert verifier.accept(p3) is not None
    dropped(verifier, p2, DropReason.REORDERED)
    dropped(verifier, p1, DropReason.REPLAYED)
    dropped(verifier, p3, DropReason.REPLAYED)
    assert verifier.stats.accepted == 2


def test_backwards_timestamp_is_reordered(ends: tuple[VirtualClock, Signer, Verifier]) -> None:
    _, _, verifier = ends
    assert verifier.accept(seal(report(), KEY, 5, 1, 100_000_000)) is not None
    dropped(verifier, seal(report(), KEY, 5, 2, 99_999_000), DropReason.REORDERED)


def test_streams_are_per_sender_and_key(ends: tuple[VirtualClock, Signer, Verifier]) -> None:
    clock, signer, _ = ends
    verifier = Verifier(KeyRing([KEY, Key(2, OTHER.secret)]), clock)
    assert verifier.accept(signer.sign(report())) is not None
    assert verifier.accept(Signer(KEY, 6, clock).sign(report())) is not None
    assert verifier.accept(Signer(Key(2, OTHER.secret), 5, clock).sign(report())) is not None


def test_truncated_oversized_and_bad_length(ends: tuple[VirtualClock, Signer, Verifier]) -> None:
    _, signer, verifier = ends
    data = signer.sign(report())
    dropped(verifier, data[:-1], DropReason.TRUNCATED)
    dropped(verifier, data[:20], DropReason.TRUNCATED)
    dropped(verifier, b"", DropReason.TRUNCATED)
    dropped(verifier, data + bytes(MAX_PACKET), DropReason.OVERSIZED)
    dropped(verifier, data + b"\x00", DropReason.BAD_LENGTH)
    dropped(verifier, b"XX" + data[2:], DropReason.BAD_MAGIC)
    dropped(verifier, data[:2] + b"\x02" + data[3:], DropReason.BAD_VERSION)
    assert verifier.accept(data) is not None  # the intact packet still passes afterwards


def test_stale_and_future_timestamps(ends: tuple[VirtualClock, Signer, Verifier]) -> None:
    clock, signer, verifier = ends
    old = signer.sign(report())
    clock.advance(1.01)
    dropped(verifier, old, DropReason.STALE)
    ahead = Signer(KEY, 5, VirtualClock(clock.now() + 0.6)).sign(report())
    dropped(verifier, ahead, DropReason.FUTURE)
    assert verifier.accept(signer.sign(report())) is not None


def test_non_finite_payload_is_dropped_with_sender(
    ends: tuple[VirtualClock, Signer, Verifier],
) -> None:
    _, _, verifier = ends
    payload = bytearray(encode_payload(report()))
    payload[16:24] = struct.pack("<d", math.nan)
    data = raw_packet(bytes(payload), int(MsgType.REPORT))
    data = data[:18] + struct.pack("<q", 100_000_000) + data[26:-16]
    data += tag(KEY.secret, data)
    exc = dropped(verifier, data, DropReason.NON_FINITE)
    assert exc.sender_id == 7 and not isinstance(exc, AuthError)
    assert verifier.stats.by_sender == {7: 2}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_sender_refuses_non_finite(bad: float) -> None:
    with pytest.raises(NonFiniteError):
        report(velocity=bad)
    with pytest.raises(WireError):
        Heartbeat(1, bad, 0)


def test_sender_refuses_wrong_shapes() -> None:
    with pytest.raises(WireError, match="admissible"):
        AgentReport.from_arrays(
            1, 0.0, np.zeros(6), np.eye(5), np.zeros(3), [0, 0, 0, 1], AgentStatus.IDLE
        )
    with pytest.raises(WireError, match="tick"):
        Heartbeat(-1, 0.0, 0)


def test_restarted_sender_is_accepted_after_one_window(
    ends: tuple[VirtualClock, Signer, Verifier],
) -> None:
    clock, signer, verifier = ends
    for i in range(3):
        assert verifier.accept(signer.sign(report(i))) is not None
    dropped(verifier, Signer(KEY, 5, clock).sign(report()), DropReason.REPLAYED)
    clock.advance(1.5)
    assert verifier.accept(Signer(KEY, 5, clock).sign(report())) is not None
    assert verifier.stats.stream_resets == 1


def test_stats_dict_lists_every_reason(ends: tuple[VirtualClock, Signer, Verifier]) -> None:
    _, _, verifier = ends
    assert set(verifier.stats.as_dict()) == {r.value for r in DropReason} | {
        "accepted",
        "stream_resets",
    }
