"""The NatNet codec: exact bytes, round trips, and bad input never crashes."""

from __future__ import annotations

import random
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import NatNetDecodeError
from youbot_hil.mocap.natnet import (
    AnalogDevice,
    Asset,
    AssetMarker,
    AssetRigidBody,
    ConnectRequest,
    Empty,
    FrameOfData,
    LabeledMarker,
    MarkerSet,
    MarkerSetDescription,
    MessageId,
    ModelDefinitions,
    OtherDescription,
    Request,
    Response,
    RigidBody,
    RigidBodyDescription,
    RigidBodyMarker,
    ServerInfo,
    Skeleton,
    Version,
    decode_packet,
    encode_connect,
    encode_empty,
    encode_frame_packet,
    encode_model_definitions_packet,
    encode_response_code,
    encode_server_info,
    encode_text,
)

VERSIONS = [Version(3, 0), Version(3, 1), Version(4, 0), Version(4, 1)]


def one_body_frame() -> FrameOfData:
    body = RigidBody(7, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0.5, True)
    return FrameOfData(frame_number=5, rigid_bodies=(body,), timestamp=2.0, stamp_transmit=9)


def expected_one_body_bytes(version: Version) -> bytes:
    """The frame above built by hand, field by field, from the NatNet layout."""
    sized = version >= (4, 1)

    def section(count: int, body: bytes) -> bytes:
        head = struct.pack("<i", count)
        return head + (struct.pack("<i", len(body)) if sized else b"") + body

    rb = struct.pack("<i3f4ffH", 7, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.5, 1)
    payload = struct.pack("<i", 5)
    payload += section(0, b"") + section(0, b"") + section(1, rb) + section(0, b"")
    if sized:
        payload += section(0, b"")  # assets
    payload += section(0, b"") + section(0, b"") + section(0, b"")
    payload += struct.pack("<IIdQQQ", 0, 0, 2.0, 0, 0, 9)
    if version.major >= 4:
        payload += struct.pack("<II", 0, 0)
    payload += struct.pack("<Hi", 0, 0)
    return struct.pack("<HH", 7, len(payload)) + payload


@pytest.mark.parametrize("version", VERSIONS)
def test_frame_exact_bytes(version: Version) -> None:
    expected = expected_one_body_bytes(version)
    assert encode_frame_packet(one_body_frame(), version) == expected
    assert decode_packet(expected, version) == one_body_frame()


def test_41_sections_carry_byte_counts() -> None:
    data = encode_frame_packet(one_body_frame(), Version(4, 1))
    # frame number, marker sets (0, 0), unlabeled (0, 0), rigid bodies (1, 38)
    assert struct.unpack_from("<iiiiiii", data, 4) == (5, 0, 0, 0, 0, 1, 38)
    bad = bytearray(data)
    struct.pack_into("<i", bad, 4 + 24, 37)  # rigid body byte count off by one
    with pytest.raises(NatNetDecodeError, match="rigid bodies"):
        decode_packet(bytes(bad), Version(4, 1))


def test_server_info_exact_bytes() -> None:
    info = ServerInfo("Motive", Version(3, 1, 0, 0), Version(4, 1, 0, 0), 10_000_000, 1511)
    data = encode_server_info(info)
    name = b"Motive".ljust(256, b"\0")
    payload = name + bytes([3, 1, 0, 0, 4, 1, 0, 0]) + struct.pack("<QHB", 10_000_000, 1511, 0)
    payload += bytes(4)
    assert data == struct.pack("<HH", 1, len(payload)) + payload
    assert decode_packet(data) == info
    # the short form (name and versions only) decodes too
    short = struct.pack("<HH", 1, 264) + payload[:264]
    assert decode_packet(short) == ServerInfo("Motive", info.server_version, info.natnet_version)


def test_connect_both_layouts() -> None:
    assert encode_connect(ConnectRequest()) == b"\x00\x00\x05\x00Ping\x00"
    long = encode_connect(ConnectRequest(requested_version=Version(4, 1)))
    assert len(long) == 4 + 270 + 1 and long[4 + 265 : 4 + 269] == bytes([4, 1, 0, 0])
    assert decode_packet(long) == ConnectRequest("Ping", Version(4, 1, 0, 0))
    assert decode_packet(b"\x00\x00\x05\x00Ping\x00") == ConnectRequest("Ping")


def test_command_messages() -> None:
    # OptiTrack's sample sends size 0 plus a NUL; the natnet package sends size 1
    assert decode_packet(b"\x0a\x00\x00\x00\x00") == Empty(MessageId.KEEPALIVE)
    assert decode_packet(b"\x0a\x00\x01\x00\x00") == Empty(MessageId.KEEPALIVE)
    assert encode_empty(MessageId.REQUEST_MODELDEF) == b"\x04\x00\x00\x00\x00"
    assert decode_packet(encode_text(MessageId.REQUEST, "Bitstream,3.1")) == Request(
        "Bitstream,3.1"
    )
    assert decode_packet(encode_response_code(0)) == Response(code=0)
    assert decode_packet(encode_text(MessageId.RESPONSE, "Bitstream,4.1")) == Response(
        text="Bitstream,4.1"
    )


def test_model_definitions_exact_bytes_41() -> None:
    rb = RigidBodyDescription(3, "robot_a", -1, (0.0, 0.0, 0.0), (RigidBodyMarker((0.5, 0, 0)),))
    data = encode_model_definitions_packet(ModelDefinitions((rb,)), Version(4, 1))
    body = b"robot_a\0" + struct.pack("<ii3fi3fi", 3, -1, 0, 0, 0, 1, 0.5, 0, 0, 0) + b"\0"
    payload = struct.pack("<iii", 1, 1, len(body)) + body
    assert data == struct.pack("<HH", 5, len(payload)) + payload
    decoded = decode_packet(data, Version(4, 1))
    assert isinstance(decoded, ModelDefinitions)
    assert decoded.rigid_body_ids() == {"robot_a": 3}


@pytest.mark.parametrize("version", [Version(3, 0), Version(4, 0)])
def test_model_definitions_skip_other_types_before_41(version: Version) -> None:
    camera = OtherDescription(5, b"cam\0" + struct.pack("<7f", 1, 2, 3, 0, 0, 0, 1))
    device = OtherDescription(4, struct.pack("<i", 9) + b"dev\0sn\0" + struct.pack("<iii", 1, 2, 1))
    device = OtherDescription(4, device.body + b"ch0\0")
    rb = RigidBodyDescription(1, "b", 0, (1.0, 2.0, 3.0))
    defs = ModelDefinitions((camera, device, rb))
    assert decode_packet(encode_model_definitions_packet(defs, version), version) == defs


def test_unsupported_version_and_unknown_message() -> None:
    with pytest.raises(NatNetDecodeError, match="not supported"):
        decode_packet(encode_frame_packet(one_body_frame()), Version(2, 9))
    with pytest.raises(NatNetDecodeError, match="unknown message id 77"):
        decode_packet(b"\x4d\x00\x00\x00")


def test_truncated_and_oversized() -> None:
    data = encode_frame_packet(one_body_frame())
    for cut in range(len(data)):
        with pytest.raises(NatNetDecodeError):
            decode_packet(data[:cut])
    with pytest.raises(NatNetDecodeError, match="oversized"):
        decode_packet(data + b"\x01\x02")
    # a consistent header over a payload that ends early inside the frame
    short = struct.pack("<HH", 7, 20) + data[4:24]
    with pytest.raises(NatNetDecodeError, match="truncated"):
        decode_packet(short)


def test_huge_counts_are_refused_fast() -> None:
    payload = struct.pack("<ii", 1, 0x7FFFFFFF) + bytes(64)
    with pytest.raises(NatNetDecodeError, match="marker sets count"):
        decode_packet(struct.pack("<HH", 7, len(payload)) + payload, Version(3, 1))


def test_encode_refuses_unencodable_values() -> None:
    with pytest.raises(NatNetDecodeError, match="rigid body id"):
        encode_frame_packet(FrameOfData(1, (RigidBody(2**31, (0, 0, 0), (0, 0, 0, 1)),)))
    with pytest.raises(NatNetDecodeError, match="marker set name"):
        encode_frame_packet(FrameOfData(1, marker_sets=(MarkerSet("a\0b"),)))
    with pytest.raises(NatNetDecodeError, match="does not fit"):
        encode_frame_packet(FrameOfData(1, unlabeled_markers=((0.0, 0.0, 0.0),) * 6000))


# --- property tests ---------------------------------------------------------------------

f32 = st.floats(width=32, allow_nan=False)
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
vec3 = st.tuples(f32, f32, f32)
quat = st.tuples(f32, f32, f32, f32)
name = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=8)
small = {"max_size": 3}

rigid_bodies = st.builds(
    RigidBody, i32, vec3, quat, f32, st.booleans(), u16.map(lambda v: v & 0xFFFE)
)
marker_sets = st.builds(MarkerSet, name, st.lists(vec3, **small).map(tuple))
skeletons = st.builds(Skeleton, i32, st.lists(rigid_bodies, **small).map(tuple))
labeled = st.builds(LabeledMarker, i32, vec3, f32, u16, f32)
analog = st.builds(
    AnalogDevice, i32, st.lists(st.lists(f32, **small).map(tuple), **small).map(tuple)
)


@st.composite
def frames(draw: st.DrawFn, version: Version) -> FrameOfData:
    assets: tuple[Asset, ...] = ()
    if version >= (4, 1):
        asset = st.builds(
            Asset,
            i32,
            st.lists(st.builds(AssetRigidBody, i32, vec3, quat, f32, u16), **small).map(tuple),
            st.lists(st.builds(AssetMarker, i32, vec3, f32, u16, f32), **small).map(tuple),
        )
        assets = tuple(draw(st.lists(asset, **small)))
    four = version.major >= 4
    return FrameOfData(
        frame_number=draw(i32),
        rigid_bodies=tuple(draw(st.lists(rigid_bodies, max_size=5))),
        marker_sets=tuple(draw(st.lists(marker_sets, **small))),
        unlabeled_markers=tuple(draw(st.lists(vec3, **small))),
        skeletons=tuple(draw(st.lists(skeletons, **small))),
        assets=assets,
        labeled_markers=tuple(draw(st.lists(labeled, **small))),
        force_plates=tuple(draw(st.lists(analog, **small))),
        devices=tuple(draw(st.lists(analog, **small))),
        timecode=draw(u32),
        timecode_sub=draw(u32),
        timestamp=draw(st.floats(allow_nan=False)),
        stamp_camera_mid_exposure=draw(u64),
        stamp_data_received=draw(u64),
        stamp_transmit=draw(u64),
        precision_timestamp_sec=draw(u32) if four else 0,
        precision_timestamp_frac=draw(u32) if four else 0,
        params=draw(u16),
    )  # fmt: skip


@st.composite
def versioned_frames(draw: st.DrawFn) -> tuple[Version, FrameOfData]:
    version = draw(st.sampled_from(VERSIONS))
    return version, draw(frames(version))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(versioned_frames())
def test_frame_round_trip(case: tuple[Version, FrameOfData]) -> None:
    version, frame = case
    data = encode_frame_packet(frame, version)
    assert decode_packet(data, version) == frame
    assert encode_frame_packet(decode_packet(data, version), version) == data  # type: ignore[arg-type]


@st.composite
def versioned_defs(draw: st.DrawFn) -> tuple[Version, ModelDefinitions]:
    version = draw(st.sampled_from(VERSIONS))
    four = version.major >= 4
    marker = st.builds(RigidBodyMarker, vec3, i32, name if four else st.just(""))
    rb = st.builds(RigidBodyDescription, i32, name, i32, vec3, st.lists(marker, **small).map(tuple))
    ms = st.builds(MarkerSetDescription, name, st.lists(name, **small).map(tuple))
    items: list[st.SearchStrategy[object]] = [rb, ms]
    if version >= (4, 1):
        items.append(st.builds(OtherDescription, st.integers(2, 50), st.binary(max_size=20)))
    datasets = draw(st.lists(st.one_of(*items), max_size=4))
    return version, ModelDefinitions(tuple(datasets))  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(versioned_defs())
def test_model_definitions_round_trip(case: tuple[Version, ModelDefinitions]) -> None:
    version, defs = case
    data = encode_model_definitions_packet(defs, version)
    assert decode_packet(data, version) == defs


byte4 = st.tuples(*[st.integers(0, 255)] * 4)
server_infos = st.builds(
    ServerInfo,
    name.filter(lambda s: len(s.encode()) < 256),
    byte4.map(lambda t: Version(*t)),
    byte4.map(lambda t: Version(*t)),
    u64,
    u16,
    st.booleans(),
    byte4.map(lambda t: ".".join(map(str, t))),
)


@settings(max_examples=100, deadline=None)
@given(server_infos)
def test_server_info_round_trip(info: ServerInfo) -> None:
    assert decode_packet(encode_server_info(info)) == info


def _decode_or_error(data: bytes, version: Version) -> None:
    try:
        decode_packet(data, version)
    except NatNetDecodeError as exc:
        assert str(exc)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.sampled_from(VERSIONS))
def test_random_bytes_decode_or_clear_error(data: bytes, version: Version) -> None:
    _decode_or_error(data, version)


@settings(max_examples=200, deadline=None)
@given(versioned_frames(), st.data())
def test_mutated_frames_decode_or_clear_error(
    case: tuple[Version, FrameOfData], data: st.DataObject
) -> None:
    version, frame = case
    packet = bytearray(encode_frame_packet(frame, version))
    for _ in range(data.draw(st.integers(1, 4))):
        index = data.draw(st.integers(0, len(packet) - 1))
        packet[index] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(packet)))
    _decode_or_error(bytes(packet[:cut]), version)
    _decode_or_error(bytes(packet), version)


FUZZ_SECONDS = 3.0
FUZZ_COUNTS: dict[str, int] = {}


@pytest.mark.slow
def test_fuzz_bounded_run() -> None:
    """Mutate valid packets of every kind for a few seconds; only NatNetDecodeError may leave."""
    rng = random.Random(1234)
    seeds = [encode_frame_packet(one_body_frame(), v) for v in VERSIONS]
    seeds.append(encode_server_info(ServerInfo("Motive", Version(3, 1), Version(4, 1))))
    defs = ModelDefinitions(
        (RigidBodyDescription(1, "a", -1, (0, 0, 0), (RigidBodyMarker((1, 2, 3)),)),)
    )
    seeds += [encode_model_definitions_packet(defs, v) for v in VERSIONS]
    seeds.append(encode_connect(ConnectRequest(requested_version=Version(4, 1))))
    n = errors = 0
    deadline = time.monotonic() + FUZZ_SECONDS
    while time.monotonic() < deadline:
        packet = bytearray(rng.choice(seeds))
        for _ in range(rng.randint(1, 6)):
            packet[rng.randrange(len(packet))] = rng.randrange(256)
        if rng.random() < 0.3:
            packet = packet[: rng.randrange(len(packet) + 1)]
        try:
            decode_packet(bytes(packet), rng.choice(VERSIONS))
        except NatNetDecodeError:
            errors += 1
        n += 1
    FUZZ_COUNTS.update(packets=n, errors=errors)
    print(f"fuzz: {n} packets, {errors} rejected with NatNetDecodeError")
    assert n > 1000
    assert 0 < errors < n
