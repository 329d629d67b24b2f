"""The part of pysoem this transport uses, as typed protocols, and its lazy import.

pysoem is an optional extra (``pip install 'youbot-hil[ethercat]'``). Nothing here imports
it at module load: :func:`pysoem_master` imports it on first use and turns its absence into
a clear :class:`ConfigError`. The protocols let the transport run against the real
``pysoem.Master`` or against any object that behaves like one (the tests' stand-in).

EtherCAT states and ESC registers below are the values of the EtherCAT standard
(ETG.1000), the same numbers SOEM and pysoem export.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from youbot_hil.common.errors import ConfigError

# --- EtherCAT application-layer states (pysoem.*_STATE) ---------------------------
NONE_STATE = 0x00
INIT_STATE = 0x01
PREOP_STATE = 0x02
BOOT_STATE = 0x03
SAFEOP_STATE = 0x04
OP_STATE = 0x08
STATE_ERROR = 0x10
STATE_ACK = 0x10

# --- ESC registers (configured-address physical access) -------------------------------
REG_SM0 = 0x0800  # sync manager 0: master -> slave mailbox (start u16, length u16, ...)
REG_SM1 = 0x0808  # sync manager 1: slave -> master mailbox
SM_STATUS_OFFSET = 5  # status byte inside an 8-byte sync manager block
SM_MAILBOX_FULL = 0x08  # status bit: the mailbox holds unread data

#: ``receive_processdata`` result when no frame came back (SOEM's EC_NOFRAME).
NO_FRAME = -1


def state_name(state: int) -> str:
    """``"OP"``, ``"SAFEOP+ERROR"``, ... for an AL state byte."""
    names = {NONE_STATE: "NONE", INIT_STATE: "INIT", PREOP_STATE: "PREOP",
             BOOT_STATE: "BOOT", SAFEOP_STATE: "SAFEOP", OP_STATE: "OP"}  # fmt: skip
    base = names.get(state & 0x0F, f"0x{state & 0x0F:x}")
    return base + ("+ERROR" if state & STATE_ERROR else "")


class SlaveLike(Protocol):
    """One slave of ``pysoem.Master.slaves`` (a ``CdefSlave``), as far as we use it."""

    name: str
    output: bytes
    state: int
    is_lost: bool

    @property
    def input(self) -> bytes: ...

    @property
    def al_status(self) -> int: ...

    def write_state(self) -> int: ...

    def state_check(self, expected_state: int, timeout: int = 2000) -> int: ...

    def reconfig(self, timeout: int = 500) -> int: ...

    def recover(self, timeout: int = 500) -> int: ...

    def _fprd(self, address: int, size: int, timeout_us: int = 2000) -> bytes: ...

    def _fpwr(self, address: int, data: bytes, timeout_us: int = 2000) -> Any: ...


class MasterLike(Protocol):
    """``pysoem.Master`` as far as we use it."""

    state: int

    @property
    def slaves(self) -> Sequence[SlaveLike]: ...

    @property
    def expected_wkc(self) -> int: ...

    def open(self, ifname: str) -> None: ...

    def config_init(self) -> int: ...

    def config_map(self) -> int: ...

    def state_check(self, expected_state: int, timeout: int = 50000) -> int: ...

    def read_state(self) -> int: ...

    def write_state(self) -> int: ...

    def send_processdata(self) -> int: ...

    def receive_processdata(self, timeout: int = 2000) -> int: ...

    def close(self) -> None: ...


def pysoem_master() -> MasterLike:
    """A new ``pysoem.Master``; ConfigError when pysoem is not installed."""
    try:
        import pysoem
    except ImportError as exc:
        raise ConfigError(
            "the EtherCAT transport needs pysoem: pip install 'youbot-hil[ethercat]' "
            f"(import failed: {exc})"
        ) from exc
    master: MasterLike = pysoem.Master()
    # Blocking calls (receive with its timeout, mailbox polls) let the control thread run.
    master.always_release_gil = True  # type: ignore[attr-defined]
    return master
