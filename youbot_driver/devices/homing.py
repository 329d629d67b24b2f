"""Homing of the arm: where each joint's zero (its mechanical stop) is.

MANUAL (default, as KUKA's operating instructions ask): the operator moves the joints to
their stops with the drives off; ``Arm.home()`` then makes the current position the
reference (controller mode SET_POSITION_TO_REFERENCE, value 0).

DRIVE_TO_STOP (the official driver's calibration, only on explicit request): each joint
drives toward its stop at one joint revolution per minute (``1/gear`` motor rpm) until its
current exceeds the joint's threshold (J1 2.0 A, J2 0.5, J3 1.0, J4 0.5, J5 0.5), then it
stops and its encoder is set to 0. Unlike the official driver, a joint only counts as
stalled when it also stopped moving, on two reads in a row (no zero from a current spike).
Position limits are not applied to a joint while it homes (it has to leave its range to
reach the stop); velocity and acceleration limits are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

from youbot_hil.common.errors import ConfigError
from youbot_hil.driver.specs import JointSpec

#: One joint revolution per minute [rad/s]: the official driver's 1/gear motor rpm.
HOMING_SPEED = 2.0 * math.pi / 60.0
#: A joint counts as stalled below this fraction of the homing speed.
STALL_SPEED_RATIO = 0.25
#: Consecutive reads a joint must stall (current above threshold, no motion) to be home.
CONFIRM_CYCLES = 2
#: Longest time a drive-to-stop homing may take before the arm faults [s].
HOMING_TIMEOUT = 120.0


class HomingMethod(Enum):
    """How the arm finds its zero."""

    MANUAL = "manual"
    DRIVE_TO_STOP = "drive-to-stop"


def homing_direction(spec: JointSpec) -> float:
    """+1 or -1: the direction from the joint's range toward its zero (the stop)."""
    if spec.lower is None or spec.upper is None:
        raise ConfigError(f"{spec.name}: a joint without position limits cannot be homed")
    return -1.0 if spec.lower >= 0.0 else 1.0


@dataclass
class DriveToStop:
    """Progress of a drive-to-stop homing, one entry per joint.

    Attributes:
        directions: +1/-1 toward each stop.
        thresholds: current thresholds [A].
        speed: homing speed [rad/s].
        timeout: longest duration [s].
        started: ``now`` of the first cycle [s], None before it.
        done: joints that reached their stop.
    """

    directions: tuple[float, ...]
    thresholds: tuple[float, ...]
    speed: float = HOMING_SPEED
    timeout: float = HOMING_TIMEOUT
    started: float | None = None
    done: list[bool] = field(default_factory=list)
    stalled: list[int] = field(default_factory=list)

    @classmethod
    def for_joints(
        cls,
        specs: Sequence[JointSpec],
        speed: float = HOMING_SPEED,
        timeout: float = HOMING_TIMEOUT,
    ) -> DriveToStop:
        """Homing of ``specs`` with their ``homing_current`` thresholds."""
        if not (math.isfinite(speed) and speed > 0 and timeout > 0):
            raise ConfigError(f"homing speed {speed} and timeout {timeout} must be > 0")
        if any(s.homing_current <= 0 for s in specs):
            raise ConfigError("every joint needs a homing current threshold > 0")
        return cls(
            tuple(homing_direction(s) for s in specs),
            tuple(s.homing_current for s in specs),
            speed,
            timeout,
            done=[False] * len(specs),
        )

    def velocity(self, i: int) -> float:
        """Homing velocity of joint ``i`` [rad/s] (0 once it is done)."""
        return 0.0 if self.done[i] else self.directions[i] * self.speed

    def update(self, currents: Sequence[float], velocities: Sequence[float]) -> list[int]:
        """Mark joints that stalled in their stop; returns the new ones.

        A joint has stalled when its |current| [A] is at or above its threshold while its
        measured |velocity| [rad/s] is below ``STALL_SPEED_RATIO`` of the homing speed, for
        ``CONFIRM_CYCLES`` reads in a row: a current spike while the joint still moves (an
        acceleration transient, a late cycle) does not set a wrong zero.
        """
        if not self.stalled:
            self.stalled = [0] * len(self.done)
        slow = self.speed * STALL_SPEED_RATIO
        new = []
        for i, (amps, vel, limit) in enumerate(
            zip(currents, velocities, self.thresholds, strict=True)
        ):
            if self.done[i]:
                continue
            self.stalled[i] = self.stalled[i] + 1 if abs(amps) >= limit and abs(vel) < slow else 0
            if self.stalled[i] >= CONFIRM_CYCLES:
                self.done[i] = True
                new.append(i)
        return new

    @property
    def finished(self) -> bool:
        """True when every joint reached its stop."""
        return all(self.done)

    def expired(self, now: float) -> bool:
        """True when the homing ran longer than ``timeout``."""
        return self.started is not None and now - self.started > self.timeout
