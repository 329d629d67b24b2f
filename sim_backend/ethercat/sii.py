"""The SII EEPROM image of an emulated slave, laid out as ETG.1000.6 / ETG.2010 define it.

Word addresses (16-bit words) of the fixed part, as SOEM reads them:

======= =================================================
0x0000  ESC configuration area (PDI control, alias, ...)
0x0008  vendor id (u32)        0x000A product code (u32)
0x000C  revision (u32)         0x000E serial number (u32)
0x0018  standard receive mailbox (master -> slave) offset, size
0x001A  standard send mailbox (slave -> master) offset, size
0x001C  supported mailbox protocols (bit 2 = CoE, ...)
0x003E  EEPROM size [KiBit - 1]; 0x003F version
0x0040  categories: type u16, size in words u16, data ...; type 0xFFFF ends
======= =================================================

Categories written here: strings (10), general (30), FMMU (40), SyncManager (41),
TxPDO (50, the slave's inputs) and RxPDO (51, its outputs). SOEM takes the slave's name from
string 1, the mailbox from the fixed words, the sync managers from category 41 and the
process-data sizes from the bit lengths of the PDO entries (``ecx_siiPDO``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from youbot_hil.common.errors import ConfigError

CAT_STRINGS = 10
CAT_GENERAL = 30
CAT_FMMU = 40
CAT_SM = 41
CAT_TXPDO = 50
CAT_RXPDO = 51
CAT_END = 0xFFFF
SII_START_WORD = 0x0040

FMMU_OUTPUTS = 1
FMMU_INPUTS = 2
FMMU_MBX_STATE = 3

SM_TYPE_MBX_OUT = 1  # master -> slave mailbox
SM_TYPE_MBX_IN = 2  # slave -> master mailbox
SM_TYPE_OUTPUTS = 3
SM_TYPE_INPUTS = 4


@dataclass(frozen=True, slots=True)
class SyncManagerSpec:
    """One sync manager as the SII describes it.

    Attributes:
        start: physical start address in the ESC.
        length: length [bytes].
        control: control register byte (mode and direction, watchdog).
        kind: SM_TYPE_*.
    """

    start: int
    length: int
    control: int
    kind: int


@dataclass(frozen=True, slots=True)
class PdoEntry:
    """One mapped object: index, subindex, ETG data type code and bit length."""

    index: int
    subindex: int
    data_type: int
    bits: int


@dataclass(frozen=True, slots=True)
class Pdo:
    """A PDO: its index, the sync manager that carries it, its entries."""

    index: int
    sm: int
    entries: tuple[PdoEntry, ...]

    @property
    def bits(self) -> int:
        """Total bit length."""
        return sum(e.bits for e in self.entries)


@dataclass(frozen=True, slots=True)
class Identity:
    """What a slave's SII says about it.

    Attributes:
        name: device name (string 1, what ``pysoem`` shows as ``slave.name``).
        vendor: vendor id.
        product: product code.
        revision: revision number.
        serial: serial number.
        mailbox: (rx offset, rx size, tx offset, tx size) of the standard mailbox, or None.
        mailbox_protocols: the protocol bits of word 0x001C (0: none of the standard ones).
        sync_managers: the SyncManager category.
        rx_pdos: outputs (master -> slave).
        tx_pdos: inputs (slave -> master).
    """

    name: str
    vendor: int
    product: int
    revision: int
    serial: int
    mailbox: tuple[int, int, int, int] | None = None
    mailbox_protocols: int = 0
    sync_managers: tuple[SyncManagerSpec, ...] = ()
    rx_pdos: tuple[Pdo, ...] = ()
    tx_pdos: tuple[Pdo, ...] = ()
    extra_strings: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > 40 or not self.name.isascii():
            raise ConfigError(f"SII name {self.name!r}: 1..40 ASCII characters")
        for v in (self.vendor, self.product, self.revision, self.serial):
            if not 0 <= v <= 0xFFFFFFFF:
                raise ConfigError(f"SII identity value {v!r} is not a u32")

    @property
    def output_bytes(self) -> int:
        """Output process data size [bytes]."""
        return (sum(p.bits for p in self.rx_pdos) + 7) // 8

    @property
    def input_bytes(self) -> int:
        """Input process data size [bytes]."""
        return (sum(p.bits for p in self.tx_pdos) + 7) // 8


def _category(kind: int, data: bytes) -> bytes:
    if len(data) % 2:
        data += b"\0"
    return struct.pack("<HH", kind, len(data) // 2) + data


def _strings(strings: Sequence[str]) -> bytes:
    out = bytearray([len(strings)])
    for s in strings:
        raw = s.encode("ascii")
        out += bytes([len(raw)]) + raw
    return bytes(out)


def _general(name_index: int) -> bytes:
    data = bytearray(32)
    data[3] = name_index  # NameIdx
    # CoE/FoE/EoE/SoE details (bytes 5..8) stay 0: no standard mailbox protocol
    return bytes(data)


def _pdos(pdos: Sequence[Pdo]) -> bytes:
    out = bytearray()
    for p in pdos:
        out += struct.pack("<HBBBBH", p.index, len(p.entries), p.sm, 0, 0, 0)
        for e in p.entries:
            out += struct.pack("<HBBBBH", e.index, e.subindex, 0, e.data_type, e.bits, 0)
    return bytes(out)


def build_image(identity: Identity, size_bytes: int = 2048) -> bytes:
    """The EEPROM content for ``identity`` (``size_bytes`` long, 0xFF beyond the data).

    Raises:
        ConfigError: the categories do not fit in ``size_bytes``.
    """
    words = bytearray(SII_START_WORD * 2)
    struct.pack_into("<IIII", words, 0x0008 * 2, identity.vendor, identity.product,
                     identity.revision, identity.serial)  # fmt: skip
    if identity.mailbox is not None:
        struct.pack_into("<HHHH", words, 0x0018 * 2, *identity.mailbox)
        struct.pack_into("<H", words, 0x001C * 2, identity.mailbox_protocols)
    struct.pack_into("<HH", words, 0x003E * 2, size_bytes * 8 // 1024 - 1, 1)
    body = bytearray()
    body += _category(CAT_STRINGS, _strings((identity.name, *identity.extra_strings)))
    body += _category(CAT_GENERAL, _general(1))
    fmmus = bytes([FMMU_OUTPUTS if identity.rx_pdos else 0xFF,
                   FMMU_INPUTS if identity.tx_pdos else 0xFF,
                   FMMU_MBX_STATE if identity.mailbox else 0xFF, 0xFF])  # fmt: skip
    body += _category(CAT_FMMU, fmmus)
    if identity.sync_managers:
        sms = b"".join(struct.pack("<HHBBBB", s.start, s.length, s.control, 0, 1, s.kind)
                       for s in identity.sync_managers)  # fmt: skip
        body += _category(CAT_SM, sms)
    if identity.tx_pdos:
        body += _category(CAT_TXPDO, _pdos(identity.tx_pdos))
    if identity.rx_pdos:
        body += _category(CAT_RXPDO, _pdos(identity.rx_pdos))
    body += struct.pack("<H", CAT_END)
    image = bytes(words) + bytes(body)
    if len(image) > size_bytes:
        raise ConfigError(f"SII of {identity.name}: {len(image)} bytes exceed {size_bytes}")
    return image.ljust(size_bytes, b"\xff")
