"""Little-endian readers and writers for NatNet packets, with errors that say where.

Every failure raises :class:`~youbot_hil.common.errors.NatNetDecodeError` (or its
:class:`NatNetEncodeError` subclass when building a packet) naming what was
being read, the byte offset and what was wrong. No ``struct.error``,
``IndexError`` or ``UnicodeDecodeError`` ever leaves this module.
"""

from __future__ import annotations

import struct
from typing import Any

from youbot_hil.common.errors import NatNetDecodeError

I16 = struct.Struct("<h")
U16 = struct.Struct("<H")
I32 = struct.Struct("<i")
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
F32 = struct.Struct("<f")
F64 = struct.Struct("<d")
VEC3 = struct.Struct("<3f")
QUAT = struct.Struct("<4f")
BYTES4 = struct.Struct("<4B")

#: Most items (every count of a packet summed: marker sets, markers, rigid bodies, names ...)
#: one packet may declare. A full 64 KB Motive frame of labeled markers holds ~2500; a
#: model definition of a few dozen assets a few hundred names. Counts beyond this are
#: refused before a single item is decoded (docs/mocap-trust.md: bounded decoding cost).
MAX_ITEMS = 4096
#: Longest name (without its NUL) read from a packet: MAX_NAMELENGTH of the NatNet SDK.
MAX_NAME = 256

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class NatNetEncodeError(NatNetDecodeError):
    """A value cannot be put on the NatNet wire (out of range, too long, NUL in a name)."""


class Reader:
    """Sequential reader over one packet payload; ``what`` names the packet in errors."""

    def __init__(
        self,
        data: bytes | memoryview,
        what: str,
        offset: int = 0,
        budget: list[int] | None = None,
    ) -> None:
        self._data = memoryview(data)
        self._base = offset
        self.pos = 0
        self.what = what
        #: items (markers, bodies, names ...) all counts of this packet may still declare;
        #: shared with sub-readers, so one packet's total is bounded before it is decoded.
        self._budget = budget if budget is not None else [MAX_ITEMS]

    @property
    def remaining(self) -> int:
        """Bytes left to read."""
        return len(self._data) - self.pos

    def fail(self, message: str) -> NatNetDecodeError:
        """An error naming the packet and the current offset."""
        return NatNetDecodeError(f"{self.what}: {message} (at byte {self._base + self.pos})")

    def need(self, size: int, field: str) -> None:
        """Raise if fewer than ``size`` bytes remain for ``field``."""
        if size > self.remaining:
            raise self.fail(f"truncated reading {field}: need {size} bytes, {self.remaining} left")

    def unpack(self, fmt: struct.Struct, field: str) -> tuple[Any, ...]:
        """Read one struct."""
        end = self.pos + fmt.size
        if end > len(self._data):  # need(), inlined: every field of every frame comes here
            self.need(fmt.size, field)
        values = fmt.unpack_from(self._data, self.pos)
        self.pos = end
        return values

    def i32(self, field: str) -> int:
        """A signed 32-bit integer."""
        value: int = self.unpack(I32, field)[0]
        return value

    def u16(self, field: str) -> int:
        """An unsigned 16-bit integer."""
        value: int = self.unpack(U16, field)[0]
        return value

    def i16(self, field: str) -> int:
        """A signed 16-bit integer."""
        value: int = self.unpack(I16, field)[0]
        return value

    def u32(self, field: str) -> int:
        """An unsigned 32-bit integer."""
        value: int = self.unpack(U32, field)[0]
        return value

    def u64(self, field: str) -> int:
        """An unsigned 64-bit integer."""
        value: int = self.unpack(U64, field)[0]
        return value

    def f32(self, field: str) -> float:
        """A 32-bit float."""
        value: float = self.unpack(F32, field)[0]
        return value

    def f64(self, field: str) -> float:
        """A 64-bit float."""
        value: float = self.unpack(F64, field)[0]
        return value

    def vec3(self, field: str) -> Vec3:
        """Three 32-bit floats."""
        x, y, z = self.unpack(VEC3, field)
        return (x, y, z)

    def quat(self, field: str) -> Quat:
        """Four 32-bit floats (qx, qy, qz, qw)."""
        x, y, z, w = self.unpack(QUAT, field)
        return (x, y, z, w)

    def count(self, field: str, min_item_size: int) -> int:
        """A non-negative int32 count whose items (>= ``min_item_size`` bytes each) can fit."""
        value = self.i32(field)
        if value < 0:
            raise self.fail(f"negative {field} {value}")
        if value * min_item_size > self.remaining:
            raise self.fail(
                f"{field} {value} needs at least {value * min_item_size} bytes, "
                f"{self.remaining} left"
            )
        if value > self._budget[0]:
            raise self.fail(
                f"{field} {value} exceeds what a Motive stream carries "
                f"(at most {MAX_ITEMS} items per packet)"
            )
        self._budget[0] -= value
        return value

    def cstring(self, field: str) -> str:
        """A NUL-terminated UTF-8 string of at most MAX_NAME bytes (the NatNet SDK's
        MAX_NAMELENGTH); only that much is searched, so a name costs O(MAX_NAME)."""
        end = bytes(self._data[self.pos : self.pos + MAX_NAME + 1]).find(b"\0")
        if end < 0:
            if self.remaining > MAX_NAME:
                raise self.fail(f"{field} is longer than {MAX_NAME} bytes")
            raise self.fail(f"truncated reading {field}: no NUL terminator")
        raw = bytes(self._data[self.pos : self.pos + end])
        text = _decode_utf8(raw, self, field)
        self.pos += end + 1
        return text

    def fixed_string(self, size: int, field: str) -> str:
        """A NUL-padded UTF-8 string in a fixed ``size``-byte field."""
        self.need(size, field)
        raw = bytes(self._data[self.pos : self.pos + size]).split(b"\0", 1)[0]
        text = _decode_utf8(raw, self, field)
        self.pos += size
        return text

    def raw(self, size: int, field: str) -> bytes:
        """``size`` bytes as they are."""
        self.need(size, field)
        out = bytes(self._data[self.pos : self.pos + size])
        self.pos += size
        return out

    def since(self, start: int) -> bytes:
        """The bytes read from offset ``start`` up to the current position."""
        return bytes(self._data[start : self.pos])

    def sub(self, size: int, field: str) -> Reader:
        """A reader over the next ``size`` bytes (consumed here)."""
        self.need(size, field)
        view = self._data[self.pos : self.pos + size]
        child = Reader(view, self.what, self._base + self.pos, self._budget)
        self.pos += size
        return child

    def expect_end(self, field: str) -> None:
        """Raise if bytes are left over."""
        if self.remaining:
            raise self.fail(f"{self.remaining} unexpected bytes after {field}")


def _decode_utf8(raw: bytes, reader: Reader, field: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise reader.fail(f"{field} is not UTF-8: {exc.reason}") from None


class Writer:
    """Appends little-endian fields to a growing payload; ``what`` names it in errors."""

    def __init__(self, what: str) -> None:
        self.buf = bytearray()
        self.what = what

    def fail(self, message: str) -> NatNetEncodeError:
        """An error naming the packet being built."""
        return NatNetEncodeError(f"{self.what}: {message}")

    def pack(self, fmt: struct.Struct, field: str, *values: Any) -> None:
        """Append one struct."""
        try:
            self.buf += fmt.pack(*values)
        except (struct.error, OverflowError, TypeError) as exc:
            raise self.fail(f"cannot encode {field}={values!r}: {exc}") from None

    def i32(self, value: int, field: str) -> None:
        """A signed 32-bit integer."""
        self.pack(I32, field, value)

    def u16(self, value: int, field: str) -> None:
        """An unsigned 16-bit integer."""
        self.pack(U16, field, value)

    def i16(self, value: int, field: str) -> None:
        """A signed 16-bit integer."""
        self.pack(I16, field, value)

    def u32(self, value: int, field: str) -> None:
        """An unsigned 32-bit integer."""
        self.pack(U32, field, value)

    def u64(self, value: int, field: str) -> None:
        """An unsigned 64-bit integer."""
        self.pack(U64, field, value)

    def f32(self, value: float, field: str) -> None:
        """A 32-bit float."""
        self.pack(F32, field, value)

    def f64(self, value: float, field: str) -> None:
        """A 64-bit float."""
        self.pack(F64, field, value)

    def vec3(self, value: Vec3, field: str) -> None:
        """Three 32-bit floats."""
        if len(value) != 3:
            raise self.fail(f"{field} needs 3 values, got {len(value)}")
        self.pack(VEC3, field, *value)

    def quat(self, value: Quat, field: str) -> None:
        """Four 32-bit floats (qx, qy, qz, qw)."""
        if len(value) != 4:
            raise self.fail(f"{field} needs 4 values, got {len(value)}")
        self.pack(QUAT, field, *value)

    def cstring(self, text: str, field: str) -> None:
        """A NUL-terminated UTF-8 string."""
        raw = text.encode("utf-8", errors="strict") if _is_encodable(text) else None
        if raw is None or b"\0" in raw:
            raise self.fail(f"{field} {text!r} is not a NUL-free UTF-8 string")
        self.buf += raw + b"\0"

    def fixed_string(self, text: str, size: int, field: str) -> None:
        """A UTF-8 string NUL-padded to ``size`` bytes (at most ``size - 1`` bytes of text)."""
        raw = text.encode("utf-8") if _is_encodable(text) else None
        if raw is None or b"\0" in raw or len(raw) >= size:
            raise self.fail(f"{field} {text!r} must be NUL-free UTF-8 under {size} bytes")
        self.buf += raw.ljust(size, b"\0")

    def raw(self, data: bytes) -> None:
        """Bytes as they are."""
        self.buf += data

    def sized_section(self, count: int, body: bytes, sized: bool, field: str) -> None:
        """A count, then (NatNet >= 4.1) the body's byte count, then the body."""
        self.i32(count, f"{field} count")
        if sized:
            self.i32(len(body), f"{field} byte count")
        self.buf += body


def _is_encodable(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True
