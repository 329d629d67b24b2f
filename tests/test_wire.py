"""The agent/coordinator wire format: exact bytes, round trips, parsers that never crash.

The stateful checks (receiver, permissions, freshness, sessions, replay) are tests/test_session.py.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import AuthError, WireError
from youbot_hil.control.link.keys import Key
from youbot_hil.control.link.wire import (
    HEADER_SIZE,
    MAX_PACKET,
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    DropReason,
    Header,
    Heartbeat,
    Message,
    MsgType,
    NonFiniteError,
    PacketError,
    Register,
    WireStats,
    encode_payload,
    seal,
    unseal,
)

KEY = Key(1, bytes(range(32)))
OTHER = Key(1, bytes(range(1, 33)))
KEYS = {7: {1: KEY}, 1: {1: KEY}, 2: {1: KEY}}  # sender id -> key id -> key


def hdr(sender: int = 1, receiver: int = 0, counter: int = 1) -> Header:
    return Header(MsgType.HEARTBEAT, 1, sender, receiver, 0x1111, counter, 0x2222, 5)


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
    header = struct.pack(
        "<2sBBHHHHQQQQ", b"YH", 2, msg_type, key.key_id, 7, 0, len(payload), 9, counter, 0, 0
    )
    return header + payload + tag(key.secret, header + payload)


# --- exact bytes ------------------------------------------------------------------------------
def test_heartbeat_packet_exact_bytes() -> None:
    h = Header(
        MsgType.HEARTBEAT,
        key_id=1,
        sender_id=2,
        receiver_id=0,
        session=0x0123456789ABCDEF,
        counter=3,
        echo_session=0xFEDCBA9876543210,
        echo_counter=0x0102,
    )
    data = seal(Heartbeat(1, 0.5, 2), KEY, h)
    header = bytes.fromhex(
        "5948"  # magic "YH"
        "02"  # version 2
        "04"  # type HEARTBEAT
        "0100"  # key id 1
        "0200"  # sender 2
        "0000"  # receiver 0 (the coordinator)
        "1100"  # payload 17 bytes
        "efcdab8967452301"  # session
        "0300000000000000"  # counter 3
        "1032547698badcfe"  # echo session
        "0201000000000000"  # echo counter 0x0102
    )
    payload = bytes.fromhex("0100000000000000") + doubles(0.5) + b"\x02"
    assert data == header + payload + tag(KEY.secret, header + payload)
    assert HEADER_SIZE == 44 and len(data) == 44 + 17 + 16
    assert unseal(data, KEYS).header == h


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


u16 = st.integers(0, 0xFFFF)
u64 = st.integers(0, 2**64 - 1)


@settings(max_examples=200)
@given(messages, u16, u16, u16, st.tuples(u64, u64, u64, u64))
def test_seal_unseal_round_trip(
    msg: Message, key_id: int, sender: int, receiver: int, ids: tuple[int, int, int, int]
) -> None:
    key = Key(key_id, KEY.secret)
    h = Header(msg.TYPE, key_id, sender, receiver, *ids)
    data = seal(msg, key, h)
    assert len(data) <= MAX_PACKET
    packet = unseal(data, {sender: {key_id: key}})
    assert packet.message == msg and packet.header == h and packet.sender_id == sender


def test_sender_and_key_select_the_secret() -> None:
    data = seal(report(), KEY, hdr(sender=2))
    assert unseal(data, {2: {1: KEY}}).sender_id == 2
    for keys, reason in (
        ({1: {1: KEY}}, DropReason.UNKNOWN_SENDER),
        ({2: {3: KEY}}, DropReason.UNKNOWN_KEY),
        ({2: {1: OTHER}}, DropReason.BAD_TAG),
    ):
        with pytest.raises(PacketError) as info:
            unseal(data, keys)
        assert info.value.reason is reason and isinstance(info.value, AuthError)
        assert info.value.sender_id is None  # not authenticated: no sender to blame


def test_framing_errors() -> None:
    data = seal(report(), KEY, hdr())
    for bad, reason in (
        (data[:-1], DropReason.TRUNCATED),
        (data[:20], DropReason.TRUNCATED),
        (b"", DropReason.TRUNCATED),
        (data + bytes(MAX_PACKET), DropReason.OVERSIZED),
        (data + b"\x00", DropReason.BAD_LENGTH),
        (b"XX" + data[2:], DropReason.BAD_MAGIC),
        (data[:2] + b"\x01" + data[3:], DropReason.BAD_VERSION),
    ):
        with pytest.raises(PacketError) as info:
            unseal(bad, KEYS)
        assert info.value.reason is reason


def test_long_reason_is_cut_on_a_character_boundary() -> None:
    r = report(reason="é" * 40)
    assert r.reason == "é" * 32
    assert unseal(seal(r, KEY, hdr()), KEYS).message == r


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
    packet = bytearray(seal(report(), KEY, hdr()))
    bit = data.draw(st.integers(0, len(packet) * 8 - 1))
    packet[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(PacketError):
        unseal(bytes(packet), KEYS)


# --- content errors are blamed on the authenticated sender --------------------------------------
def test_non_finite_payload_is_dropped_with_sender() -> None:
    payload = bytearray(encode_payload(report()))
    payload[16:24] = struct.pack("<d", math.nan)
    with pytest.raises(PacketError) as info:
        unseal(raw_packet(bytes(payload), int(MsgType.REPORT)), KEYS)
    assert info.value.reason is DropReason.NON_FINITE and info.value.sender_id == 7
    assert not isinstance(info.value, AuthError)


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


def test_stats_dict_lists_every_reason() -> None:
    assert set(WireStats().as_dict()) == {r.value for r in DropReason} | {"accepted", "sessions"}
