"""The project's one exception tree.

Every error the project raises on purpose derives from :class:`YoubotHilError`,
so an application can catch the whole project with one ``except``. Each layer
has its own branch; subclass the branch of your layer, never ``Exception``.
Messages carry context: which node, which frame, which value, what was valid.
"""

from __future__ import annotations


class YoubotHilError(Exception):
    """Root of every error raised by youbot-hil."""


class ConfigError(YoubotHilError, ValueError):
    """A configuration file or argument is missing, unreadable or invalid."""


class CommandError(YoubotHilError, ValueError):
    """A command was refused: NaN, inf, out of range, or wrong shape.

    The layer that raises it has already commanded a safe stop.
    """


# --- driver layer -------------------------------------------------------------
class DriverError(YoubotHilError):
    """Errors of the motor-interface layer (youbot_hil.driver)."""


class FrameError(DriverError, ValueError):
    """A CAN frame, process image or mailbox message could not be decoded."""


class BusError(DriverError):
    """The bus (python-can or EtherCAT) failed to open, send or receive."""


class DeviceStateError(DriverError):
    """An operation is not allowed in the device's current lifecycle state."""


class DeviceFault(DriverError):
    """A device went to FAULT: a node went silent, reported an error, or a limit tripped.

    Attributes:
        node: the node (slave) number that caused the fault, or None for the whole device.
        reason: a short human-readable reason.
    """

    def __init__(self, reason: str, node: int | None = None) -> None:
        self.node = node
        self.reason = reason
        where = f"node {node}: " if node is not None else ""
        super().__init__(f"{where}{reason}")


class MailboxError(DriverError):
    """A TMCL mailbox request timed out or was answered with an error status."""


class MailboxTimeout(MailboxError):
    """No TMCL reply within the timeout: the request or its reply may have been lost on the
    bus, or the node is gone. A device retries an idempotent configuration request
    (``DeviceConfig.mailbox_attempts``) before it gives up."""


class EtherCATError(BusError):
    """The EtherCAT master could not find, check or keep the youBot's slaves."""


# --- mocap layer ----------------------------------------------------------------
class MocapError(YoubotHilError):
    """Errors of the motion-capture layer (mocap)."""


class NatNetDecodeError(MocapError, ValueError):
    """A NatNet packet is truncated, oversized or malformed."""


class MocapTimeout(MocapError):
    """MoCap data stopped arriving or went stale for longer than allowed."""


class MocapInconsistent(MocapError):
    """MoCap poses persistently disagree with the odometry prediction (a spoof, a swapped
    rigid body, or a base that was pushed): the pose gate latched (MOCAP_INCONSISTENT)."""


# --- control layer ----------------------------------------------------------------
class ControlError(YoubotHilError):
    """Errors of the control layer (model, tasks, solvers, agent, coordinator)."""


class ModelError(ControlError):
    """The robot model could not be built or a frame/joint name is unknown."""


class SolverError(ControlError):
    """A TPIK or QP solve failed (infeasible, non-finite result)."""


class WireError(ControlError, ValueError):
    """An agent/coordinator packet is malformed, truncated or oversized."""


class AuthError(WireError):
    """An agent/coordinator packet failed authentication or replay checks."""


class CoordinationError(ControlError):
    """The cooperative group stopped: lost agent, stale report, agent fault."""
