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
    FAULT: a node went silent, reported error flags or over-current, the bus failed, or a
        reply failed a plausibility check (position jump, duplicate node, overspeed,
        following error, mode mismatch, receive flood); every motor ramps to zero and then
        holds zero. ``reset_fault()`` -> CONFIGURED.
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
    # bus plausibility (docs/bus-plausibility.md): a controller reply that cannot be true
    POSITION_JUMP = "position jump"
    DUPLICATE_NODE = "duplicate node"
    OVERSPEED = "overspeed"
    FOLLOWING_ERROR = "following error"
    MODE_MISMATCH = "mode mismatch"
    RX_FLOOD = "receive flood"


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
        mailbox_attempts: tries of one configuration request while it times out (a lost
            frame on a lossy bus costs one ``mailbox_timeout``; a dead node faults the
            device after ``mailbox_attempts`` of them).
        period: nominal cycle time [s]; the braking envelope never assumes a shorter one.
        max_step: longest time step used for one acceleration step [s] (a late cycle does
            not allow a bigger jump than this).
        brake_cycles: the braking envelope assumes each command may act this many cycles
            (2: one lost command or one late status does not carry an axis past a limit).
        over_current_cycles: consecutive cycles above the current limit before a fault.
        fault_flags: status bits that fault the device (default: all error bits).
        position_gain: gain of driver-side position targets [1/s].
        stop_epsilon: a commanded velocity below this counts as stopped [rad/s].

    Bus plausibility (docs/bus-plausibility.md; each check faults the device with its own
    :class:`StopKind`; the bounds come from each axis' :class:`JointSpec` and ``period``):

    Attributes:
        overspeed_margin: OVERSPEED when ``|v| > max_velocity * (1 + margin)`` (plus one
            rpm of quantization) [1]; also the speed the POSITION_JUMP bound allows.
        overspeed_cycles: ... for this many consecutive statuses.
        jump_margin_ticks: POSITION_JUMP when a step exceeds the fastest plausible motion
            ``max_velocity * (1 + overspeed_margin) * (dt + period)`` by more than this
            [ticks] (``dt``: time since the node's last status; one period of timing slack).
        following_lag_cycles: FOLLOWING_ERROR bound, part 1: the reply may lag the command
            by this many cycles, during which the command moves by ``max_acceleration``
            per second [cycles]. The controller's own ramp (TMCL param 11) must be at least
            the driver's ``max_acceleration`` (the simulated firmware: twice it).
        following_margin: bound, part 2, as a fraction of ``max_velocity`` [1].
        following_cycles: consecutive statuses beyond the bound before the fault.
        duplicate_cycles: DUPLICATE_NODE after this many consecutive receives with a
            second, different STATUS for a node (a lost frame is a missing answer, never a
            second one; a delayed one can make one cycle look doubled).
        mode_cycles: MODE_MISMATCH after this many consecutive fresh flags that report a
            motion mode (velocity/position/torque bit) other than the ones commanded in
            the last two cycles.
        rx_headroom: receive budget K = ``rx_headroom * REPLY_FRAMES * nodes`` frames of
            the device's nodes decoded per ``read()`` (``REPLY_FRAMES`` = 4: FLAGS,
            TARGETS, RAMP, STATUS, the most one COMMAND draws); at most 4 K frames taken
            off the bus in all.
        rx_flood_cycles: RX_FLOOD after this many consecutive reads over the budget.
    """

    app_timeout: float = 0.05
    node_timeout_cycles: int = 5
    controller_timeout: float = 0.1
    mailbox_timeout: float = 0.1
    mailbox_attempts: int = 3
    period: float = 0.004
    max_step: float = 0.02
    brake_cycles: int = 2
    over_current_cycles: int = 3
    fault_flags: int = int(ERROR_FLAGS)
    position_gain: float = 10.0
    stop_epsilon: float = 1e-9
    overspeed_margin: float = 0.1
    overspeed_cycles: int = 3
    jump_margin_ticks: int = 16
    following_lag_cycles: int = 3
    following_margin: float = 0.1
    following_cycles: int = 5
    duplicate_cycles: int = 3
    mode_cycles: int = 2
    rx_headroom: int = 2
    rx_flood_cycles: int = 3

    def __post_init__(self) -> None:
        times = (self.app_timeout, self.period, self.max_step, self.mailbox_timeout)
        if not all(math.isfinite(t) and t > 0 for t in times):
            raise ConfigError(f"device config: timeouts and periods must be > 0, got {times}")
        if not (math.isfinite(self.controller_timeout) and self.controller_timeout >= 0):
            raise ConfigError("device config: controller_timeout must be >= 0")
        if min(self.node_timeout_cycles, self.over_current_cycles, self.brake_cycles,
               self.mailbox_attempts) < 1:  # fmt: skip
            raise ConfigError("device config: cycle counts and mailbox_attempts must be >= 1")
        if not self.position_gain > 0:
            raise ConfigError("device config: position_gain must be > 0")
        counts = (self.overspeed_cycles, self.following_lag_cycles, self.following_cycles,
                  self.duplicate_cycles, self.mode_cycles, self.rx_headroom,
                  self.rx_flood_cycles)  # fmt: skip
        if min(counts) < 1 or self.jump_margin_ticks < 0:
            raise ConfigError(f"device config: plausibility cycle counts must be >= 1: {counts}")
        for name in ("overspeed_margin", "following_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ConfigError(f"device config: {name} = {value!r} outside 0..1")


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
