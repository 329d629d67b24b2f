"""The youBot over EtherCAT (pysoem, optional extra ``ethercat``).

``EthercatTransport`` implements :class:`youbot_hil.driver.transport.Transport`; pysoem is
imported only when a transport is opened without a master object of its own.
"""

from __future__ import annotations

from youbot_hil.driver.ethercat.chain import (
    ARM_CONTROLLERS,
    BASE_CONTROLLERS,
    ChainLayout,
    ChainMap,
    SlaveInfo,
)
from youbot_hil.driver.ethercat.mailbox import (
    FirmwareVersion,
    ModuleAddress,
    decode_firmware,
    decode_reply,
    encode_request,
)
from youbot_hil.driver.ethercat.stats import CycleStats
from youbot_hil.driver.ethercat.transport import EthercatTransport, LinkState, is_stop

__all__ = [
    "ARM_CONTROLLERS",
    "BASE_CONTROLLERS",
    "ChainLayout",
    "ChainMap",
    "CycleStats",
    "EthercatTransport",
    "FirmwareVersion",
    "LinkState",
    "ModuleAddress",
    "SlaveInfo",
    "decode_firmware",
    "decode_reply",
    "encode_request",
    "is_stop",
]
