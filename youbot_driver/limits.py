"""Per-axis command shaping at the lowest software layer: whatever the caller asks, the
commands that leave the driver respect the velocity, acceleration, position and current
limits of each axis.

Model: a velocity command is held for one cycle of ``dt`` [s] (zero-order hold) and the
next one may differ from it by at most ``a * dt``. The position-limit braking envelope is the
discrete-time form of ``v <= sqrt(2 a d)``::

    v * dt + v**2 / (2 a) <= d   <=>   v <= a * (sqrt(dt**2 + 2 d / a) - dt)

It is slightly stricter than ``sqrt(2 a d)`` (equal as ``dt -> 0``) and, unlike it, provably
keeps the axis inside its limit when the commands are sampled: from the envelope speed, one
deceleration step of ``a * dt`` always lands inside the next cycle's envelope.

NaN, inf, and positions outside the joint range are refused with :class:`CommandError`;
velocities and currents beyond their limits are saturated (that is what a limit does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.driver.specs import JointSpec


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """The limits of one axis.

    Attributes:
        name: axis name, for messages.
        lower, upper: position limits [rad], or None (a wheel).
        max_velocity: velocity limit [rad/s].
        max_acceleration: acceleration and deceleration limit [rad/s^2].
        max_current: motor current limit [A].
    """

    name: str
    lower: float | None
    upper: float | None
    max_velocity: float
    max_acceleration: float
    max_current: float

    def __post_init__(self) -> None:
        positives = (self.max_velocity, self.max_acceleration, self.max_current)
        if not all(math.isfinite(v) and v > 0 for v in positives):
            raise ConfigError(f"{self.name}: velocity, acceleration, current limits must be > 0")
        if (self.lower is None) != (self.upper is None):
            raise ConfigError(f"{self.name}: give both position limits or neither")
        if self.lower is not None and self.upper is not None and not self.lower < self.upper:
            raise ConfigError(f"{self.name}: lower limit {self.lower} >= upper {self.upper}")

    @classmethod
    def from_spec(cls, spec: JointSpec) -> AxisLimits:
        """The limits a :class:`JointSpec` carries."""
        return cls(
            spec.name,
            spec.lower,
            spec.upper,
            spec.max_velocity,
            spec.max_acceleration,
            spec.max_current,
        )


def require_finite(name: str, what: str, value: float) -> float:
    """``value`` as a float, or CommandError when it is NaN, inf or not a number."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise CommandError(f"{name}: {what} {value!r} is not a number") from None
    if not math.isfinite(x):
        raise CommandError(f"{name}: {what} {value!r} is not finite")
    return x


def require_length(name: str, values: Sequence[float], n: int) -> None:
    """CommandError unless ``values`` has exactly ``n`` entries."""
    if len(values) != n:
        raise CommandError(f"{name}: expected {n} values, got {len(values)}")


def check_position(limits: AxisLimits, position: float) -> float:
    """A position target [rad], refused (CommandError) outside the joint range or not finite."""
    q = require_finite(limits.name, "position", position)
    if (
        limits.lower is not None
        and limits.upper is not None
        and not (limits.lower <= q <= limits.upper)
    ):
        raise CommandError(
            f"{limits.name}: position {q:.6g} rad outside {limits.lower:.6g}..{limits.upper:.6g}"
        )
    return q


def clamp(value: float, bound: float) -> float:
    """``value`` saturated to [-bound, bound]."""
    return max(-bound, min(bound, value))


def braking_speed(distance: float, acceleration: float, dt: float) -> float:
    """Largest speed [rad/s] from which the axis stops within ``distance`` [rad].

    Discrete-time envelope (module docstring); 0 at or beyond the limit.
    """
    if distance <= 0.0:
        return 0.0
    return acceleration * (math.sqrt(dt * dt + 2.0 * distance / acceleration) - dt)


def brake_at_limits(limits: AxisLimits, velocity: float, position: float, dt: float) -> float:
    """``velocity`` [rad/s] reduced so the axis can stop before its position limits."""
    if limits.lower is None or limits.upper is None:
        return velocity
    a = limits.max_acceleration
    if velocity > 0.0:  # min(velocity, speed), max(velocity, -speed): comparisons, which
        speed = braking_speed(limits.upper - position, a, dt)  # cost a fraction of the
        return speed if speed < velocity else velocity  # builtins on the per-cycle path
    if velocity < 0.0:
        speed = -braking_speed(position - limits.lower, a, dt)
        return speed if speed > velocity else velocity
    return velocity


def slew(target: float, previous: float, acceleration: float, dt: float) -> float:
    """``target`` reached from ``previous`` with at most ``acceleration * dt`` of change."""
    step = acceleration * dt
    return previous + clamp(target - previous, step)


def shape_velocity(
    limits: AxisLimits,
    target: float,
    previous: float,
    position: float,
    dt: float,
    brake_dt: float | None = None,
) -> float:
    """The velocity [rad/s] to command this cycle.

    Args:
        limits: the axis limits.
        target: requested velocity [rad/s] (finite; checked).
        previous: velocity commanded last cycle [rad/s].
        position: measured position [rad] (ignored for an axis without limits).
        dt: cycle time [s] (> 0), for the acceleration step.
        brake_dt: cycle time the braking envelope assumes [s] (default ``dt``); a device
            passes ``max(dt, nominal period)`` so a short cycle never loosens the brake.

    The request is saturated to the velocity limit, braked toward the position limits,
    slewed at the acceleration limit, and braked again: when a start state is already
    faster than the envelope allows, the position limit wins over the deceleration.
    """
    bdt = dt if brake_dt is None else brake_dt
    vmax, a, lower, upper = limits.max_velocity, limits.max_acceleration, limits.lower, limits.upper
    # clamp(), brake_at_limits(), slew(), brake_at_limits() written out: the same operations
    # (min/max as comparisons), each braking speed computed once, on the per-cycle path
    v = require_finite(limits.name, "velocity", target)
    v = v if v < vmax else vmax
    v = v if v > -vmax else -vmax
    step = a * dt
    if lower is None or upper is None:  # no position limits: nothing to brake for
        change = v - previous
        change = change if change < step else step
        return previous + (change if change > -step else -step)
    up: float | None = None  # braking speeds toward the upper / lower limit, once computed
    down: float | None = None
    if v > 0.0:
        up = braking_speed(upper - position, a, bdt)
        v = up if up < v else v
    elif v < 0.0:
        down = -braking_speed(position - lower, a, bdt)
        v = down if down > v else v
    change = v - previous
    change = change if change < step else step
    v = previous + (change if change > -step else -step)
    if v > 0.0:
        up = braking_speed(upper - position, a, bdt) if up is None else up
        return up if up < v else v
    if v < 0.0:
        down = -braking_speed(position - lower, a, bdt) if down is None else down
        return down if down > v else v
    return v


def approach_velocity(
    limits: AxisLimits, target: float, position: float, dt: float, gain: float
) -> float:
    """Velocity [rad/s] that drives the axis to the position ``target`` [rad] without
    overshoot: proportional (``gain`` [1/s]) near it, braking envelope and speed limit
    farther away."""
    error = target - position
    speed = min(limits.max_velocity, gain * abs(error))
    speed = min(speed, braking_speed(abs(error), limits.max_acceleration, dt))
    return math.copysign(speed, error)


def clip_current(limits: AxisLimits, current: float) -> float:
    """A current setpoint [A] saturated to the axis current limit (finite; checked)."""
    return clamp(require_finite(limits.name, "current", current), limits.max_current)


def is_over_current(limits: AxisLimits, measured: float) -> bool:
    """True when the measured current [A] exceeds the axis current limit."""
    return abs(measured) > limits.max_current


def scale_to_limits(targets: Sequence[float], bounds: Sequence[float]) -> tuple[float, ...]:
    """``targets`` scaled by one common factor so that each ``|t_i| <= bound_i``.

    Keeps the direction of the vector: a base twist stays a scaled copy of the request.
    """
    factor = 1.0
    for t, b in zip(targets, bounds, strict=True):
        size = abs(t)
        if size > b:
            ratio = b / size
            factor = ratio if ratio < factor else factor  # min(factor, ratio)
    return tuple([t * factor for t in targets])


def slew_vector(
    targets: Sequence[float], previous: Sequence[float], accelerations: Sequence[float], dt: float
) -> tuple[float, ...]:
    """Move from ``previous`` toward ``targets`` along a straight line, as far as the
    per-axis acceleration limits allow in ``dt`` [s] (one common factor)."""
    factor = 1.0
    for t, p, a in zip(targets, previous, accelerations, strict=True):
        change = abs(t - p)
        if change > a * dt:
            ratio = a * dt / change
            factor = ratio if ratio < factor else factor  # min(factor, ratio)
    return tuple([p + factor * (t - p) for t, p in zip(targets, previous, strict=True)])
