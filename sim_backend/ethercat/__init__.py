"""An emulated youBot EtherCAT chain behind a raw socket (real SOEM talks to it over veth).

- ``frame``: the EtherCAT frame/datagram codec;
- ``sii``: the slaves' SII EEPROM images;
- ``esc``: one EtherCAT slave controller (registers, state machine, SMs, FMMUs, EEPROM);
- ``youbot_slaves``: the youBot's slaves (identities, joint firmware = ``MotorController``);
- ``chain``: the slaves in line, serving every datagram of a frame;
- ``faults``: fault injection;
- ``server``: the AF_PACKET socket loop.
"""

from __future__ import annotations

from youbot_hil.sim_backend.ethercat.chain import ChainStats, EmulatedChain
from youbot_hil.sim_backend.ethercat.faults import EthercatFaults
from youbot_hil.sim_backend.ethercat.server import EthercatServer, LatencyStats
from youbot_hil.sim_backend.ethercat.youbot_slaves import BuiltChain, ChainSpec, build_chain

__all__ = [
    "BuiltChain",
    "ChainSpec",
    "ChainStats",
    "EmulatedChain",
    "EthercatFaults",
    "EthercatServer",
    "LatencyStats",
    "build_chain",
]
