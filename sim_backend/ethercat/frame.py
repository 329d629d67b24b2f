"""EtherCAT frames and datagrams (ETG.1000.4): a pure codec, and the offsets the hot path uses.

An EtherCAT frame is an Ethernet II frame with ethertype 0x88A4 whose payload starts with a
2-byte header (``length`` bits 0-10, ``type`` bits 12-15, type 1 = datagrams) followed by
datagrams. Each datagram (little-endian):

====== ===== =================================================================
offset bytes field
====== ===== =================================================================
0      1     command (:class:`Command`)
1      1     index (the master's frame/buffer number, returned unchanged)
2      4     address: ADP (position or station address) u16 + ADO (register) u16,
             or one u32 logical address for LRD/LWR/LRW
6      2     length bits 0-10, circulating bit 14, "more datagrams follow" bit 15
8      2     interrupt (IRQ) field
10     n     data
10+n   2     working counter
====== ===== =================================================================

:func:`encode_frame` / :func:`decode_frame` are the reference codec (tests, tools).
:func:`scan` is what the emulator runs per frame: it checks the structure once and returns
the datagram offsets, without creating an object per datagram.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from enum import IntEnum
from typing import NamedTuple

from youbot_hil.common.errors import FrameError

ETHERTYPE_ECAT = 0x88A4
ETH_HEADER_SIZE = 14
ECAT_HEADER_SIZE = 2
DATAGRAM_HEADER_SIZE = 10
WKC_SIZE = 2
MAX_DATA = 0x07FF  # 11-bit length field
ECAT_TYPE_DATAGRAMS = 1
ETH_MIN_FRAME = 60  # without FCS
_MORE = 0x8000
_CIRCULATING = 0x4000
_LENGTH_MASK = 0x07FF

_ETH = struct.Struct("!6s6sH")
_ECAT = struct.Struct("<H")
_DG = struct.Struct("<BBIHH")
_WKC = struct.Struct("<H")


class Command(IntEnum):
    """EtherCAT datagram commands."""

    NOP = 0
    APRD = 1
    APWR = 2
    APRW = 3
    FPRD = 4
    FPWR = 5
    FPRW = 6
    BRD = 7
    BWR = 8
    BRW = 9
    LRD = 10
    LWR = 11
    LRW = 12
    ARMW = 13
    FRMW = 14


class Datagram(NamedTuple):
    """One datagram.

    Attributes:
        command: the command (a :class:`Command` value).
        idx: the master's index byte (datagram "index").
        address: 32-bit address: ``adp | ado << 16`` for physical commands, the logical
            address for LRD/LWR/LRW.
        data: the data bytes (at most 2047).
        wkc: working counter.
        irq: the interrupt field.
        circulating: the circulating-frame bit.
    """

    command: int
    idx: int
    address: int
    data: bytes
    wkc: int = 0
    irq: int = 0
    circulating: bool = False

    @property
    def adp(self) -> int:
        """Position (auto-increment) or station address: the low 16 bits."""
        return self.address & 0xFFFF

    @property
    def ado(self) -> int:
        """Register offset in the slave: the high 16 bits."""
        return self.address >> 16

    @classmethod
    def physical(cls, command: int, idx: int, adp: int, ado: int, data: bytes,
                 wkc: int = 0) -> Datagram:  # fmt: skip
        """A datagram addressed by position/station ``adp`` and register ``ado``."""
        return cls(command, idx, (adp & 0xFFFF) | (ado & 0xFFFF) << 16, data, wkc)


class MacHeader(NamedTuple):
    """The Ethernet header of a frame (MAC addresses as 6 bytes)."""

    destination: bytes
    source: bytes


def encode_datagrams(datagrams: Sequence[Datagram]) -> bytes:
    """The EtherCAT payload (2-byte header + datagrams) for ``datagrams``.

    Raises:
        FrameError: no datagram, a field out of range, or more than 2047 bytes in all.
    """
    if not datagrams:
        raise FrameError("an EtherCAT frame needs at least one datagram")
    parts = []
    last = len(datagrams) - 1
    for i, d in enumerate(datagrams):
        _check_datagram(d)
        flags = len(d.data) | (_MORE if i < last else 0) | (_CIRCULATING if d.circulating else 0)
        parts.append(_DG.pack(d.command, d.idx, d.address, flags, d.irq))
        parts.append(bytes(d.data))
        parts.append(_WKC.pack(d.wkc))
    body = b"".join(parts)
    if len(body) > MAX_DATA:
        raise FrameError(f"EtherCAT payload of {len(body)} bytes exceeds {MAX_DATA}")
    return _ECAT.pack(len(body) | ECAT_TYPE_DATAGRAMS << 12) + body


def _check_datagram(d: Datagram) -> None:
    if not (0 <= d.command <= 0xFF and 0 <= d.idx <= 0xFF and 0 <= d.irq <= 0xFFFF):
        raise FrameError(f"datagram command/index/irq out of range: {d.command}/{d.idx}/{d.irq}")
    if not (0 <= d.address <= 0xFFFFFFFF and 0 <= d.wkc <= 0xFFFF):
        raise FrameError(f"datagram address {d.address:#x} or wkc {d.wkc} out of range")
    if len(d.data) > MAX_DATA:
        raise FrameError(f"datagram data of {len(d.data)} bytes exceeds {MAX_DATA}")


def decode_datagrams(payload: bytes) -> list[Datagram]:
    """Parse an EtherCAT payload (from its 2-byte header on); FrameError when malformed."""
    view = memoryview(payload)
    return [
        Datagram(cmd, idx, addr, bytes(view[off + 10 : off + 10 + n]), wkc, irq, circ)
        for off, cmd, idx, addr, n, irq, circ, wkc in _walk(view, 0, len(view))
    ]


def _walk(
    buf: memoryview | bytes | bytearray, start: int, end: int
) -> list[tuple[int, int, int, int, int, int, bool, int]]:
    if end - start < ECAT_HEADER_SIZE:
        raise FrameError(f"EtherCAT payload of {end - start} bytes has no header")
    (header,) = _ECAT.unpack_from(buf, start)
    length, kind = header & _LENGTH_MASK, header >> 12
    if kind != ECAT_TYPE_DATAGRAMS:
        raise FrameError(f"EtherCAT header type {kind}, only 1 (datagrams) is handled")
    stop = start + ECAT_HEADER_SIZE + length
    if stop > end:
        raise FrameError(f"EtherCAT header says {length} bytes, only {end - start - 2} present")
    out = []
    off = start + ECAT_HEADER_SIZE
    more = True
    while more:
        if off + DATAGRAM_HEADER_SIZE + WKC_SIZE > stop:
            raise FrameError(f"datagram at byte {off - start} runs past the frame length")
        cmd, idx, addr, flags, irq = _DG.unpack_from(buf, off)
        n = flags & _LENGTH_MASK
        if off + DATAGRAM_HEADER_SIZE + n + WKC_SIZE > stop:
            raise FrameError(f"datagram at byte {off - start} with {n} data bytes runs past "
                             f"the frame length {length}")  # fmt: skip
        (wkc,) = _WKC.unpack_from(buf, off + DATAGRAM_HEADER_SIZE + n)
        out.append((off, cmd, idx, addr, n, irq, bool(flags & _CIRCULATING), wkc))
        off += DATAGRAM_HEADER_SIZE + n + WKC_SIZE
        more = bool(flags & _MORE)
    return out


def encode_frame(header: MacHeader, datagrams: Sequence[Datagram], pad: bool = True) -> bytes:
    """A whole Ethernet frame (no FCS), padded to 60 bytes when ``pad``."""
    if len(header.destination) != 6 or len(header.source) != 6:
        raise FrameError("MAC addresses are 6 bytes")
    frame = (_ETH.pack(header.destination, header.source, ETHERTYPE_ECAT)
             + encode_datagrams(datagrams))  # fmt: skip
    return frame.ljust(ETH_MIN_FRAME, b"\0") if pad else frame


def decode_frame(frame: bytes) -> tuple[MacHeader, list[Datagram]]:
    """Parse a whole Ethernet frame; FrameError when it is not a valid EtherCAT frame."""
    if len(frame) < ETH_HEADER_SIZE + ECAT_HEADER_SIZE:
        raise FrameError(f"frame of {len(frame)} bytes is too short for EtherCAT")
    dst, src, ethertype = _ETH.unpack_from(frame)
    if ethertype != ETHERTYPE_ECAT:
        raise FrameError(f"ethertype 0x{ethertype:04x} is not EtherCAT (0x88a4)")
    return MacHeader(dst, src), decode_datagrams(bytes(frame[ETH_HEADER_SIZE:]))


class Slot(NamedTuple):
    """Where one datagram sits in a frame buffer (the hot path's view of a datagram).

    Attributes:
        offset: byte offset of the datagram header in the buffer.
        command: the command byte.
        address: the 32-bit address field.
        length: number of data bytes (data start at ``offset + 10``).
    """

    offset: int
    command: int
    address: int
    length: int


def scan(buf: bytes | bytearray | memoryview, size: int) -> list[Slot]:
    """Check a received Ethernet frame and locate its datagrams.

    Raises:
        FrameError: too short, not EtherCAT, or a length that does not fit.
    """
    if size < ETH_HEADER_SIZE + ECAT_HEADER_SIZE + DATAGRAM_HEADER_SIZE + WKC_SIZE:
        raise FrameError(f"frame of {size} bytes is too short for an EtherCAT datagram")
    if buf[12] != 0x88 or buf[13] != 0xA4:
        raise FrameError(f"ethertype 0x{buf[12]:02x}{buf[13]:02x} is not EtherCAT (0x88a4)")
    return [Slot(off, cmd, addr, n) for off, cmd, _i, addr, n, _q, _c, _w in
            _walk(buf, ETH_HEADER_SIZE, size)]  # fmt: skip
