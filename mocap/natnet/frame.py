"""NAT_FRAMEOFDATA (message 7): one MoCap frame, both directions, NatNet 3.x and 4.x.

Layout (little-endian; counts are int32; from NatNet 4.1 on, every section count is
followed by an int32 byte count of that section's body):
prefix (frame number) | marker sets | legacy unlabeled markers | rigid bodies |
skeletons | assets (4.1+) | labeled markers | force plates | devices | suffix
(timecode, subframe, timestamp f64, three u64 hi-res stamps, precision timestamp
(4.x), params u16) | end-of-data tag (int32 0).

Positions are as Motive streams them (metres in the MoCap frame); quaternions are
(qx, qy, qz, qw).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from youbot_hil.mocap.natnet.version import Version, check_version, sized_sections
from youbot_hil.mocap.natnet.wire import Quat, Reader, Vec3, Writer

T = TypeVar("T")

RIGID_BODY_SIZE = 4 + 12 + 16 + 4 + 2
_RIGID_BODY = struct.Struct("<i3f4ffH")  # id, position, orientation, mean error, params
LABELED_MARKER_SIZE = 4 + 12 + 4 + 2 + 4
ASSET_RIGID_BODY_SIZE = 4 + 12 + 16 + 4 + 2
ASSET_MARKER_SIZE = 4 + 12 + 4 + 2 + 4
END_OF_DATA = 0


@dataclass(frozen=True)
class MarkerSet:
    """A named set of marker positions [m]."""

    name: str
    markers: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class RigidBody:
    """One rigid body in a frame.

    Attributes:
        id: Motive's streaming id.
        position: (x, y, z) [m] in the MoCap frame.
        orientation: (qx, qy, qz, qw) unit quaternion in the MoCap frame.
        mean_error: mean marker error [m].
        tracking_valid: bit 0 of the params word: the body was tracked in this frame.
        extra_params: the other bits of the params word (bit 0 cleared).
    """

    id: int
    position: Vec3
    orientation: Quat
    mean_error: float = 0.0
    tracking_valid: bool = True
    extra_params: int = 0

    @property
    def params(self) -> int:
        """The params word as it goes on the wire."""
        return (self.extra_params & 0xFFFE) | int(self.tracking_valid)


@dataclass(frozen=True)
class Skeleton:
    """A skeleton: an id and its bones as rigid bodies."""

    id: int
    rigid_bodies: tuple[RigidBody, ...] = ()


@dataclass(frozen=True)
class AssetRigidBody:
    """A rigid body inside an asset (NatNet 4.1+)."""

    id: int
    position: Vec3
    orientation: Quat
    mean_error: float = 0.0
    params: int = 0


@dataclass(frozen=True)
class AssetMarker:
    """A marker inside an asset (NatNet 4.1+): position [m], size [m], residual [m]."""

    id: int
    position: Vec3
    size: float = 0.0
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True)
class Asset:
    """An asset (NatNet 4.1+): its rigid bodies and markers."""

    id: int
    rigid_bodies: tuple[AssetRigidBody, ...] = ()
    markers: tuple[AssetMarker, ...] = ()


@dataclass(frozen=True)
class LabeledMarker:
    """A labeled marker: id (model id << 16 | marker id), position [m], size, residual."""

    id: int
    position: Vec3
    size: float = 0.0
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True)
class AnalogDevice:
    """A force plate or peripheral device: per channel, the samples of this frame."""

    id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class FrameOfData:
    """One NAT_FRAMEOFDATA message.

    Fields a stream version does not carry (assets before 4.1, precision
    timestamps before 4.0) are not written and decode as their defaults.

    Attributes:
        timestamp: Motive's frame time [s] since it started.
        stamp_camera_mid_exposure, stamp_data_received, stamp_transmit: hi-res clock
            ticks (frequency in the server info) of exposure, data arrival and transmit.
        params: bit 0 recording, bit 1 tracked models changed.
    """

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    marker_sets: tuple[MarkerSet, ...] = ()
    unlabeled_markers: tuple[Vec3, ...] = ()
    skeletons: tuple[Skeleton, ...] = ()
    assets: tuple[Asset, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[AnalogDevice, ...] = ()
    devices: tuple[AnalogDevice, ...] = ()
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0
    stamp_camera_mid_exposure: int = 0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp_sec: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0


# --- decoding -------------------------------------------------------------------------


def decode_frame(payload: bytes | memoryview, version: Version) -> FrameOfData:
    """Decode a frame payload (after the 4-byte header) streamed at ``version``.

    Raises NatNetDecodeError on truncated, inconsistent or unsupported input.
    Bytes after the end-of-data tag are tolerated (newer servers may append fields).
    """
    check_version(version)
    r = Reader(payload, f"NatNet {version.major}.{version.minor} frame")
    frame_number = r.i32("frame number")
    marker_sets = _section(r, version, "marker sets", 5, _read_marker_set)
    unlabeled = _section(r, version, "unlabeled markers", 12, lambda s: s.vec3("marker"))
    rigid_bodies = _section(r, version, "rigid bodies", RIGID_BODY_SIZE, _read_rigid_body)
    skeletons = _section(r, version, "skeletons", 8, _read_skeleton)
    assets: tuple[Asset, ...] = ()
    if version.at_least(4, 1):
        assets = _section(r, version, "assets", 12, _read_asset)
    labeled = _section(r, version, "labeled markers", LABELED_MARKER_SIZE, _read_labeled)
    plates = _section(r, version, "force plates", 8, _read_analog)
    devices = _section(r, version, "devices", 8, _read_analog)
    return _read_suffix(r, version, frame_number, marker_sets, unlabeled, rigid_bodies,
                        skeletons, assets, labeled, plates, devices)  # fmt: skip


def _section(
    r: Reader, version: Version, name: str, min_size: int, item: Callable[[Reader], T]
) -> tuple[T, ...]:
    if not sized_sections(version):
        count = r.count(f"{name} count", min_size)
        return tuple(item(r) for _ in range(count))
    count = r.count(f"{name} count", 0)
    size = r.i32(f"{name} byte count")
    if count == 0 and size == 0:  # most sections of a frame: nothing to read or check
        return ()
    if size < 0 or count * min_size > size:
        raise r.fail(f"{name}: byte count {size} cannot hold {count} items")
    body = r.sub(size, f"{name} section of {size} bytes")
    items = tuple(item(body) for _ in range(count))
    body.expect_end(f"{count} {name} (byte count {size} disagrees)")
    return items


def _read_marker_set(r: Reader) -> MarkerSet:
    name = r.cstring("marker set name")
    n = r.count("marker count", 12)
    return MarkerSet(name, tuple(r.vec3("marker") for _ in range(n)))


def _read_rigid_body(r: Reader) -> RigidBody:
    if r.remaining >= RIGID_BODY_SIZE:  # the whole body in one unpack (the same fields)
        body_id, x, y, z, qx, qy, qz, qw, error, params = r.unpack(_RIGID_BODY, "rigid body")
        return RigidBody(
            body_id, (x, y, z), (qx, qy, qz, qw), error, bool(params & 1), params & 0xFFFE
        )
    body_id = r.i32("rigid body id")  # truncated: the field-by-field reads name what is short
    position = r.vec3("rigid body position")
    orientation = r.quat("rigid body orientation")
    error = r.f32("rigid body mean error")
    params = r.u16("rigid body params")
    return RigidBody(body_id, position, orientation, error, bool(params & 1), params & 0xFFFE)


def _read_skeleton(r: Reader) -> Skeleton:
    skeleton_id = r.i32("skeleton id")
    n = r.count("skeleton bone count", RIGID_BODY_SIZE)
    return Skeleton(skeleton_id, tuple(_read_rigid_body(r) for _ in range(n)))


def _read_asset(r: Reader) -> Asset:
    asset_id = r.i32("asset id")
    n_rb = r.count("asset rigid body count", ASSET_RIGID_BODY_SIZE)
    bodies = tuple(
        AssetRigidBody(r.i32("asset rb id"), r.vec3("asset rb position"),
                       r.quat("asset rb orientation"), r.f32("asset rb error"),
                       r.u16("asset rb params"))
        for _ in range(n_rb)
    )  # fmt: skip
    n_m = r.count("asset marker count", ASSET_MARKER_SIZE)
    markers = tuple(
        AssetMarker(r.i32("asset marker id"), r.vec3("asset marker position"),
                    r.f32("asset marker size"), r.u16("asset marker params"),
                    r.f32("asset marker residual"))
        for _ in range(n_m)
    )  # fmt: skip
    return Asset(asset_id, bodies, markers)


def _read_labeled(r: Reader) -> LabeledMarker:
    return LabeledMarker(
        r.i32("labeled marker id"),
        r.vec3("labeled marker position"),
        r.f32("labeled marker size"),
        r.u16("labeled marker params"),
        r.f32("labeled marker residual"),
    )


def _read_analog(r: Reader) -> AnalogDevice:
    device_id = r.i32("device id")
    n_channels = r.count("channel count", 4)
    channels = []
    for _ in range(n_channels):
        n_samples = r.count("channel sample count", 4)
        channels.append(tuple(r.f32("channel sample") for _ in range(n_samples)))
    return AnalogDevice(device_id, tuple(channels))


def _read_suffix(
    r: Reader,
    version: Version,
    frame_number: int,
    marker_sets: tuple[MarkerSet, ...],
    unlabeled: tuple[Vec3, ...],
    rigid_bodies: tuple[RigidBody, ...],
    skeletons: tuple[Skeleton, ...],
    assets: tuple[Asset, ...],
    labeled: tuple[LabeledMarker, ...],
    plates: tuple[AnalogDevice, ...],
    devices: tuple[AnalogDevice, ...],
) -> FrameOfData:
    timecode = r.u32("timecode")
    timecode_sub = r.u32("timecode subframe")
    timestamp = r.f64("timestamp")
    mid = r.u64("mid-exposure stamp")
    received = r.u64("received stamp")
    transmit = r.u64("transmit stamp")
    prec_sec = prec_frac = 0
    if version.major >= 4:
        prec_sec, prec_frac = r.u32("precision timestamp"), r.u32("precision fraction")
    params = r.u16("frame params")
    if r.remaining >= 4:
        r.i32("end-of-data tag")
    elif r.remaining:
        raise r.fail(f"{r.remaining} stray bytes after the frame params")
    return FrameOfData(frame_number, rigid_bodies, marker_sets, unlabeled, skeletons, assets,
                       labeled, plates, devices, timecode, timecode_sub, timestamp, mid,
                       received, transmit, prec_sec, prec_frac, params)  # fmt: skip


# --- encoding -------------------------------------------------------------------------


def encode_frame(frame: FrameOfData, version: Version) -> bytes:
    """The payload (without header) of ``frame`` at stream ``version``.

    Raises NatNetEncodeError for values that do not fit their wire fields.
    """
    check_version(version)
    w = Writer(f"NatNet {version.major}.{version.minor} frame {frame.frame_number}")
    sized = sized_sections(version)
    w.i32(frame.frame_number, "frame number")
    _write_section(w, frame.marker_sets, _write_marker_set, sized, "marker sets")
    _write_section(w, frame.unlabeled_markers, lambda s, m: s.vec3(m, "marker"), sized,
                   "unlabeled markers")  # fmt: skip
    _write_section(w, frame.rigid_bodies, _write_rigid_body, sized, "rigid bodies")
    _write_section(w, frame.skeletons, _write_skeleton, sized, "skeletons")
    if version.at_least(4, 1):
        _write_section(w, frame.assets, _write_asset, sized, "assets")
    _write_section(w, frame.labeled_markers, _write_labeled, sized, "labeled markers")
    _write_section(w, frame.force_plates, _write_analog, sized, "force plates")
    _write_section(w, frame.devices, _write_analog, sized, "devices")
    _write_suffix(w, frame, version)
    return bytes(w.buf)


def _write_section(
    w: Writer, items: tuple[T, ...], item: Callable[[Writer, T], None], sized: bool, name: str
) -> None:
    body = Writer(f"{w.what} {name}")
    for element in items:
        item(body, element)
    w.sized_section(len(items), bytes(body.buf), sized, name)


def _write_marker_set(w: Writer, marker_set: MarkerSet) -> None:
    w.cstring(marker_set.name, "marker set name")
    w.i32(len(marker_set.markers), "marker count")
    for marker in marker_set.markers:
        w.vec3(marker, "marker")


def _write_rigid_body(w: Writer, body: RigidBody) -> None:
    w.i32(body.id, "rigid body id")
    w.vec3(body.position, "rigid body position")
    w.quat(body.orientation, "rigid body orientation")
    w.f32(body.mean_error, "rigid body mean error")
    w.u16(body.params, "rigid body params")


def _write_skeleton(w: Writer, skeleton: Skeleton) -> None:
    w.i32(skeleton.id, "skeleton id")
    w.i32(len(skeleton.rigid_bodies), "skeleton bone count")
    for bone in skeleton.rigid_bodies:
        _write_rigid_body(w, bone)


def _write_asset(w: Writer, asset: Asset) -> None:
    w.i32(asset.id, "asset id")
    w.i32(len(asset.rigid_bodies), "asset rigid body count")
    for rb in asset.rigid_bodies:
        w.i32(rb.id, "asset rb id")
        w.vec3(rb.position, "asset rb position")
        w.quat(rb.orientation, "asset rb orientation")
        w.f32(rb.mean_error, "asset rb error")
        w.u16(rb.params, "asset rb params")
    w.i32(len(asset.markers), "asset marker count")
    for marker in asset.markers:
        w.i32(marker.id, "asset marker id")
        w.vec3(marker.position, "asset marker position")
        w.f32(marker.size, "asset marker size")
        w.u16(marker.params, "asset marker params")
        w.f32(marker.residual, "asset marker residual")


def _write_labeled(w: Writer, marker: LabeledMarker) -> None:
    w.i32(marker.id, "labeled marker id")
    w.vec3(marker.position, "labeled marker position")
    w.f32(marker.size, "labeled marker size")
    w.u16(marker.params, "labeled marker params")
    w.f32(marker.residual, "labeled marker residual")


def _write_analog(w: Writer, device: AnalogDevice) -> None:
    w.i32(device.id, "device id")
    w.i32(len(device.channels), "channel count")
    for channel in device.channels:
        w.i32(len(channel), "channel sample count")
        for sample in channel:
            w.f32(sample, "channel sample")


def _write_suffix(w: Writer, frame: FrameOfData, version: Version) -> None:
    w.u32(frame.timecode, "timecode")
    w.u32(frame.timecode_sub, "timecode subframe")
    w.f64(frame.timestamp, "timestamp")
    w.u64(frame.stamp_camera_mid_exposure, "mid-exposure stamp")
    w.u64(frame.stamp_data_received, "received stamp")
    w.u64(frame.stamp_transmit, "transmit stamp")
    if version.major >= 4:
        w.u32(frame.precision_timestamp_sec, "precision timestamp")
        w.u32(frame.precision_timestamp_frac, "precision fraction")
    w.u16(frame.params, "frame params")
    w.i32(END_OF_DATA, "end-of-data tag")
