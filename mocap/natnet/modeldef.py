"""NAT_MODELDEF (message 5): data descriptions, both directions.

Payload: dataset count (int32), then per dataset its type (int32), from NatNet 4.1
on its byte count (int32), then its body. Rigid bodies (type 1) and marker sets
(type 0) are decoded; other types (skeleton 2, force plate 3, device 4, camera 5,
asset 6) are kept as raw bytes so that a round trip is exact. Before 4.1 their
length is found by walking their layout.
"""

from __future__ import annotations

from dataclasses import dataclass

from youbot_hil.mocap.natnet.version import Version, check_version, sized_sections
from youbot_hil.mocap.natnet.wire import Quat, Reader, Vec3, Writer

MARKER_SET, RIGID_BODY, SKELETON, FORCE_PLATE, DEVICE, CAMERA, ASSET = range(7)


@dataclass(frozen=True)
class RigidBodyMarker:
    """A marker of a rigid body description: offset [m], active label, name (4.0+)."""

    position: Vec3
    active_label: int = 0
    name: str = ""


@dataclass(frozen=True)
class RigidBodyDescription:
    """A rigid body as Motive describes it: streaming id, name, parent, pivot offset [m].

    ``orientation`` is only carried from NatNet 4.2 on.
    """

    id: int
    name: str
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarker, ...] = ()
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class MarkerSetDescription:
    """A marker set: its name and its marker names."""

    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class OtherDescription:
    """A description this codec does not interpret, kept byte for byte."""

    type: int
    body: bytes


Description = RigidBodyDescription | MarkerSetDescription | OtherDescription


@dataclass(frozen=True)
class ModelDefinitions:
    """All datasets of one NAT_MODELDEF, in wire order."""

    datasets: tuple[Description, ...] = ()

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """The rigid body descriptions."""
        return tuple(d for d in self.datasets if isinstance(d, RigidBodyDescription))

    def rigid_body_ids(self) -> dict[str, int]:
        """Rigid body name -> streaming id."""
        return {d.name: d.id for d in self.rigid_bodies}


def decode_model_definitions(payload: bytes | memoryview, version: Version) -> ModelDefinitions:
    """Decode a NAT_MODELDEF payload streamed at ``version``."""
    check_version(version)
    r = Reader(payload, f"NatNet {version.major}.{version.minor} model definitions")
    count = r.count("dataset count", 4)
    datasets = tuple(_read_dataset(r, version) for _ in range(count))
    return ModelDefinitions(datasets)


def _read_dataset(r: Reader, version: Version) -> Description:
    kind = r.i32("dataset type")
    if sized_sections(version):
        size = r.i32("dataset byte count")
        if size < 0:
            raise r.fail(f"negative dataset byte count {size}")
        body = r.sub(size, f"dataset of type {kind}")
        if kind in (MARKER_SET, RIGID_BODY):
            item = _read_known(body, kind, version)
            body.expect_end(f"dataset of type {kind} (byte count {size} disagrees)")
            return item
        return OtherDescription(kind, body.raw(size, "dataset body"))
    if kind in (MARKER_SET, RIGID_BODY):
        return _read_known(r, kind, version)
    start = r.pos
    _skip_other(r, kind, version)
    return OtherDescription(kind, r.since(start))


def _read_known(r: Reader, kind: int, version: Version) -> Description:
    if kind == MARKER_SET:
        name = r.cstring("marker set name")
        n = r.count("marker name count", 1)
        return MarkerSetDescription(name, tuple(r.cstring("marker name") for _ in range(n)))
    return _read_rigid_body(r, version)


def _read_rigid_body(r: Reader, version: Version) -> RigidBodyDescription:
    name = r.cstring("rigid body name")
    body_id = r.i32("rigid body id")
    parent = r.i32("parent id")
    offset = r.vec3("pivot offset")
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    if version.at_least(4, 2):
        orientation = r.quat("orientation")
    n = r.count("marker count", 16)
    positions = [r.vec3("marker offset") for _ in range(n)]
    labels = [r.i32("marker active label") for _ in range(n)]
    names = [r.cstring("marker name") if version.major >= 4 else "" for _ in range(n)]
    markers = tuple(
        RigidBodyMarker(p, a, m) for p, a, m in zip(positions, labels, names, strict=True)
    )
    return RigidBodyDescription(body_id, name, parent, offset, markers, orientation)


def _skip_other(r: Reader, kind: int, version: Version) -> None:
    """Walk a description of another type (only needed before NatNet 4.1)."""
    if kind == SKELETON:
        r.cstring("skeleton name")
        r.i32("skeleton id")
        for _ in range(r.count("bone count", 24)):
            _read_rigid_body(r, version)
    elif kind == FORCE_PLATE:
        r.i32("plate id")
        r.cstring("plate serial")
        r.need(4 * (2 + 3 + 144 + 12) + 8, "plate geometry")
        r.pos += 4 * (2 + 3 + 144 + 12) + 8
        for _ in range(r.count("plate channel count", 1)):
            r.cstring("plate channel name")
    elif kind == DEVICE:
        r.i32("device id")
        r.cstring("device name")
        r.cstring("device serial")
        r.need(8, "device types")
        r.pos += 8
        for _ in range(r.count("device channel count", 1)):
            r.cstring("device channel name")
    elif kind == CAMERA:
        r.cstring("camera name")
        r.need(28, "camera pose")
        r.pos += 28
    else:
        raise r.fail(f"unknown dataset type {kind} without a byte count")


def encode_model_definitions(defs: ModelDefinitions, version: Version) -> bytes:
    """The NAT_MODELDEF payload of ``defs`` at stream ``version``."""
    check_version(version)
    w = Writer(f"NatNet {version.major}.{version.minor} model definitions")
    w.i32(len(defs.datasets), "dataset count")
    for item in defs.datasets:
        body = Writer(w.what)
        kind = _write_dataset(body, item, version)
        w.i32(kind, "dataset type")
        if sized_sections(version):
            w.i32(len(body.buf), "dataset byte count")
        w.raw(bytes(body.buf))
    return bytes(w.buf)


def _write_dataset(w: Writer, item: Description, version: Version) -> int:
    if isinstance(item, MarkerSetDescription):
        w.cstring(item.name, "marker set name")
        w.i32(len(item.marker_names), "marker name count")
        for name in item.marker_names:
            w.cstring(name, "marker name")
        return MARKER_SET
    if isinstance(item, RigidBodyDescription):
        _write_rigid_body(w, item, version)
        return RIGID_BODY
    w.raw(item.body)
    return item.type


def _write_rigid_body(w: Writer, rb: RigidBodyDescription, version: Version) -> None:
    w.cstring(rb.name, "rigid body name")
    w.i32(rb.id, "rigid body id")
    w.i32(rb.parent_id, "parent id")
    w.vec3(rb.offset, "pivot offset")
    if version.at_least(4, 2):
        w.quat(rb.orientation, "orientation")
    w.i32(len(rb.markers), "marker count")
    for marker in rb.markers:
        w.vec3(marker.position, "marker offset")
    for marker in rb.markers:
        w.i32(marker.active_label, "marker active label")
    if version.major >= 4:
        for marker in rb.markers:
            w.cstring(marker.name, "marker name")
