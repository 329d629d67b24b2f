"""Bus plausibility: every controller reply is a suspect (SAFETY.md, docs/bus-plausibility.md).

Per axis and per ``read()``, from the axis' :class:`JointSpec`, the device period and the
:class:`DeviceConfig` margins (defaults in brackets):

- POSITION_JUMP: the reported position moved further since the node's last status than the
  axis can at ``max_velocity * (1 + overspeed_margin)`` in ``dt + period`` (``dt``: time
  since that status [s]; one period of timing slack), plus ``jump_margin_ticks`` [16]. The
  step is taken modulo 2**32 (an int32 encoder may wrap). The implausible status is not
  taken: the joint state keeps the last plausible one. A SET_POSITION_TO_REFERENCE the
  device sends opens a window of ``REBASE_CYCLES`` periods in which the next status is a new
  reference instead (homing).
- DUPLICATE_NODE: a second, different STATUS for the node in one receive, on
  ``duplicate_cycles`` [3] consecutive receives (CAN: ``ReceiveReport.answers``).
- OVERSPEED: ``|v| > max_velocity * (1 + overspeed_margin [0.1])`` + one rpm, on
  ``overspeed_cycles`` [3] consecutive statuses.
- FOLLOWING_ERROR: ``|v - v_cmd| > max_acceleration * following_lag_cycles [3] * period
  + following_margin [0.1] * max_velocity`` on ``following_cycles`` [5] consecutive
  statuses, for an axis the device commands in velocity (not torque) and that is not pushing
  into its stop on purpose (drive-to-stop homing).
- MODE_MISMATCH: fresh flags report a motion mode (velocity / position / torque bit) that
  is none of the modes the device commanded in the last two cycles, on ``mode_cycles`` [2]
  consecutive fresh flags. No mode bit (stopped, timed out) says nothing.
- RX_FLOOD: the receive hit its budget (``ReceiveReport.over_budget``) on
  ``rx_flood_cycles`` [3] consecutive reads.

Plain ints and floats, preallocated lists: the arm runs this every 4 ms on an Atom.
"""

from __future__ import annotations

from collections.abc import Sequence

from youbot_hil.driver.devices.types import DeviceConfig, StopKind
from youbot_hil.driver.process_image import ControllerMode, JointStatus, StatusFlag
from youbot_hil.driver.specs import TWO_PI, JointSpec

#: The most frames one COMMAND draws from a controller: FLAGS, TARGETS, RAMP, STATUS.
REPLY_FRAMES = 4
#: Periods after a SET_POSITION_TO_REFERENCE during which a status rebases the jump check.
REBASE_CYCLES = 3

_MOTION_BITS = int(StatusFlag.VELOCITY_MODE | StatusFlag.POSITION_MODE | StatusFlag.TORQUE_MODE)
_MODE_OF_BITS = {
    int(StatusFlag.VELOCITY_MODE): ControllerMode.VELOCITY,
    int(StatusFlag.POSITION_MODE): ControllerMode.POSITION,
    int(StatusFlag.TORQUE_MODE): ControllerMode.CURRENT,
}
_MOTION_MODES = frozenset(_MODE_OF_BITS.values())
_BITS_OF_MODE = {mode: bits for bits, mode in _MODE_OF_BITS.items()}

Violation = tuple[StopKind, str, int | None]
"""A failed check: the fault kind, its reason, the node (None: the whole device)."""


def receive_budget(config: DeviceConfig, nodes: int) -> int:
    """Frames of a device's ``nodes`` decoded per ``read()``: headroom x 4 x nodes."""
    return config.rx_headroom * REPLY_FRAMES * nodes


class Plausibility:
    """The bounds and the consecutive-cycle counters of one device's checks.

    Args:
        specs: the axes, in axis order.
        config: margins, cycle counts and the period [s].
    """

    def __init__(self, specs: Sequence[JointSpec], config: DeviceConfig) -> None:
        self.specs = tuple(specs)
        self.config = config
        self.budget = receive_budget(config, len(self.specs))
        fast = 1.0 + config.overspeed_margin
        #: position-jump speed [ticks/s] per axis
        self.jump_speed = [s.max_velocity * fast / (s.gear_ratio * TWO_PI) * s.ticks_per_rev
                           for s in self.specs]  # fmt: skip
        #: overspeed bound [rad/s] per axis (one rpm of quantization added)
        self.overspeed = [s.max_velocity * fast + abs(s.rpm_to_velocity(1)) for s in self.specs]
        lag = config.following_lag_cycles * config.period
        #: following-error bound [rad/s] per axis
        self.following = [
            s.max_acceleration * lag + config.following_margin * s.max_velocity
            + abs(s.rpm_to_velocity(1))
            for s in self.specs
        ]  # fmt: skip
        n = len(self.specs)
        self._over = [0] * n
        self._follow = [0] * n
        self._dup = [0] * n
        self._mode = [0] * n
        self._flood = 0
        self.rebase_until = [0.0] * n

    def reset(self) -> None:
        """Clear every counter (configure, reset_fault)."""
        n = len(self.specs)
        self._over, self._follow, self._dup, self._mode = [0] * n, [0] * n, [0] * n, [0] * n
        self._flood = 0
        self.rebase_until = [0.0] * n

    def rebase(self, i: int, now: float) -> None:
        """Axis ``i`` was sent SET_POSITION_TO_REFERENCE at ``now`` [s]."""
        self.rebase_until[i] = now + REBASE_CYCLES * self.config.period

    def position_jump(
        self, i: int, status: JointStatus, last: JointStatus | None, dt: float, now: float
    ) -> str | None:
        """Why ``status`` cannot follow ``last`` (``dt`` [s] later), or None."""
        if last is None or now <= self.rebase_until[i]:
            return None
        step = ((status.position - last.position + 2**31) & 0xFFFFFFFF) - 2**31
        bound = self.jump_speed[i] * ((0.0 if dt < 0.0 else dt) + self.config.period)
        bound += self.config.jump_margin_ticks
        if abs(step) <= bound:
            return None
        spec = self.specs[i]
        return (
            f"{spec.name}: position stepped {step} ticks ({spec.ticks_to_angle(step):+.4f} rad) "
            f"in {dt * 1e3:.1f} ms, more than {bound:.0f} ticks (velocity limit "
            f"{spec.max_velocity:.3f} rad/s + {self.config.overspeed_margin:.0%}); "
            f"reported {status.position} ticks, not taken"
        )

    def check_axis(
        self,
        i: int,
        status: JointStatus,
        velocity: float,
        commanded: float | None,
        modes: tuple[ControllerMode, ControllerMode],
        fresh_flags: bool,
        answers: int,
    ) -> Violation | None:
        """Duplicate answer, overspeed, following error and mode of axis ``i``'s status.

        Args:
            status: the status taken this read.
            velocity: its velocity [rad/s] (``JointSpec.rpm_to_velocity`` of
                ``status.velocity``, which the device has converted already).
            commanded: the velocity in force [rad/s], or None (torque, homing push: no
                following-error check).
            modes: controller modes the device sent this cycle and the one before.
            fresh_flags: ``status.flags`` came with this read.
            answers: distinct STATUS answers for the node in this read (0: unknown).
        """
        cfg = self.config
        dup = self._dup[i] = self._dup[i] + 1 if answers > 1 else 0
        if dup >= cfg.duplicate_cycles:
            spec = self.specs[i]
            return (StopKind.DUPLICATE_NODE,
                    f"{spec.name}: {answers} different STATUS answers in one cycle for "
                    f"{dup} cycles: a second controller with node number {spec.node}, "
                    "or a second master it answers", spec.node)  # fmt: skip
        v = velocity
        over = self._over[i] = self._over[i] + 1 if abs(v) > self.overspeed[i] else 0
        if over >= cfg.overspeed_cycles:
            spec = self.specs[i]
            return (StopKind.OVERSPEED,
                    f"{spec.name}: velocity {v:+.3f} rad/s beyond {self.overspeed[i]:.3f} "
                    f"rad/s (limit {spec.max_velocity:.3f} + {cfg.overspeed_margin:.0%}) for "
                    f"{over} cycles", spec.node)  # fmt: skip
        if commanded is None:
            self._follow[i] = 0
        else:
            err = v - commanded
            follow = self._follow[i] = self._follow[i] + 1 if abs(err) > self.following[i] else 0
            if follow >= cfg.following_cycles:
                spec = self.specs[i]
                return (StopKind.FOLLOWING_ERROR,
                        f"{spec.name}: velocity {v:+.3f} rad/s, commanded {commanded:+.3f} "
                        f"rad/s: following error {err:+.3f} beyond {self.following[i]:.3f} "
                        f"rad/s for {follow} cycles", spec.node)  # fmt: skip
        if not fresh_flags:
            return None
        bits = status.flags & _MOTION_BITS
        if bits == 0 or bits == _BITS_OF_MODE.get(modes[0]):  # the usual case, inline
            self._mode[i] = 0
            return None
        return self._check_mode(i, status.flags, modes)

    def _check_mode(
        self, i: int, flags: int, modes: tuple[ControllerMode, ControllerMode]
    ) -> Violation | None:
        bits = flags & _MOTION_BITS
        reported = _MODE_OF_BITS.get(bits)
        if bits == 0 or (reported is not None and reported in modes):  # the usual case
            self._mode[i] = 0
            return None
        expected = [m for m in modes if m in _MOTION_MODES]
        if not expected:
            self._mode[i] = 0
            return None
        self._mode[i] += 1
        if self._mode[i] < self.config.mode_cycles:
            return None
        spec = self.specs[i]
        shown = reported.name if reported is not None else f"bits 0x{bits:x}"
        return (StopKind.MODE_MISMATCH,
                f"{spec.name}: controller reports {shown} mode, the driver commands "
                f"{'/'.join(sorted({m.name for m in expected}))} "
                f"({self._mode[i]} fresh flags in a row): another master?", spec.node)  # fmt: skip

    def check_receive(self, over_budget: bool, parsed: int, unparsed: int) -> Violation | None:
        """RX_FLOOD when the receive hit its budget on ``rx_flood_cycles`` reads in a row."""
        self._flood = self._flood + 1 if over_budget else 0
        if self._flood < self.config.rx_flood_cycles:
            return None
        return (StopKind.RX_FLOOD,
                f"receive over its budget of {self.budget} frames for {self._flood} reads "
                f"({parsed} decoded, {unparsed} drained unparsed in the last)", None)  # fmt: skip
