"""The youBot gripper: two bars on the joint-5 controller, commanded by TMCL mailbox.

Each bar ``motor`` 0 and 1 takes an absolute MVP to ``spacing_to_counts(spacing)`` counts
(one bar's travel is half the spacing; its full travel is ``counts_full_travel``). Reading
is GAP 1 (actual position) of both bars. Mailbox calls block for up to ``timeout`` [s].
"""

from __future__ import annotations

from youbot_hil.common.errors import BusError, DeviceFault, MailboxError
from youbot_hil.driver.limits import require_finite
from youbot_hil.driver.specs import GRIPPER, GripperSpec
from youbot_hil.driver.tmcl import (
    GRIPPER_BAR_LEFT,
    GRIPPER_BAR_RIGHT,
    MailboxRequest,
    TmclCommand,
    TmclParam,
    get_param,
)
from youbot_hil.driver.transport import Transport

MVP_ABSOLUTE = 0
BARS = (GRIPPER_BAR_LEFT, GRIPPER_BAR_RIGHT)


class Gripper:
    """Finger spacing [m] of the youBot gripper over a transport's mailbox.

    Args:
        transport: the arm's transport.
        spec: gripper constants (node of the joint-5 controller, travel, counts).
        timeout: wait for one mailbox reply [s].
    """

    def __init__(
        self, transport: Transport, spec: GripperSpec = GRIPPER, timeout: float = 0.1
    ) -> None:
        self.transport = transport
        self.spec = spec
        self.timeout = timeout

    def set_spacing(self, spacing: float) -> None:
        """Move both bars to a finger spacing [m] in 0..max_spacing.

        Raises:
            CommandError: NaN, inf or outside the travel.
            DeviceFault: the controller did not accept the move.
        """
        counts = self.spec.spacing_to_counts(require_finite("gripper", "spacing", spacing))
        for bar in BARS:
            self._call(MailboxRequest(TmclCommand.MVP, MVP_ABSOLUTE, bar, counts))

    def open(self) -> None:
        """Open fully (spacing = max_spacing)."""
        self.set_spacing(self.spec.max_spacing)

    def close(self) -> None:
        """Close fully (spacing 0)."""
        self.set_spacing(0.0)

    def spacing(self) -> float:
        """Measured finger spacing [m]: the two bar travels added."""
        counts = sum(self._call(get_param(TmclParam.ACTUAL_POSITION, bar)) for bar in BARS)
        return self.spec.counts_to_spacing(counts) / 2.0

    def _call(self, request: MailboxRequest) -> int:
        try:
            return self.transport.mailbox(self.spec.node, request, self.timeout).value
        except (MailboxError, BusError) as exc:
            raise DeviceFault(f"gripper: {exc}", self.spec.node) from exc


__all__ = ["Gripper"]
