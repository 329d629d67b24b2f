"""The struct CAN codec: exact bytes, equality with the shipped DBC (cantools), bad frames."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import FrameError
from youbot_hil.driver import can_codec as cc
from youbot_hil.driver.can_layout import (
    DLC,
    NODE_NAMES,
    MessageKind,
    budget,
    can_id,
    frame_bits,
    split_id,
)
from youbot_hil.driver.dbc import dbc_path, generate_dbc
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus, StatusFlag
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest, clear_timeout_flag

DB = cantools.database.load_file(str(dbc_path()))
NODES = st.sampled_from(sorted(NODE_NAMES))
I32 = st.integers(-(2**31), 2**31 - 1)
I16 = st.integers(-(2**15), 2**15 - 1)


def test_shipped_dbc_is_the_generated_one() -> None:
    assert dbc_path().read_text() == generate_dbc()
    assert len(DB.messages) == 7 * len(NODE_NAMES)


def test_exact_bytes() -> None:
    cmd = JointCommand(ControllerMode.VELOCITY, -745)
    assert cc.encode_command(5, cmd) == (0x105, b"\x17\xfd\xff\xff\x02")
    status = JointStatus(position=100000, current=-1200, velocity=2340, flags=0x10200)
    assert cc.encode_status(9, status) == (0x189, b"\xa0\x86\x01\x00\x24\x09\x50\xfb")
    assert cc.encode_flags(1, 0x10200) == (0x201, b"\x00\x02\x01\x00")
    assert cc.encode_mailbox_request(7, clear_timeout_flag()) == (0x607, b"\x05\x9e\x00\0\0\0\0")
    reply = MailboxReply(status=100, command=6, type=90, value=100)
    assert cc.encode_mailbox_reply(7, reply) == (0x587, b"\x64\x06\x5a\x00\x00\x00\x64")


def test_status_saturates_to_int16() -> None:
    _, data = cc.encode_status(5, JointStatus(0, current=40000, velocity=-40000, flags=0))
    frame = cc.decode_frame(0x185, data)
    assert frame == cc.StatusFrame(5, 0, -(2**15), 2**15 - 1)


@given(NODES, st.sampled_from(list(ControllerMode)), I32)
def test_command_equals_dbc(node: int, mode: ControllerMode, value: int) -> None:
    arb, data = cc.encode_command(node, JointCommand(mode, value))
    decoded = DB.decode_message(arb, data, decode_choices=False)
    assert decoded["Mode"] == int(mode)
    (name,) = [k for k in decoded if k != "Mode"]
    assert decoded[name] == value
    assert cc.decode_frame(arb, data) == cc.CommandFrame(node, JointCommand(mode, value))
    assert DB.encode_message(arb, decoded) == data


@given(NODES, I32, I16, I16)
def test_status_equals_dbc(node: int, pos: int, vel: int, cur: int) -> None:
    arb, data = cc.encode_status(node, JointStatus(pos, cur, vel, 0))
    d = DB.decode_message(arb, data)
    assert (d["PositionTicks"], d["VelocityRpm"], d["CurrentMilliamps"]) == (pos, vel, cur)
    assert cc.decode_frame(arb, data) == cc.StatusFrame(node, pos, vel, cur)


@given(NODES, st.integers(0, 2**32 - 1))
def test_flags_equal_dbc(node: int, flags: int) -> None:
    arb, data = cc.encode_flags(node, flags)
    d = DB.decode_message(arb, data)
    for flag in StatusFlag:
        name = "".join(p.capitalize() for p in str(flag.name).split("_"))
        assert d[name] == int(bool(flags & flag))
    assert DB.encode_message(arb, d) == data
    assert cc.decode_frame(arb, data) == cc.FlagsFrame(node, flags)


@given(NODES, I32, I32, I32, I32)
def test_extended_frames_equal_dbc(node: int, a: int, b: int, c: int, d: int) -> None:
    status = JointStatus(0, 0, 0, 0, target_position=a, target_velocity=b,
                         target_current=c, ramp_velocity=d)  # fmt: skip
    arb, data = cc.encode_targets(node, status)
    assert DB.decode_message(arb, data) == {"TargetPositionTicks": a, "TargetVelocityRpm": b}
    arb, data = cc.encode_ramp(node, status)
    assert DB.decode_message(arb, data) == {"TargetCurrentMilliamps": c, "RampVelocityRpm": d}


@given(NODES, st.integers(0, 255), st.integers(0, 255), st.integers(0, 255), I32)
def test_mailbox_equals_dbc(node: int, a: int, b: int, c: int, value: int) -> None:
    arb, data = cc.encode_mailbox_request(node, MailboxRequest(a, b, c, value))
    assert DB.decode_message(arb, data) == {"Command": a, "Type": b, "Motor": c, "Value": value}
    assert cc.decode_frame(arb, data) == cc.MailboxRequestFrame(
        node, MailboxRequest(a, b, c, value)
    )
    arb, data = cc.encode_mailbox_reply(node, MailboxReply(a, b, c, value))
    assert DB.decode_message(arb, data) == {"Status": a, "Command": b, "Type": c, "Value": value}


@settings(max_examples=500)
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_random_frames_decode_or_raise_frame_error(arb: int, data: bytes) -> None:
    try:
        frame = cc.decode_frame(arb, data)
    except FrameError as exc:
        assert str(exc)
    else:
        assert frame.node == arb & 0x7F


def test_bad_frames_have_clear_errors() -> None:
    with pytest.raises(FrameError, match="not in the youBot CAN mapping"):
        cc.decode_frame(0x7F0, b"")
    with pytest.raises(FrameError, match="STATUS frame 0x185 needs 8 bytes, got 3"):
        cc.decode_frame(0x185, b"abc")
    with pytest.raises(FrameError, match="unknown controller mode 5"):
        cc.decode_frame(0x105, b"\0\0\0\0\x05")


def test_frame_bits_and_budget() -> None:
    # 8 data bytes: 64 + 47 + floor(97 / 4) = 135 bits; 0 bytes: 47 + 8 = 55.
    assert frame_bits(8) == 135
    assert frame_bits(0) == 55
    assert can_id(MessageKind.STATUS, 9) == 0x189
    assert DLC[MessageKind.COMMAND] == 5
    arm, base = budget(5, 250.0), budget(4, 50.0)
    assert arm.load + base.load < 0.5  # the bus budget, both devices on one bus


def test_decode_routes_every_identifier_as_split_id_does() -> None:
    """The identifier table of the hot path is ``split_id`` (and ``DLC``) of each of the
    2048 11-bit identifiers; ``decode_fields`` refuses and accepts what ``decode_frame``
    does."""
    for arbitration_id in range(0x800):
        parsed = split_id(arbitration_id)
        route = cc._ROUTES.get(arbitration_id)
        assert (route is None) == (parsed is None)
        if parsed is None:
            with pytest.raises(FrameError, match="not in the youBot CAN mapping"):
                cc.decode_fields(arbitration_id, b"")
            continue
        kind, node = parsed
        assert route is not None and route[:3] == (kind, node, DLC[kind])
        with pytest.raises(FrameError, match=f"needs {DLC[kind]} bytes"):
            cc.decode_fields(arbitration_id, bytes(DLC[kind] + 1))
    with pytest.raises(FrameError, match="unknown controller mode 5"):
        cc.decode_fields(0x105, b"\0\0\0\0\x05")
