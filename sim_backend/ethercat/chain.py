"""An emulated chain of ESCs: every datagram of a frame, as the slaves in line serve it.

A frame leaves the master, passes every slave in chain order (each one reads from and writes
into the frame as it goes by) and comes back from the last slave, whose open port 1 closes
the loop. :meth:`EmulatedChain.process` does that in place on the received buffer, so the
reply is the same buffer sent back: no object per datagram, no copy of the frame.

Addressing (ETG.1000.4): auto-increment commands (APxx, ARMW) address the slave that sees
position 0, every slave adds 1 to the position field; configured-address commands (FPxx,
FRMW) address the slave whose station address (0x0010) matches; broadcasts (Bxxx) address
all and count positions like auto-increment; logical commands (LRD/LWR/LRW) go through each
slave's FMMUs. ARMW/FRMW: the addressed slave reads, every other one writes.

Working counter: +1 per slave that read, +1 per slave that wrote; read-write commands +1
read, +2 write (so +3 when both happened), per slave.
"""

from __future__ import annotations

import random
import struct
from dataclasses import dataclass

from youbot_hil.common.errors import FrameError
from youbot_hil.sim_backend.ethercat.esc import Esc
from youbot_hil.sim_backend.ethercat.faults import EthercatFaults
from youbot_hil.sim_backend.ethercat.frame import DATAGRAM_HEADER_SIZE, scan
from youbot_hil.sim_backend.ethercat.youbot_slaves import BuiltChain

_ADDR = struct.Struct("<I")
_WKC = struct.Struct("<H")
_PHYS = struct.Struct("<HH")
_AP_READ, _AP_WRITE, _AP_RW = 1, 2, 3
_FP_READ, _FP_WRITE, _FP_RW = 4, 5, 6
_B_READ, _B_WRITE, _B_RW = 7, 8, 9
_LOGICAL = (10, 11, 12)
_ARMW, _FRMW = 13, 14


@dataclass
class ChainStats:
    """What the chain has done.

    Attributes:
        frames: EtherCAT frames received.
        answered: frames sent back.
        bad_frames: frames refused as malformed (truncated, wrong ethertype, bad lengths).
        dropped: frames lost by fault injection (drop, cut at the master).
        datagrams: datagrams served.
        unknown_commands: datagrams with a command no slave knows (passed on unserved).
    """

    frames: int = 0
    answered: int = 0
    bad_frames: int = 0
    dropped: int = 0
    datagrams: int = 0
    unknown_commands: int = 0


class EmulatedChain:
    """The slaves of ``built`` in a line, answering frames.

    Args:
        built: the ESCs and controllers (``youbot_slaves.build_chain``).
        faults: what goes wrong.
        seed: fault RNG seed.
    """

    def __init__(self, built: BuiltChain, faults: EthercatFaults | None = None,
                 seed: int = 0) -> None:  # fmt: skip
        self.built = built
        self.escs = built.escs
        self.stats = ChainStats()
        self._rng = random.Random(seed)
        self.faults = EthercatFaults()
        self._active: list[Esc] = list(self.escs)
        self.set_faults(faults if faults is not None else EthercatFaults())

    def set_faults(self, faults: EthercatFaults) -> None:
        """Apply ``faults`` from the next frame on."""
        self.faults = faults
        silent = {self.built.positions[n] for n in faults.silent_nodes if n in self.built.positions}
        stuck = {self.built.positions[n] for n in faults.stuck_safeop if n in self.built.positions}
        reach = len(self.escs)
        if faults.cut_after is not None:
            reach = min(faults.cut_after, reach)
        self._active = [e for e in self.escs[:reach] if e.position not in silent]
        for esc in self.escs:
            esc.stuck_safeop = esc.position in stuck
            esc.set_dl_status(port1_open=esc.position < reach)

    def power_cycle(self) -> None:
        """Every ESC back to its power-up state (INIT, no address, no mapping)."""
        for esc in self.escs:
            esc.power_on()
        self.set_faults(self.faults)

    def process(self, buf: bytearray, size: int, now: float) -> bool:
        """Serve the frame in ``buf[:size]`` in place at ``now`` [s]; True to send it back."""
        self.stats.frames += 1
        try:
            slots = scan(buf, size)
        except FrameError:
            self.stats.bad_frames += 1
            return False
        f = self.faults
        if (f.drop and self._rng.random() < f.drop) or f.cut_after == 0:
            self.stats.dropped += 1
            return False
        active = self._active
        for slot in slots:
            off = slot.offset
            n = slot.length
            data_at = off + DATAGRAM_HEADER_SIZE
            wkc_at = data_at + n
            cmd = slot.command
            if cmd in _LOGICAL:
                inc = 0
                for esc in active:
                    inc += esc.logical(cmd, slot.address, buf, data_at, n, now)
                if inc and f.wkc_offset:
                    inc = max(0, inc + f.wkc_offset)
            else:
                adp, ado = _PHYS.unpack_from(buf, off + 2)
                inc = self._physical(cmd, adp, ado, buf, off, data_at, n, now, active)
            if inc:
                _WKC.pack_into(buf, wkc_at, (_WKC.unpack_from(buf, wkc_at)[0] + inc) & 0xFFFF)
            self.stats.datagrams += 1
        buf[6] |= 0x02  # port 0 of the first ESC marks the source MAC as locally administered
        self.stats.answered += 1
        return True

    def _physical(self, cmd: int, adp: int, ado: int, buf: bytearray, off: int,
                  data_at: int, n: int, now: float, active: list[Esc]) -> int:  # fmt: skip
        end = data_at + n
        inc = 0
        if cmd in (_FP_READ, _FP_WRITE, _FP_RW, _FRMW):
            for esc in active:
                if esc.station == adp:
                    own = cmd if cmd != _FRMW else _FP_READ
                    inc += _serve(esc, own, buf, ado, data_at, end, now)
                elif cmd == _FRMW:
                    inc += _serve(esc, _FP_WRITE, buf, ado, data_at, end, now)
            return inc
        if cmd in (_AP_READ, _AP_WRITE, _AP_RW, _ARMW, _B_READ, _B_WRITE, _B_RW):
            position = adp
            for esc in active:
                if cmd >= _B_READ and cmd <= _B_RW:
                    inc += _serve(esc, cmd, buf, ado, data_at, end, now)
                elif position == 0:
                    inc += _serve(esc, cmd if cmd != _ARMW else _AP_READ, buf, ado, data_at, end,
                                  now)  # fmt: skip
                elif cmd == _ARMW:
                    inc += _serve(esc, _AP_WRITE, buf, ado, data_at, end, now)
                position = (position + 1) & 0xFFFF
            _PHYS.pack_into(buf, off + 2, position, ado)
            return inc
        if cmd != 0:  # NOP is passed on silently
            self.stats.unknown_commands += 1
        return 0

    def service(self, now: float) -> None:
        """Let every slave's firmware run (after a frame, or when idle)."""
        for esc in self.escs:
            esc.service(now)


def _serve(esc: Esc, cmd: int, buf: bytearray, ado: int, data_at: int, end: int,
           now: float) -> int:  # fmt: skip
    """One slave serves one physical datagram; its WKC increment."""
    n = end - data_at
    if cmd in (_AP_READ, _FP_READ, _B_READ):
        data = esc.read(ado, n)
        if data is None:
            return 0
        if cmd == _B_READ:  # broadcast reads OR every slave's data into the frame
            buf[data_at:end] = (int.from_bytes(buf[data_at:end], "little")
                                | int.from_bytes(data, "little")).to_bytes(n, "little")  # fmt: skip
        else:
            buf[data_at:end] = data
        return 1
    if cmd in (_AP_WRITE, _FP_WRITE, _B_WRITE):
        return 1 if esc.write(ado, bytes(buf[data_at:end]), now) else 0
    # read-write: the slave's old data goes into the frame, the frame's data into the slave
    incoming = bytes(buf[data_at:end])
    old = esc.read(ado, n)
    wrote = esc.write(ado, incoming, now)
    if old is not None:
        if cmd == _B_RW:
            old = (int.from_bytes(incoming, "little")
                   | int.from_bytes(old, "little")).to_bytes(n, "little")  # fmt: skip
        buf[data_at:end] = old
    return (1 if old is not None else 0) + (2 if wrote else 0)
