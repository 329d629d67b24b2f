"""Typed messages of the devices: lifecycle state, configuration, joint states, fault records."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.process_image import ERROR_FLAGS, JointCommand


class DeviceState(Enum):
    """Lifecycle of a device.

    CONNECTED: built on a transport, sends nothing. ``configure()`` -> CONFIGURED.
    CONFIGURED: controllers set up; the device sends zero velocity every cycle.
        ``enable()`` -> ENABLED.
    ENABLED: commands flow, shaped by the limits.
        ``stop()``, the application watchdog or a refused command -> STOPPING.
    STOPPING: every motor ramps to zero at its deceleration, then -> CONFIGURED
        (an explicit ``enable()`` is needed to move again).
    FAULT: a node went silent, reported error flags or over-current, or the bus failed;
        every motor ramps to zero and then holds zero. ``reset_fault()`` -> CONFIGURED.
    """

    CONNECTED = "connected"
    CONFIGURED = "configured"
    ENABLED = "enabled"
    STOPPING = "stopping"
    FAULT = "fault"


class StopKind(Enum):
    """Why a device stopped."""

    USER = "stop requested"
    APPLICATION_WATCHDOG = "application watchdog"
    COMMAND_REFUSED = "command refused"
    NODE_SILENT = "node silent"
    NODE_ERROR = "node error flags"
    OVER_CURRENT = "over-current"
    BUS = "bus error"
    HOMING = "homing failed"


@dataclass(frozen=True, slots=True)
class DeviceConfig:
    """Timing and watchdog settings of a device. Times in seconds.

    Attributes:
        app_timeout: application watchdog: longest time between two ``set_*`` commands
            while ENABLED before the device ramps every motor to zero [s].
        node_timeout_cycles: node watchdog: consecutive ``read()`` cycles without a status
            from a node before the device faults.
        controller_timeout: the controllers' own communication timeout, written to TMCL
            parameter 90 by ``configure()`` [s]; 0 leaves it alone.
        mailbox_timeout: wait for one TMCL reply [s].
        period: nominal cycle time [s]; the braking envelope never assumes a shorter one.
        max_step: longest time step used for one acceleration step [s] (a late cycle does
            not allow a bigger jump than this).
        brake_cycles: the braking envelope assumes each command may act this many cycles
            (2: one lost command or one late status does not carry an axis past a limit).
        over_current_cycles: consecutive cycles above the current limit before a fault.
        fault_flags: status bits that fault the device (default: all error bits).
        position_gain: gain of driver-side position targets [1/s].
        stop_epsilon: a commanded velocity below this counts as stopped [rad/s].
    """

    app_timeout: float = 0.05
    node_timeout_cycles: int = 5
    controller_timeout: float = 0.1
    mailbox_timeout: float = 0.1
    period: float = 0.004
    max_step: float = 0.02
    brake_cycles: int = 2
    over_current_cycles: int = 3
    fault_flags: int = int(ERROR_FLAGS)
    position_gain: float = 10.0
    stop_epsilon: float = 1e-9

    def __post_init__(self) -> None:
        times = (self.app_timeout, self.period, self.max_step, self.mailbox_timeout)
        if not all(math.isfinite(t) and t > 0 for t in times):
            raise ConfigError(f"device config: timeouts and periods must be > 0, got {times}")
        if not (math.isfinite(self.controller_timeout) and self.controller_timeout >= 0):
            raise ConfigError("device config: controller_timeout must be >= 0")
        if min(self.node_timeout_cycles, self.over_current_cycles, self.brake_cycles) < 1:
            raise ConfigError("device config: cycle counts must be >= 1")
        if not self.position_gain > 0:
            raise ConfigError("device config: position_gain must be > 0")


@dataclass(frozen=True, slots=True)
class JointStates:
    """Measured state of a device's axes, in SI units, in axis order.

    Attributes:
        names: axis names.
        positions: joint/wheel angles [rad].
        velocities: angular velocities [rad/s].
        currents: motor currents in the axis direction [A].
        torques: joint torques from the currents [Nm] (motor torque through the gear).
        flags: raw error/status bits per axis.
        stamp: ``now`` of the ``read()`` that last updated them [s] (nan before any).
    """

    names: tuple[str, ...]
    positions: tuple[float, ...]
    velocities: tuple[float, ...]
    currents: tuple[float, ...]
    torques: tuple[float, ...]
    flags: tuple[int, ...]
    stamp: float = math.nan


@dataclass(frozen=True, slots=True)
class FaultRecord:
    """A readable record of why a device stopped or faulted.

    Attributes:
        time: ``now`` when it happened [s].
        kind: the category.
        reason: human-readable reason (names the node, the flags, the values).
        node: node number, or None for the whole device.
        state_before: the lifecycle state the device was in.
        last_commands: the last output images sent, node -> command.
    """

    time: float
    kind: StopKind
    reason: str
    node: int | None = None
    state_before: DeviceState = DeviceState.ENABLED
    last_commands: dict[int, JointCommand] = field(default_factory=dict)

    def __str__(self) -> str:
        where = f"node {self.node}: " if self.node is not None else ""
        cmds = ", ".join(f"{n}:{c.mode.name}({c.value})" for n, c in self.last_commands.items())
        return (
            f"t={self.time:.4f}s {self.kind.value} in {self.state_before.value}: "
            f"{where}{self.reason} [last commands {cmds or 'none'}]"
        )
