"""The tests' network namespace with a veth pair: youbot_hil.tools.rehearse.veth."""

from youbot_hil.tools.rehearse.veth import (
    EMULATOR_IF,
    MASTER_IF,
    NetNamespace,
    unavailable_reason,
)

__all__ = ["EMULATOR_IF", "MASTER_IF", "NetNamespace", "unavailable_reason"]
