"""Which slaves form a youBot, and which node number each motor controller gets.

KUKA's driver accepts as joint controllers the slaves named ``TMCM-174`` (base and arm),
``TMCM-1632`` (newer base), ``TMCM-KR-841`` (older arm: the name its shipped
``youbot-ethercat.cfg`` sets) or ``TMCM-1610`` (newer arm) that have process data, and numbers
them in chain order: base wheels 1-4, then arm joints 5-9 (an arm alone: 1-5). Every one has
the 5-byte output and 32-byte input image of ``process_image``. Slaves without process data
(junctions) are tolerated and ignored; anything else makes the chain "not a youBot".

The project's node numbers stay those of ``specs`` (wheels 1-4, arm 5-9) whatever the chain:
an arm alone still has nodes 5-9, on slave positions 1-5.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from youbot_hil.common.errors import ConfigError, EtherCATError
from youbot_hil.driver.ethercat.soem import SlaveLike, state_name
from youbot_hil.driver.process_image import COMMAND_SIZE, STATUS_SIZE

BASE_CONTROLLERS = frozenset({"TMCM-174", "TMCM-1632"})
ARM_CONTROLLERS = frozenset({"TMCM-174", "TMCM-KR-841", "TMCM-1610"})
CONTROLLERS = BASE_CONTROLLERS | ARM_CONTROLLERS
DEFAULT_BASE_NODES = (1, 2, 3, 4)
DEFAULT_ARM_NODES = (5, 6, 7, 8, 9)


@dataclass(frozen=True, slots=True)
class SlaveInfo:
    """What the master found at one chain position.

    Attributes:
        position: 1-based EtherCAT position (``master.slaves[position - 1]``).
        name: the name from the slave's SII EEPROM.
        out_size: output process data [bytes] (0 before ``config_map``).
        in_size: input process data [bytes].
        state: AL state when read.
    """

    position: int
    name: str
    out_size: int
    in_size: int
    state: int = 0

    def __str__(self) -> str:
        return (f"#{self.position} {self.name!r} out {self.out_size} B in {self.in_size} B "
                f"{state_name(self.state)}")  # fmt: skip

    @property
    def is_controller(self) -> bool:
        """True when the name is one of a youBot joint controller."""
        return self.name.strip() in CONTROLLERS

    @property
    def has_process_data(self) -> bool:
        """True when the slave exchanges process data."""
        return self.out_size > 0 or self.in_size > 0


@dataclass(frozen=True, slots=True)
class ChainLayout:
    """What the robot config says is on the chain.

    Attributes:
        base: the 4 wheel controllers are present (they come first).
        arm: the 5 arm joint controllers are present.
        base_nodes: node numbers of the wheels, in chain order.
        arm_nodes: node numbers of the arm joints, in chain order.
    """

    base: bool = True
    arm: bool = True
    base_nodes: tuple[int, ...] = DEFAULT_BASE_NODES
    arm_nodes: tuple[int, ...] = DEFAULT_ARM_NODES

    def __post_init__(self) -> None:
        if not (self.base or self.arm):
            raise ConfigError("EtherCAT layout: neither base nor arm present")
        if self.base and len(self.base_nodes) != len(DEFAULT_BASE_NODES):
            raise ConfigError(f"base needs 4 node numbers, got {list(self.base_nodes)}")
        if self.arm and len(self.arm_nodes) != len(DEFAULT_ARM_NODES):
            raise ConfigError(f"arm needs 5 node numbers, got {list(self.arm_nodes)}")
        nodes = self.nodes
        if len(set(nodes)) != len(nodes):
            raise ConfigError(f"EtherCAT layout: node numbers repeat: {list(nodes)}")

    @property
    def nodes(self) -> tuple[int, ...]:
        """Node numbers in chain order."""
        return (self.base_nodes if self.base else ()) + (self.arm_nodes if self.arm else ())

    def roles(self) -> tuple[frozenset[str], ...]:
        """Accepted controller names per controller, in chain order."""
        return ((BASE_CONTROLLERS,) * 4 if self.base else ()) + (
            (ARM_CONTROLLERS,) * 5 if self.arm else ()
        )

    def describe(self) -> str:
        """E.g. ``"base (4) + arm (5)"``."""
        parts = (["base (4)"] if self.base else []) + (["arm (5)"] if self.arm else [])
        return " + ".join(parts)


@dataclass(frozen=True, slots=True)
class ChainMap:
    """Node number -> chain position, and what was found.

    Attributes:
        positions: node -> 1-based slave position.
        slaves: every slave found, in chain order.
    """

    positions: dict[int, int]
    slaves: tuple[SlaveInfo, ...]

    def index(self, node: int) -> int:
        """0-based index of ``node`` in ``master.slaves``."""
        return self.positions[node] - 1


def read_slaves(slaves: Sequence[SlaveLike]) -> tuple[SlaveInfo, ...]:
    """A :class:`SlaveInfo` for each slave pysoem lists."""
    return tuple(
        SlaveInfo(i + 1, str(s.name), len(s.output), len(s.input), int(s.state))
        for i, s in enumerate(slaves)
    )


def describe_chain(infos: Sequence[SlaveInfo]) -> str:
    """One line per slave, for error messages."""
    if not infos:
        return "no slaves"
    return f"{len(infos)} slave(s): " + "; ".join(str(i) for i in infos)


def _refuse(interface: str, layout: ChainLayout, infos: Sequence[SlaveInfo], why: str) -> None:
    raise EtherCATError(
        f"EtherCAT on {interface}: not the expected youBot chain ({why}). Expected "
        f"{layout.describe()} controllers named {'/'.join(sorted(CONTROLLERS))} with "
        f"{COMMAND_SIZE} B out / {STATUS_SIZE} B in; found {describe_chain(infos)}"
    )


def check_names(interface: str, layout: ChainLayout, infos: Sequence[SlaveInfo]) -> list[int]:
    """Positions of the controllers, checked against ``layout`` by name and order.

    Raises:
        EtherCATError: wrong count, wrong controller type for its place, or a foreign slave
            with process data (sizes are known only after ``config_map``).
    """
    foreign = [i for i in infos if not i.is_controller and i.has_process_data]
    if foreign:
        _refuse(interface, layout, infos, f"foreign slave {foreign[0]}")
    controllers = [i for i in infos if i.is_controller]
    roles = layout.roles()
    if len(controllers) != len(roles):
        _refuse(interface, layout, infos, f"{len(controllers)} controllers, need {len(roles)}")
    for info, accepted in zip(controllers, roles, strict=True):
        if info.name.strip() not in accepted:
            _refuse(interface, layout, infos, f"{info} where {'/'.join(sorted(accepted))} belongs")
    return [i.position for i in controllers]


def map_chain(interface: str, layout: ChainLayout, infos: Sequence[SlaveInfo]) -> ChainMap:
    """Check names and process data sizes (after ``config_map``) and map nodes to positions.

    Raises:
        EtherCATError: the chain is not the youBot ``layout`` describes.
    """
    positions = check_names(interface, layout, infos)
    by_position = {i.position: i for i in infos}
    for pos in positions:
        info = by_position[pos]
        if (info.out_size, info.in_size) != (COMMAND_SIZE, STATUS_SIZE):
            _refuse(interface, layout, infos, f"process data of {info}")
    return ChainMap(dict(zip(layout.nodes, positions, strict=True)), tuple(infos))
