"""A stand-in for ``pysoem.Master`` that behaves as a youBot EtherCAT chain does.

Not a mock: it models what the transport relies on, at the level pysoem shows it.

- Slaves with names and process-data sizes as read from their SII (``TMCM-1632`` wheels,
  ``TMCM-1610`` arm joints, or anything else); ``output``/``input`` sized only after
  ``config_map``; AL states INIT -> PREOP -> SAFEOP -> OP with the ESC's rules (an error
  state needs an ACK), per-slave ``state`` as the master's copy that ``read_state`` updates.
- The working counter of one LRW: +3 for a slave in OP (read and write), +1 in SAFEOP
  (inputs only), 0 beyond a cut cable; ``receive_processdata`` returns -1 for a lost frame.
- The ESC's process-data watchdog: a slave in OP without process data for 100 ms goes to
  SAFEOP+ERROR (AL status 0x001B), as the sync-manager watchdog does.
- A joint controller per slave: velocity mode integrates the rpm command into ticks, position
  mode moves at a fixed speed, the communication timeout (TMCL param 90) stops the motor
  and latches flag 0x10000 until SAP 158.
- The raw TMCL mailbox the youBot uses: SM0/SM1 registers with their "mailbox full" bit,
  8 bytes big-endian, the ASCII firmware reply.

Time advances by ``dt`` per ``send_processdata`` (the slaves' clock runs whether or not
the frame reaches them), so tests are deterministic.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from youbot_hil.driver.ethercat.soem import (
    INIT_STATE,
    NO_FRAME,
    NONE_STATE,
    OP_STATE,
    PREOP_STATE,
    REG_SM0,
    SAFEOP_STATE,
    SM_MAILBOX_FULL,
    STATE_ACK,
    STATE_ERROR,
)
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus, StatusFlag

TMCL = struct.Struct(">BBBBi")
SM_WATCHDOG_AL_CODE = 0x001B
POSITION_MODE_RPM = 1000


class WkcError(Exception):
    """What pysoem raises when an FPRD/FPWR is not answered (its ``WkcError``)."""


@dataclass
class ControllerModel:
    """One joint controller (TMCM-1610/1632 firmware, simplified).

    Attributes:
        position: encoder position [ticks] (float, reported rounded).
        velocity: actual velocity [rpm].
        flags: status bits.
        timeout_ms: communication timeout (param 90) [ms]; 0 disables it.
        max_current_ma: param 6 [mA].
        firmware: the 8-character firmware reply.
    """

    position: float = 0.0
    velocity: int = 0
    current: int = 0
    flags: int = StatusFlag.INITIALIZED
    mode: ControllerMode = ControllerMode.MOTOR_STOP
    value: int = 0
    timeout_ms: int = 100
    max_current_ma: int = 2000
    firmware: bytes = b"1610V200"
    silent: float = 0.0
    ticks_per_rev: int = 4000
    gripper: dict[tuple[int, int], int] = field(default_factory=dict)
    requests: list[bytes] = field(default_factory=list)

    def take(self, output: bytes) -> None:
        """A fresh output image arrived."""
        command = JointCommand.unpack(output)
        self.mode, self.value = command.mode, command.value
        self.silent = 0.0

    def step(self, dt: float) -> None:
        """Advance ``dt`` [s]; commands stop counting after the timeout."""
        self.silent += dt
        if self.timeout_ms and self.silent * 1000.0 >= self.timeout_ms:
            self.flags |= StatusFlag.TIMEOUT
        mode_bits = StatusFlag.VELOCITY_MODE | StatusFlag.POSITION_MODE | StatusFlag.TORQUE_MODE
        self.flags &= ~mode_bits
        if self.flags & StatusFlag.TIMEOUT:
            self.velocity = 0
        elif self.mode is ControllerMode.VELOCITY:
            self.velocity = self.value
            self.flags |= StatusFlag.VELOCITY_MODE
        elif self.mode is ControllerMode.POSITION:
            self.flags |= StatusFlag.POSITION_MODE
            error = self.value - self.position
            step = POSITION_MODE_RPM / 60.0 * self.ticks_per_rev * dt
            self.velocity = 0 if abs(error) <= step else (POSITION_MODE_RPM if error > 0
                                                            else -POSITION_MODE_RPM)  # fmt: skip
            if abs(error) <= step:
                self.position = float(self.value)
        elif self.mode is ControllerMode.SET_POSITION_TO_REFERENCE:
            self.position, self.velocity = float(self.value), 0
        else:
            self.velocity = 0
        self.position += self.velocity / 60.0 * self.ticks_per_rev * dt

    def status(self) -> JointStatus:
        """The input image."""
        target_v = self.value if self.mode is ControllerMode.VELOCITY else 0
        return JointStatus(round(self.position), self.current, self.velocity, int(self.flags),
                           target_velocity=target_v)  # fmt: skip

    def tmcl(self, request: bytes) -> bytes:
        """Answer an 8-byte TMCL request as the firmware does."""
        self.requests.append(request)
        module, command, type_, motor, value = TMCL.unpack(request[:8])
        if command == 136:
            return self.firmware.ljust(8, b"\0")[:8]
        status, out = self._answer(module, command, type_, motor, value)
        return TMCL.pack(2, module, status, command, out)

    def _answer(self, module: int, command: int, type_: int, motor: int,
                value: int) -> tuple[int, int]:  # fmt: skip
        if module == 2:  # gripper: remember what was set
            if command in (5, 4):
                self.gripper[(command, motor)] = value
            return 100, self.gripper.get((5, motor), 0)
        params = {6: "max_current_ma", 90: "timeout_ms"}
        if command == 6:  # GAP
            if type_ == 156:
                return 100, int(self.flags)
            if type_ == 1:
                return 100, round(self.position)
            return (100, getattr(self, params[type_])) if type_ in params else (3, 0)
        if command == 5:  # SAP
            if type_ == 158:
                self.flags &= ~StatusFlag.TIMEOUT
                self.silent = 0.0
                return 100, 0
            if type_ in params:
                setattr(self, params[type_], value)
                return 100, value
            return 3, 0
        return 2, 0


class StandinSlave:
    """One slave as ``pysoem.Master.slaves`` shows it (a ``CdefSlave``)."""

    def __init__(self, name: str, out_size: int, in_size: int,
                 controller: ControllerModel | None, mailbox_size: int = 32) -> None:  # fmt: skip
        self.name = name
        self.out_size, self.in_size = out_size, in_size
        self.controller = controller
        self.mailbox_size = mailbox_size
        self.state = NONE_STATE  # the master's copy
        self.actual = INIT_STATE  # the ESC's
        self.al_status = 0
        self.is_lost = False
        self.reachable = True
        self.mapped = False
        self.mailbox_silent = False
        self.unfed = 0.0
        self._out = bytearray(out_size)
        self._in = bytes(in_size)
        self._reply = b""
        self.sm0_start, self.sm1_start = 0x1000, 0x1000 + mailbox_size

    # --- process data --------------------------------------------------------------
    @property
    def output(self) -> bytes:
        return bytes(self._out) if self.mapped else b""

    @output.setter
    def output(self, value: bytes) -> None:
        if not self.mapped or len(value) != self.out_size:
            raise ValueError(f"{self.name}: output of {len(value)} B, slave maps "
                             f"{self.out_size if self.mapped else 0} B")  # fmt: skip
        self._out[:] = value

    @property
    def input(self) -> bytes:
        return self._in if self.mapped else b""

    # --- AL state --------------------------------------------------------------------
    def write_state(self) -> int:
        if not self.reachable:
            return 0
        request = self.state
        if request & STATE_ACK:
            self.actual, self.al_status = request & 0x0F, 0
        elif self.actual & STATE_ERROR:
            pass  # an error state needs an ACK first
        elif request <= self.actual or request == _next_state(self.actual):
            self.actual = request
        else:
            self.actual |= STATE_ERROR
            self.al_status = 0x0011  # invalid requested state change
        return 1

    def read(self) -> int:
        self.state = self.actual if self.reachable else NONE_STATE
        return self.state

    def state_check(self, expected_state: int, timeout: int = 2000) -> int:
        return self.read()

    def reconfig(self, timeout: int = 500) -> int:
        if not self.reachable:
            return 0
        self.actual, self.al_status = SAFEOP_STATE, 0
        return self.read()

    def recover(self, timeout: int = 500) -> int:
        if not self.reachable:
            return 0
        self.read()
        return 1

    # --- ESC memory (mailbox) ----------------------------------------------------------
    def _registers(self) -> bytes:
        size = self.mailbox_size if self.actual & 0x0F >= PREOP_STATE else 0
        sm0 = struct.pack("<HHBBBB", self.sm0_start, size, 0x26, 0, 1, 0)
        full = SM_MAILBOX_FULL if self._reply else 0
        sm1 = struct.pack("<HHBBBB", self.sm1_start, size, 0x22, full, 1, 0)
        return sm0 + sm1

    def _fprd(self, address: int, size: int, timeout_us: int = 2000) -> bytes:
        if not self.reachable:
            raise WkcError()
        if REG_SM0 <= address < REG_SM0 + 16:
            offset = address - REG_SM0
            return self._registers()[offset : offset + size]
        if address == self.sm1_start and size == self.mailbox_size:
            reply, self._reply = self._reply, b""
            return reply.ljust(size, b"\0")
        return bytes(size)

    def _fpwr(self, address: int, data: bytes, timeout_us: int = 2000) -> int:
        if not self.reachable:
            raise WkcError()
        complete = address == self.sm0_start and len(data) == self.mailbox_size
        ready = self.actual & 0x0F >= PREOP_STATE and not self.mailbox_silent
        if complete and ready and self.controller is not None:
            self._reply = self.controller.tmcl(data[:8]).ljust(self.mailbox_size, b"\0")
        return 1


def _next_state(state: int) -> int:
    return {INIT_STATE: PREOP_STATE, PREOP_STATE: SAFEOP_STATE, SAFEOP_STATE: OP_STATE}.get(
        state, NONE_STATE
    )


class StandinMaster:
    """A ``pysoem.Master`` over :class:`StandinSlave` objects.

    Faults: :meth:`lose_frames` (the next n frames never come back), :meth:`cut` (a cable
    pulled after a position), :meth:`reconnect` (plugged back, optionally power-cycled).
    """

    def __init__(self, chain: list[StandinSlave], dt: float = 0.001,
                 open_error: str | None = None) -> None:  # fmt: skip
        self.chain = chain
        self.dt = dt
        self.open_error = open_error
        self.state = NONE_STATE
        self.always_release_gil = False
        self.opened: str | None = None
        self.closed = False
        self.exchanges = 0
        self._found: list[StandinSlave] = []
        self._frame: tuple[int, dict[int, bytes]] | None = None
        self._lose = 0
        self._cut: int | None = None

    @property
    def slaves(self) -> list[StandinSlave]:
        return self._found

    @property
    def expected_wkc(self) -> int:
        return sum(2 * (s.out_size > 0) + (s.in_size > 0) for s in self._found if s.mapped)

    def open(self, ifname: str) -> None:
        if self.open_error:
            raise ConnectionError(self.open_error)
        self.opened = ifname

    def config_init(self) -> int:
        self._found = [s for s in self.chain if s.reachable]
        for s in self._found:
            s.actual = PREOP_STATE
            s.read()
        return len(self._found)

    def config_map(self) -> int:
        for s in self._found:
            s.mapped = True
            s.actual = SAFEOP_STATE
        return sum(s.out_size + s.in_size for s in self._found)

    def read_state(self) -> int:
        states = [s.read() for s in self._found]
        self.state = min(states, default=NONE_STATE)
        return self.state

    def write_state(self) -> int:
        wkc = 0
        for s in self._found:
            s.state = self.state
            wkc += s.write_state()
        return wkc

    def state_check(self, expected_state: int, timeout: int = 50000) -> int:
        return self.read_state()

    def send_processdata(self) -> int:
        self.exchanges += 1
        lost = self._lose > 0
        self._lose -= int(lost)
        wkc, inputs = 0, {}
        for i, s in enumerate(self._found):
            fed = not lost and s.reachable and s.actual == OP_STATE
            if not lost and s.reachable and s.actual in (SAFEOP_STATE, OP_STATE):
                wkc += 3 if fed else 1
            self._watchdog(s, fed)
            if s.controller is not None:
                if fed:
                    s.controller.take(bytes(s._out))
                s.controller.step(self.dt)
                if not lost and s.reachable and s.actual in (SAFEOP_STATE, OP_STATE):
                    inputs[i] = s.controller.status().pack()
        self._frame = None if lost else (wkc, inputs)
        return 1

    def _watchdog(self, s: StandinSlave, fed: bool) -> None:
        s.unfed = 0.0 if fed else s.unfed + self.dt
        if s.actual == OP_STATE and s.unfed >= 0.1:
            s.actual, s.al_status = SAFEOP_STATE | STATE_ERROR, SM_WATCHDOG_AL_CODE

    def receive_processdata(self, timeout: int = 2000) -> int:
        frame, self._frame = self._frame, None
        if frame is None:
            return NO_FRAME
        wkc, inputs = frame
        for i, data in inputs.items():
            self._found[i]._in = data
        return wkc

    def close(self) -> None:
        self.closed = True

    # --- faults ---------------------------------------------------------------------
    def lose_frames(self, n: int) -> None:
        """The next ``n`` frames are lost."""
        self._lose = n

    def cut(self, position: int) -> None:
        """Pull the cable before 1-based ``position``: it and every later slave vanish."""
        for s in self.chain[position - 1 :]:
            s.reachable = False

    def reconnect(self, power_cycled: bool = False) -> None:
        """Plug the cable back; power-cycled slaves come back in INIT with fresh controllers."""
        for s in self.chain:
            if not s.reachable and power_cycled:
                s.actual = INIT_STATE
                if s.controller is not None:
                    s.controller.flags = StatusFlag.INITIALIZED
            s.reachable = True


def youbot_chain(base: bool = True, arm: bool = True, mailbox_size: int = 32) -> list[StandinSlave]:
    """The youBot's controllers: 4 TMCM-1632 wheels then 5 TMCM-1610 joints."""
    names = (["TMCM-1632"] * 4 if base else []) + (["TMCM-1610"] * 5 if arm else [])
    return [StandinSlave(n, 5, 32, ControllerModel(firmware=n[5:].encode() + b"V200"),
                         mailbox_size) for n in names]  # fmt: skip


def foreign_chain() -> list[StandinSlave]:
    """A chain that is not a youBot: a Beckhoff coupler and two I/O terminals."""
    return [StandinSlave("EK1100", 0, 0, None), StandinSlave("EL1008", 0, 1, None),
            StandinSlave("EL2008", 1, 0, None)]  # fmt: skip
