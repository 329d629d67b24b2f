"""The youBot's EtherCAT slaves: who they are (SII identity) and what their firmware does.

Chain order of a real youBot (KU Leuven's youBot drivers count one power board per part:
``YOUBOT_NR_OF_BASE_SLAVES = wheels + 1``, ``YOUBOT_NR_OF_ARM_SLAVES = joints + 1``):

    base power board KR-845, wheels LF RF LB RB (TMCM-1632; older bases TMCM-174),
    arm power board KR-843, joints 1-5 (TMCM-1610; older arms TMCM-KR-841).

The power boards carry no process data; KUKA's driver and ``youbot_hil.driver.ethercat.chain``
skip them. Each joint controller maps 5 output bytes (``int32 value, uint8 mode``) in SM2
and 32 input bytes (position, current, velocity, flags, targets, ramp) in SM3, and speaks
raw TMCL in its mailbox (SM0 in, SM1 out; 8 bytes, no mailbox header).

Its firmware is :class:`youbot_hil.sim_backend.motor_controller.MotorController`, the same model
that answers on the simulated CAN bus: one controller model, two buses.

Sources for the identity are listed in docs/ethercat-emulator.md. The vendor id 0x286
(Trinamic) is the Trinamic entry of KUKA's SOEM configuration list; the product codes are
not published: this emulator uses the board number (1610, 1632, 843, 845).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from youbot_hil.common.errors import ConfigError, FrameError
from youbot_hil.driver.process_image import COMMAND_SIZE, STATUS_SIZE, JointCommand
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS, GRIPPER, JointSpec
from youbot_hil.driver.tmcl import MailboxRequest, TmclCommand, TmclStatus
from youbot_hil.sim_backend.ethercat.esc import Esc
from youbot_hil.sim_backend.ethercat.sii import (
    SM_TYPE_INPUTS,
    SM_TYPE_MBX_IN,
    SM_TYPE_MBX_OUT,
    SM_TYPE_OUTPUTS,
    Identity,
    Pdo,
    PdoEntry,
    SyncManagerSpec,
)
from youbot_hil.sim_backend.motor_controller import (
    DEFAULT_CONFIG,
    FIRMWARE_VERSION,
    ControllerConfig,
    MotorController,
)
from youbot_hil.sim_backend.youbot_sim import DEFAULT_ARM_ANGLES

TRINAMIC_VENDOR = 0x00000286
MAILBOX_SIZE = 32
MAILBOX_RX = 0x1000  # master -> slave (SM0)
MAILBOX_TX = 0x1080  # slave -> master (SM1)
OUTPUTS_AT = 0x1100  # SM2
INPUTS_AT = 0x1180  # SM3
TMCL_HOST_ADDRESS = 2  # reply address in a TMCL reply
MODULE_DRIVE = 1
MODULE_GRIPPER = 2
_TMCL = struct.Struct(">BBBBi")

_I32, _U32, _U8 = 0x0004, 0x0007, 0x0005  # ETG data type codes
_OUTPUT_PDO = Pdo(0x1600, 2, (PdoEntry(0x7000, 1, _I32, 32), PdoEntry(0x7000, 2, _U8, 8)))
_INPUT_PDO = Pdo(0x1A00, 3, tuple(PdoEntry(0x6000, i + 1, _U32 if i == 3 else _I32, 32)
                                  for i in range(8)))  # fmt: skip
_CONTROLLER_SMS = (
    SyncManagerSpec(MAILBOX_RX, MAILBOX_SIZE, 0x26, SM_TYPE_MBX_OUT),
    SyncManagerSpec(MAILBOX_TX, MAILBOX_SIZE, 0x22, SM_TYPE_MBX_IN),
    SyncManagerSpec(OUTPUTS_AT, COMMAND_SIZE, 0x64, SM_TYPE_OUTPUTS),
    SyncManagerSpec(INPUTS_AT, STATUS_SIZE, 0x20, SM_TYPE_INPUTS),
)


def controller_identity(name: str, board: int, serial: int) -> Identity:
    """SII identity of a joint controller (``TMCM-1610``, ``TMCM-1632``, ``TMCM-174``...)."""
    return Identity(name=name, vendor=TRINAMIC_VENDOR, product=board, revision=0x00010000,
                    serial=serial, mailbox=(MAILBOX_RX, MAILBOX_SIZE, MAILBOX_TX, MAILBOX_SIZE),
                    sync_managers=_CONTROLLER_SMS, rx_pdos=(_OUTPUT_PDO,),
                    tx_pdos=(_INPUT_PDO,))  # fmt: skip


def power_board_identity(name: str, board: int, serial: int) -> Identity:
    """SII identity of a power board (``KR-845`` base, ``KR-843`` arm): no process data."""
    return Identity(name=name, vendor=TRINAMIC_VENDOR, product=board, revision=0x00010000,
                    serial=serial)  # fmt: skip


class PowerBoard:
    """A power board's firmware: it only follows the state machine."""

    def check_transition(self, esc: Esc, current: int, requested: int) -> int:
        """Every valid change is accepted."""
        return 0

    def on_mailbox(self, esc: Esc, request: bytes, now: float) -> bytes | None:
        """No mailbox."""
        return None

    def on_outputs(self, esc: Esc, outputs: bytes, now: float) -> bytes:
        """No process data."""
        return b""

    def tick(self, esc: Esc, now: float) -> bytes | None:
        """Nothing to publish."""
        return None


class JointFirmware:
    """A TMCM joint controller's firmware on EtherCAT, around the shared controller model.

    Args:
        controller: the simulated controller (physics, modes, timeout latch, TMCL).
        board: controller type number for the firmware reply (1610, 1632...).
        version: firmware version number for the firmware reply.
    """

    def __init__(self, controller: MotorController, board: int,
                 version: int = FIRMWARE_VERSION) -> None:  # fmt: skip
        self.controller = controller
        self.firmware_text = f"{board}V{version}".encode("ascii")[:8]
        self.bad_commands = 0
        self.bad_requests = 0
        self.mailbox_requests = 0
        self.commands = 0
        self._last_outputs = b""  # the output image last decoded, and what it decoded to
        self._command: JointCommand | None = None

    def check_transition(self, esc: Esc, current: int, requested: int) -> int:
        """Every valid change is accepted (the ESC has checked the sync managers)."""
        return 0

    def on_outputs(self, esc: Esc, outputs: bytes, now: float) -> bytes:
        """One cycle's command: apply it (re-arms the controller's timeout), publish status.

        The master repeats a command every cycle (1 kHz) while the control loop changes it
        at its own rate, so the image is decoded only when its bytes change; every cycle
        still applies it and re-arms the timeout, as the firmware does.
        """
        if outputs != self._last_outputs:
            self._last_outputs = outputs
            try:
                self._command = JointCommand.unpack(outputs)
            except FrameError:
                self._command = None
        if self._command is None:
            self.bad_commands += 1  # an unknown mode: the firmware ignores the cycle
            self.controller.advance(now)
        else:
            self.commands += 1
            self.controller.take(self._command, now)  # advances to now first
        return self.controller.status_image()

    def tick(self, esc: Esc, now: float) -> bytes | None:
        """No command this time: the physics and the timeout run on."""
        self.controller.advance(now)
        return self.controller.status_image()

    def on_mailbox(self, esc: Esc, request: bytes, now: float) -> bytes | None:
        """Answer a raw TMCL request: ``module, command, type, motor, value`` (big-endian)."""
        self.mailbox_requests += 1
        if len(request) < _TMCL.size:
            self.bad_requests += 1  # a master shrank the mailbox: nothing to answer
            return None
        module, command, kind, motor, value = _TMCL.unpack_from(request)
        if command == TmclCommand.FIRMWARE_VERSION:
            return self.firmware_text
        if module not in (MODULE_DRIVE, MODULE_GRIPPER) or (
            module == MODULE_GRIPPER and self.controller.gripper is None
        ):
            return _TMCL.pack(TMCL_HOST_ADDRESS, module, TmclStatus.INVALID_COMMAND, command, value)
        reply = self.controller.tmcl(MailboxRequest(command, kind, motor, value), now)
        return _TMCL.pack(TMCL_HOST_ADDRESS, module, reply.status, reply.command, reply.value)


@dataclass(frozen=True, slots=True)
class ChainSpec:
    """What the emulated chain holds.

    Attributes:
        base: the base (power board + 4 wheel controllers) comes first.
        arms: number of arms (0, 1 or 2), each a power board + 5 joint controllers.
        power_boards: include the KR-845 / KR-843 power boards.
        wheel_name: name of a wheel controller (``TMCM-1632`` or the older ``TMCM-174``).
        joint_name: name of an arm joint controller (``TMCM-1610``; ``TMCM-174``).
    """

    base: bool = True
    arms: int = 1
    power_boards: bool = True
    wheel_name: str = "TMCM-1632"
    joint_name: str = "TMCM-1610"

    def __post_init__(self) -> None:
        if self.arms not in (0, 1, 2) or not (self.base or self.arms):
            raise ConfigError(f"EtherCAT chain: base {self.base}, arms {self.arms}: need a base "
                              "and/or 1-2 arms")  # fmt: skip


def _board(name: str) -> int:
    digits = "".join(c for c in name.rsplit("-", 1)[-1] if c.isdigit())
    return int(digits) if digits else 0


@dataclass
class BuiltChain:
    """The ESCs in chain order and the controllers by project node number.

    Node numbers: wheels 1-4, first arm 5-9, second arm 10-14.
    """

    escs: list[Esc]
    controllers: dict[int, MotorController]
    firmware: dict[int, JointFirmware]
    positions: dict[int, int]  # node -> 1-based chain position


def build_chain(
    spec: ChainSpec,
    config: ControllerConfig = DEFAULT_CONFIG,
    now: float = 0.0,
    controllers: Mapping[int, MotorController] | None = None,
) -> BuiltChain:
    """The ESCs of ``spec``, each joint with its own :class:`MotorController`.

    ``controllers`` (node -> controller): use these as the firmware of those nodes instead
    of new ones (e.g. a SimulatedYoubot's, ``SimulatedYoubot.controller(node)``, so that
    the chain drives the simulator's physics); ``config`` and ``now`` then apply only to the
    nodes not given. A given controller must be of the node's axis (its ``node``).
    """
    given = dict(controllers or {})
    escs: list[Esc] = []
    built = BuiltChain(escs, {}, {}, {})

    def add_board(name: str) -> None:
        if spec.power_boards:
            esc = Esc(power_board_identity(name, _board(name), 1000 + len(escs)), PowerBoard(),
                      len(escs) + 1)  # fmt: skip
            escs.append(esc)

    def add_joints(name: str, specs: Sequence[JointSpec], first_node: int, arm: bool) -> None:
        for i, js in enumerate(specs):
            node = first_node + i
            angle = DEFAULT_ARM_ANGLES[i] if arm else 0.0
            gripper = GRIPPER if arm and i == len(specs) - 1 else None
            c = given.pop(node, None) or MotorController(
                js, angle=angle, node=node, config=config, gripper=gripper, now=now
            )
            if c.node != node:
                raise ConfigError(f"EtherCAT chain: controller of node {c.node} given as {node}")
            fw = JointFirmware(c, _board(name))
            esc = Esc(controller_identity(name, _board(name), 2000 + node), fw, len(escs) + 1)
            escs.append(esc)
            built.controllers[node] = c
            built.firmware[node] = fw
            built.positions[node] = esc.position

    if spec.base:
        add_board("KR-845")
        add_joints(spec.wheel_name, BASE_WHEELS, 1, arm=False)
    for arm in range(spec.arms):
        add_board("KR-843")
        add_joints(spec.joint_name, ARM_JOINTS, 5 + 5 * arm, arm=True)
    if given:
        raise ConfigError(f"EtherCAT chain: nodes {sorted(given)} given but not on the chain")
    return built
