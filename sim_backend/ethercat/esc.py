"""One emulated EtherCAT slave controller (ESC): its memory, registers and rules.

The ESC is the chip in every slave that the master talks to. It holds 8 KiB of memory:
registers 0x0000-0x0FFF and process RAM 0x1000-0x1FFF. This model implements the subset
SOEM uses for a youBot (ESC datasheet section numbers are those of Beckhoff's "EtherCAT
Slave Controller, Section II: register description"):

- 0x0000-0x000F information (type, FMMU/SM counts, RAM size, port descriptor, features;
  feature bit 2 "distributed clocks" is clear: the youBot's controllers are run without DC);
- 0x0010 configured station address, 0x0012 alias;
- 0x0100 DL control, 0x0110 DL status (link / loop bits per port: SOEM derives the topology);
- 0x0120 AL control, 0x0130 AL status, 0x0134 AL status code: the state machine INIT, PRE-OP,
  SAFE-OP, OP with error indication and acknowledge (ETG.1000.6 table "state transitions");
- 0x0140 PDI control;
- 0x0400 watchdog divider, 0x0420 process-data watchdog time (default 100 ms);
- 0x0500-0x050F the SII EEPROM interface (config, control/status, address, 8 data bytes);
- 0x0600-0x06FF FMMUs (16 bytes each): the logical-to-physical mapping of LRD/LWR/LRW;
- 0x0800-0x087F sync managers (8 bytes each): mailbox (one buffer, "full" status bit 3) and
  buffered process data;
- 0x0900-0x09FF distributed clocks: absent (reads 0, writes ignored), as feature bit 2 says.

Access rules that decide the working counter (datasheet "working counter"): a read that
happened adds 1, a write 1; a read-write command adds 1 for the read and 2 for the write.
A mailbox sync manager refuses a write while full and a read while empty (no increment). A
process-data sync manager is usable only when enabled by the master and opened by the slave
application: inputs (SM3) in SAFE-OP and OP, outputs (SM2) in OP only.

The slave application (the controller firmware) plugs in through :class:`Application`.
"""

from __future__ import annotations

import struct
from typing import Protocol

from youbot_hil.sim_backend.ethercat.sii import Identity, build_image

MEM_SIZE = 0x2000
RAM_START = 0x1000

REG_TYPE = 0x0000
REG_FEATURES = 0x0008
REG_STATION = 0x0010
REG_ALIAS = 0x0012
REG_DL_STATUS = 0x0110
REG_AL_CONTROL = 0x0120
REG_AL_STATUS = 0x0130
REG_AL_CODE = 0x0134
REG_PDI_CONTROL = 0x0140
REG_WD_DIVIDER = 0x0400
REG_WD_PD_TIME = 0x0420
REG_EEP_CONFIG = 0x0500
REG_EEP_CONTROL = 0x0502
REG_EEP_ADDRESS = 0x0504
REG_EEP_DATA = 0x0508
REG_FMMU = 0x0600
REG_SM = 0x0800
REG_DC = 0x0900
N_FMMU = 3
N_SM = 4
TICK = 0.001  # [s] firmware period when nothing arrives
_MAX_PLANS = 64  # logical datagram plans kept per ESC (a master uses a handful)
_Plan = tuple[list[tuple[int, int, int, bool]], bool, bool]  # copies, reads, writes

INIT = 0x01
PREOP = 0x02
BOOT = 0x03
SAFEOP = 0x04
OP = 0x08
ERROR = 0x10
ACK = 0x10

# AL status codes (ETG.1000.6)
AL_OK = 0x0000
AL_UNSPECIFIED = 0x0001
AL_INVALID_CHANGE = 0x0011
AL_UNKNOWN_STATE = 0x0012
AL_NO_BOOTSTRAP = 0x0013
AL_INVALID_MAILBOX = 0x0016
AL_SM_WATCHDOG = 0x001B
AL_INVALID_OUTPUTS = 0x001D
AL_INVALID_INPUTS = 0x001E

EEP_CMD_READ = 0x0100
EEP_STATUS_READY_R64 = 0x0040  # not busy, no error, 8-byte reads supported
EEP_STATUS_NACK = 0x2000
SM_STATUS_FULL = 0x08

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_FMMU = struct.Struct("<IHBBHBBB")
_SM = struct.Struct("<HHBBBB")
_READ_ONLY = ((0x0000, 0x0010), (0x0110, 0x0112), (0x0130, 0x0136), (0x0140, 0x0142),
              (0x0501, 0x0502), (0x0508, 0x0510))  # fmt: skip
_DEFAULT_WD_DIVIDER = 2498  # (2498 + 2) * 40 ns = 100 us per watchdog tick
_DEFAULT_WD_TIME = 1000  # 1000 ticks = 100 ms


class Application(Protocol):
    """The slave's firmware as the ESC sees it (through its PDI)."""

    def check_transition(self, esc: Esc, current: int, requested: int) -> int:
        """AL status code refusing ``current -> requested``, or 0 to accept it."""
        ...

    def on_mailbox(self, esc: Esc, request: bytes, now: float) -> bytes | None:
        """Answer a complete mailbox write; the reply, or None for no reply."""
        ...

    def on_outputs(self, esc: Esc, outputs: bytes, now: float) -> bytes:
        """New outputs arrived at ``now`` [s]; return the input image to publish."""
        ...

    def tick(self, esc: Esc, now: float) -> bytes | None:
        """Time passes without new outputs; the input image to publish, or None."""
        ...


class SyncManager:
    """A sync manager's configuration as written by the master (cached for the hot path)."""

    __slots__ = ("control", "enabled", "end", "index", "last", "length", "start")

    def __init__(self, index: int, start: int, length: int, control: int, enabled: bool):
        self.index = index
        self.start = start
        self.length = length
        self.end = start + length
        self.last = self.end - 1
        self.control = control
        # an area outside the process RAM is never served (whatever a master writes)
        self.enabled = enabled and length > 0 and start >= RAM_START and self.end <= MEM_SIZE

    @property
    def mailbox(self) -> bool:
        """One-buffer (mailbox) mode."""
        return self.control & 0x03 == 0x02

    @property
    def ecat_writes(self) -> bool:
        """Direction: the master writes this area."""
        return self.control & 0x0C == 0x04

    @property
    def watchdog(self) -> bool:
        """The process-data watchdog is enabled for this sync manager."""
        return bool(self.control & 0x40)


class Esc:
    """One slave's ESC.

    Args:
        identity: what its SII says.
        app: its firmware.
        position: 1-based position in the chain (for names in messages).
    """

    def __init__(self, identity: Identity, app: Application, position: int) -> None:
        self.identity = identity
        self.app = app
        self.position = position
        self.eeprom = build_image(identity)
        self.mem = bytearray(MEM_SIZE)
        self.station = 0
        self.sms: list[SyncManager] = []
        self.maps: list[tuple[int, int, int, bool, int]] = []  # log start, log end, phys, write, sm
        self.outputs_at: float | None = None  # last outputs written in OP [s]
        self.pending_outputs = False
        self.pending_mailbox = False
        self.stuck_safeop = False  # fault: SAFE-OP -> OP is refused
        self._outputs_sm: SyncManager | None = None
        self._inputs_sm: SyncManager | None = None
        self._last_tick = -1.0
        self.power_on()

    # --- power and registers -----------------------------------------------------------
    def power_on(self) -> None:
        """Reset to the state after power-up: INIT, no address, no mapping."""
        mem = self.mem
        mem[:] = bytes(MEM_SIZE)
        mem[REG_TYPE] = 0x11
        mem[0x0004] = N_FMMU
        mem[0x0005] = N_SM
        mem[0x0006] = MEM_SIZE // 1024
        mem[0x0007] = 0x0F  # ports 0 and 1: MII
        _U16.pack_into(mem, REG_FEATURES, 0x0000)  # no DC
        _U16.pack_into(mem, REG_AL_STATUS, INIT)
        _U16.pack_into(mem, REG_PDI_CONTROL, 0x0005)  # SPI
        _U16.pack_into(mem, REG_WD_DIVIDER, _DEFAULT_WD_DIVIDER)
        _U16.pack_into(mem, REG_WD_PD_TIME, _DEFAULT_WD_TIME)
        _U16.pack_into(mem, REG_EEP_CONTROL, EEP_STATUS_READY_R64)
        self.station = 0
        self.sms, self.maps = [], []
        self._plans: dict[tuple[int, int, int, int], _Plan] = {}
        self._outputs_sm = self._inputs_sm = None
        self.outputs_at = None
        self.pending_outputs = self.pending_mailbox = False

    def set_dl_status(self, port1_open: bool) -> None:
        """DL status: port 0 link + communication; port 1 likewise or loop closed."""
        value = 0x0001 | 0x0010 | 0x0200  # PDI operational, link port 0, comm port 0
        value |= 0x0020 | 0x0800 if port1_open else 0x0400
        _U16.pack_into(self.mem, REG_DL_STATUS, value)

    @property
    def state(self) -> int:
        """AL status: state bits | ERROR."""
        return self.mem[REG_AL_STATUS] & 0x1F

    @property
    def al_code(self) -> int:
        """AL status code."""
        return int(_U16.unpack_from(self.mem, REG_AL_CODE)[0])

    def _set_state(self, state: int, code: int = AL_OK) -> None:
        old = self.mem[REG_AL_STATUS] & 0x0F
        _U16.pack_into(self.mem, REG_AL_STATUS, state)
        _U16.pack_into(self.mem, REG_AL_CODE, code)
        if state & 0x0F < PREOP <= old:
            self._clear_mailboxes()

    def _clear_mailboxes(self) -> None:
        for sm in self.sms:
            if sm.mailbox:
                self.mem[REG_SM + 8 * sm.index + 5] &= ~SM_STATUS_FULL & 0xFF
        self.pending_mailbox = False

    # --- physical access (APxx, FPxx, Bxxx, xRMW) ---------------------------------------
    def read(self, ado: int, n: int) -> bytes | None:
        """Memory at ``ado`` for ``n`` bytes as the master reads it; None when refused."""
        end = ado + n
        if end > MEM_SIZE:
            return None
        if end > RAM_START:
            sm = self._sm_at(ado, end)
            if sm is not None and not self._may_read(sm, ado, end):
                return None
        if ado < REG_DC + 0x100 and end > REG_DC:
            data = bytearray(self.mem[ado:end])
            lo, hi = max(ado, REG_DC), min(end, REG_DC + 0x100)
            data[lo - ado : hi - ado] = bytes(hi - lo)
            return bytes(data)
        return bytes(self.mem[ado:end])

    def write(self, ado: int, data: bytes | memoryview, now: float) -> bool:
        """The master writes ``data`` at ``ado``; False when refused (no WKC)."""
        n = len(data)
        end = ado + n
        if end > MEM_SIZE:
            return False
        if end > RAM_START:
            sm = self._sm_at(ado, end)
            if sm is not None:
                return self._sm_write(sm, ado, data, now)
            self.mem[ado:end] = data
            return True
        shadow = bytes(self.mem[ado:end])
        self.mem[ado:end] = data
        for lo, hi in _READ_ONLY:
            if ado < hi and end > lo:
                a, b = max(ado, lo), min(end, hi)
                self.mem[a:b] = shadow[a - ado : b - ado]
        self._after_register_write(ado, end, shadow, now)
        return True

    def _after_register_write(self, ado: int, end: int, shadow: bytes, now: float) -> None:
        mem = self.mem
        if ado < REG_STATION + 2 and end > REG_STATION:
            self.station = _U16.unpack_from(mem, REG_STATION)[0]
        if ado < REG_AL_CONTROL + 2 and end > REG_AL_CONTROL:
            self._al_control(_U16.unpack_from(mem, REG_AL_CONTROL)[0], now)
        if ado < REG_EEP_CONTROL + 2 and end > REG_EEP_CONTROL:
            self._eeprom_command()
        if ado < REG_FMMU + 0x100 and end > REG_FMMU:
            self._rebuild_maps()
        if ado < REG_SM + 0x80 and end > REG_SM:
            self._rebuild_sms(ado, end, shadow)
        if ado < REG_DC + 0x100 and end > REG_DC:  # no DC unit: nothing is stored
            lo, hi = max(ado, REG_DC), min(end, REG_DC + 0x100)
            mem[lo:hi] = bytes(hi - lo)

    # --- sync managers ----------------------------------------------------------------
    def _rebuild_sms(self, ado: int, end: int, shadow: bytes) -> None:
        mem = self.mem
        for i in range(N_SM):
            base = REG_SM + 8 * i
            for ro in (base + 5, base + 7):  # status and PDI control: read-only
                if ado <= ro < end:
                    mem[ro] = shadow[ro - ado]
        sms = []
        for i in range(N_SM):
            start, length, control, _status, activate, _pdi = _SM.unpack_from(mem, REG_SM + 8 * i)
            if not activate & 0x01 or length == 0:
                mem[REG_SM + 8 * i + 5] = 0  # a disabled SM forgets its buffer state
            sms.append(SyncManager(i, start, length, control, bool(activate & 0x01)))
        self.sms = sms
        self._plans.clear()
        self._outputs_sm = next((s for s in sms if s.enabled and not s.mailbox and s.ecat_writes),
                                None)  # fmt: skip
        self._inputs_sm = next((s for s in sms if s.enabled and not s.mailbox
                                and not s.ecat_writes), None)  # fmt: skip

    def _sm_at(self, ado: int, end: int) -> SyncManager | None:
        for sm in self.sms:
            if sm.enabled and ado < sm.end and end > sm.start:
                return sm
        return None

    def _sm_usable(self, sm: SyncManager) -> bool:
        state = self.mem[REG_AL_STATUS] & 0x0F
        if sm.mailbox:
            return state >= PREOP and state != BOOT
        if sm.ecat_writes:
            return state == OP
        return state in (SAFEOP, OP)

    def _may_read(self, sm: SyncManager, ado: int, end: int) -> bool:
        if not self._sm_usable(sm):
            return False
        if not sm.mailbox:
            return True
        status_at = REG_SM + 8 * sm.index + 5
        if sm.ecat_writes or not self.mem[status_at] & SM_STATUS_FULL:
            return False
        if ado <= sm.last < end:  # reading the last byte frees the mailbox
            self.mem[status_at] &= ~SM_STATUS_FULL & 0xFF
        return True

    def _sm_write(self, sm: SyncManager, ado: int, data: bytes | memoryview, now: float) -> bool:
        if not self._sm_usable(sm):
            return False
        end = ado + len(data)
        if sm.mailbox:
            status_at = REG_SM + 8 * sm.index + 5
            if not sm.ecat_writes or self.mem[status_at] & SM_STATUS_FULL:
                return False
            self.mem[ado:end] = data
            if ado <= sm.last < end:
                self.mem[status_at] |= SM_STATUS_FULL
                self.pending_mailbox = True
            return True
        if not sm.ecat_writes:
            return False
        self.mem[ado:end] = data
        self.pending_outputs = True
        self.outputs_at = now
        return True

    # --- FMMUs and logical access -------------------------------------------------------
    def _rebuild_maps(self) -> None:
        maps = []
        for i in range(N_FMMU):
            log, length, _sb, _eb, phys, _pb, kind, active = _FMMU.unpack_from(
                self.mem, REG_FMMU + 16 * i
            )
            if active & 0x01 and length and kind in (1, 2):
                maps.append((log, log + length, phys, kind == 2, i))
        self.maps = maps
        self._plans.clear()

    def logical(self, command: int, laddr: int, buf: bytearray, off: int, n: int,
                now: float) -> int:  # fmt: skip
        """Serve an LRD (10), LWR (11) or LRW (12) on ``buf[off:off+n]``; the WKC increment.

        The copies a datagram makes depend only on its command, address and length, the
        FMMUs, the sync managers and the AL state, so they are planned once per such
        combination (the cyclic frame repeats one) and replayed.
        """
        state = self.mem[REG_AL_STATUS] & 0x0F
        key = (command, laddr, n, state)
        plan = self._plans.get(key)
        if plan is None:
            if len(self._plans) >= _MAX_PLANS:
                self._plans.clear()
            plan = self._plans[key] = self._plan(command, laddr, n)
        copies, read, write = plan
        mem = self.mem
        for q, p, size, is_write in copies:
            if is_write:
                mem[p : p + size] = buf[off + q : off + q + size]
            else:
                buf[off + q : off + q + size] = mem[p : p + size]
        if write:
            self.pending_outputs = True
            self.outputs_at = now
        if command == 12:
            return (1 if read else 0) + (2 if write else 0)
        return 1 if (read or write) else 0

    def _plan(self, command: int, laddr: int, n: int) -> _Plan:
        """The copies (offset in the datagram, physical address, size, write?) of a logical
        datagram in the current configuration, and whether it reads and writes."""
        copies: list[tuple[int, int, int, bool]] = []
        read = write = False
        lend = laddr + n
        for log, log_end, phys, is_write, _i in self.maps:
            if log >= lend or log_end <= laddr:
                continue
            lo, hi = max(log, laddr), min(log_end, lend)
            p, q, size = phys + lo - log, lo - laddr, hi - lo
            if is_write:
                if command == 10 or not self._fits(self._outputs_sm, p, size):
                    continue
                write = True
            else:
                if command == 11 or not self._fits(self._inputs_sm, p, size):
                    continue
                read = True
            copies.append((q, p, size, is_write))
        return copies, read, write

    def _fits(self, sm: SyncManager | None, p: int, size: int) -> bool:
        return sm is not None and sm.start <= p and p + size <= sm.end and self._sm_usable(sm)

    # --- AL state machine ---------------------------------------------------------------
    def _al_control(self, value: int, now: float) -> None:
        requested, ack = value & 0x0F, value & ACK
        status = self.mem[REG_AL_STATUS]
        current, error = status & 0x0F, status & ERROR
        if error and not ack:
            return  # an error must be acknowledged before anything else happens
        if requested == current:
            self._set_state(current)
            return
        code = self._transition_code(current, requested)
        if code:
            self._set_state(current | ERROR, code)
            return
        self._set_state(requested)
        if requested == OP:
            self.outputs_at = now  # the watchdog starts with OP

    def _transition_code(self, current: int, requested: int) -> int:
        if requested not in (INIT, PREOP, BOOT, SAFEOP, OP):
            return AL_UNKNOWN_STATE
        if requested == BOOT:
            return AL_NO_BOOTSTRAP
        if requested == INIT:
            return AL_OK
        if requested == PREOP:
            return self._mailbox_code() if current == INIT else AL_OK
        if requested == SAFEOP:
            if current == INIT:
                return AL_INVALID_CHANGE
            if current == PREOP:
                return self._process_data_code() or self.app.check_transition(
                    self, current, requested
                )
            return AL_OK
        if current != SAFEOP:  # OP
            return AL_INVALID_CHANGE
        if self.stuck_safeop:
            return AL_UNSPECIFIED
        return self.app.check_transition(self, current, requested)

    def _mailbox_code(self) -> int:
        mbx = self.identity.mailbox
        if mbx is None:
            return AL_OK
        rx_off, rx_size, tx_off, tx_size = mbx
        by_index = {s.index: s for s in self.sms}
        sm0, sm1 = by_index.get(0), by_index.get(1)
        ok0 = sm0 is not None and sm0.enabled and (sm0.start, sm0.length) == (rx_off, rx_size)
        ok1 = sm1 is not None and sm1.enabled and (sm1.start, sm1.length) == (tx_off, tx_size)
        return AL_OK if ok0 and ok1 else AL_INVALID_MAILBOX

    def _process_data_code(self) -> int:
        out_n, in_n = self.identity.output_bytes, self.identity.input_bytes
        o, i = self._outputs_sm, self._inputs_sm
        if out_n and (o is None or o.length != out_n):
            return AL_INVALID_OUTPUTS
        if in_n and (i is None or i.length != in_n):
            return AL_INVALID_INPUTS
        return AL_OK

    def watchdog_period(self) -> float:
        """The process-data watchdog time from registers 0x0400/0x0420 [s] (0: off)."""
        divider = _U16.unpack_from(self.mem, REG_WD_DIVIDER)[0]
        ticks = _U16.unpack_from(self.mem, REG_WD_PD_TIME)[0]
        return float((divider + 2) * 40e-9 * ticks)

    # --- EEPROM interface ----------------------------------------------------------------
    def _eeprom_command(self) -> None:
        mem = self.mem
        command = _U16.unpack_from(mem, REG_EEP_CONTROL)[0] & 0x0700
        status = EEP_STATUS_READY_R64
        if command == EEP_CMD_READ:
            word = _U32.unpack_from(mem, REG_EEP_ADDRESS)[0]
            start = 2 * word
            chunk = self.eeprom[start : start + 8] if start < len(self.eeprom) else b""
            mem[REG_EEP_DATA : REG_EEP_DATA + 8] = chunk.ljust(8, b"\xff")
        elif command:
            status |= EEP_STATUS_NACK  # writes and reloads are not emulated
        _U16.pack_into(mem, REG_EEP_CONTROL, status)

    # --- the application side -------------------------------------------------------------
    def service(self, now: float) -> None:
        """Run the firmware after a frame: mailbox, new outputs, the watchdog.

        Without a pending mailbox or new outputs the firmware runs at most once per
        ``TICK`` [s] (its physics and timeouts do not need more).
        """
        if not (self.pending_mailbox or self.pending_outputs) and now - self._last_tick < TICK:
            return
        self._last_tick = now
        if self.pending_mailbox:
            self._serve_mailbox(now)
        state = self.mem[REG_AL_STATUS]
        if self.pending_outputs:
            self.pending_outputs = False
            o = self._outputs_sm
            if o is not None:
                self._publish(self.app.on_outputs(self, bytes(self.mem[o.start : o.end]), now))
            return
        if state == OP and self.outputs_at is not None:
            o = self._outputs_sm
            period = self.watchdog_period()
            if o is not None and o.watchdog and period > 0 and now - self.outputs_at > period:
                self._set_state(SAFEOP | ERROR, AL_SM_WATCHDOG)
        self._publish(self.app.tick(self, now))

    def _publish(self, image: bytes | None) -> None:
        i = self._inputs_sm
        if image is not None and i is not None:
            self.mem[i.start : i.start + min(len(image), i.length)] = image[: i.length]

    def _serve_mailbox(self, now: float) -> None:
        self.pending_mailbox = False
        by_index = {s.index: s for s in self.sms}
        rx, tx = by_index.get(0), by_index.get(1)
        if rx is None or tx is None:
            return
        request = bytes(self.mem[rx.start : rx.end])
        self.mem[REG_SM + 5] &= ~SM_STATUS_FULL & 0xFF  # the firmware took the request
        reply = self.app.on_mailbox(self, request, now)
        if reply is None:
            return
        tx_status = REG_SM + 8 + 5
        if self.mem[tx_status] & SM_STATUS_FULL:
            return  # the previous reply was never read: the new one is lost, as on a real slave
        self.mem[tx.start : tx.end] = reply[: tx.length].ljust(tx.length, b"\0")
        self.mem[tx_status] |= SM_STATUS_FULL
