"""Bring slaves back to OP after a link loss, where the slaves allow it.

KUKA's driver closes EtherCAT for good after 100 failed receives. This module does what
SOEM's own examples do in their check loop instead (``simple_test.c`` ``ecatcheck``):

- SAFEOP+ERROR (e.g. the sync-manager watchdog tripped): acknowledge -> SAFEOP;
- SAFEOP: request OP;
- any other state above NONE (INIT, PREOP after a power cycle): reconfigure the slave; when
  that does not reach it (a power cycle also cleared its station address), re-address it by
  position (SOEM's recover) and reconfigure it then;
- NONE and not yet marked lost: check once more, then mark it lost;
- lost: try to recover it (re-assign its station address) once it answers again.

Each pass is cheap when the slaves answer and bounded by the given timeouts when they do
not. The controllers' own communication timeout has stopped their motors meanwhile and
latched flag 0x10000; the transport keeps them disarmed until that flag is cleared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from youbot_hil.driver.ethercat.soem import (
    NONE_STATE,
    OP_STATE,
    SAFEOP_STATE,
    STATE_ACK,
    STATE_ERROR,
    MasterLike,
    SlaveLike,
    state_name,
)


@dataclass
class RecoveryReport:
    """What one pass did, by 1-based slave position.

    Attributes:
        states: state of each slave read at the start of the pass.
        actions: position -> what was done ("ack", "op", "reconfig", "lost", "recovered").
    """

    states: dict[int, int] = field(default_factory=dict)
    actions: dict[int, str] = field(default_factory=dict)

    @property
    def all_operational(self) -> bool:
        """True when every slave read OP and nothing had to be done."""
        return not self.actions and all(s == OP_STATE for s in self.states.values())

    def __str__(self) -> str:
        parts = [f"#{p} {state_name(s)}" + (f" -> {self.actions[p]}" if p in self.actions else "")
                 for p, s in sorted(self.states.items())]  # fmt: skip
        return ", ".join(parts) if parts else "no slaves"


def recover_pass(
    master: MasterLike, positions: Sequence[int], timeout_us: int = 500
) -> RecoveryReport:
    """One state-check and recovery pass over the slaves at ``positions`` (1-based)."""
    report = RecoveryReport()
    master.read_state()
    for pos in positions:
        slave = master.slaves[pos - 1]
        state = int(slave.state)
        report.states[pos] = state
        if state != OP_STATE:
            action = _step(slave, state, timeout_us)
            if action:
                report.actions[pos] = action
        if slave.is_lost:
            if int(slave.state) == NONE_STATE:
                if slave.recover(timeout_us) > 0:
                    slave.is_lost = False
                    report.actions[pos] = "recovered"
            else:
                slave.is_lost = False
                report.actions[pos] = "found"
    return report


def _step(s: SlaveLike, state: int, timeout_us: int) -> str:
    if state == SAFEOP_STATE | STATE_ERROR:
        s.state = SAFEOP_STATE | STATE_ACK
        s.write_state()
        return "ack"
    if state == SAFEOP_STATE:
        s.state = OP_STATE
        s.write_state()
        return "op"
    if state > NONE_STATE:
        if s.reconfig(timeout_us) > 0:
            s.is_lost = False
            return "reconfig"
        # A power-cycled slave answers by position but has lost its station address, so
        # the reconfiguration (by station address) cannot reach it: give it back first.
        if s.recover(timeout_us) > 0 and s.reconfig(timeout_us) > 0:
            s.is_lost = False
            return "readdressed"
        return "reconfig"
    if not s.is_lost:
        s.state_check(OP_STATE, timeout_us)
        if int(s.state) == NONE_STATE:
            s.is_lost = True
            return "lost"
    return ""
