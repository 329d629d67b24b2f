"""Command shaping: velocity, acceleration, position-limit braking, current; NaN refusal."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.driver import limits as lim
from youbot_hil.driver.limits import AxisLimits
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS

J = AxisLimits("j", -1.0, 2.0, max_velocity=1.5, max_acceleration=3.0, max_current=2.0)
EPS = 1e-9
dts = st.sampled_from([0.001, 0.002, 0.004, 0.01, 0.02])
requests = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=300)
@given(requests, st.floats(-1.5, 1.5), st.floats(-1.0, 2.0), dts)
def test_one_step_never_exceeds_velocity_limit(target: float, prev: float, q: float, dt: float):
    v = lim.shape_velocity(J, target, prev, q, dt)
    assert abs(v) <= J.max_velocity + EPS


def _envelope_ok(v: float, q: float, dt: float) -> bool:
    return abs(lim.brake_at_limits(J, v, q, dt) - v) <= EPS


@settings(max_examples=150, deadline=None)
@given(st.lists(requests, min_size=1, max_size=80), st.floats(-1.0, 2.0), st.data(), dts)
def test_sequences_keep_every_limit(targets: list[float], q0: float, data: st.DataObject,
                                    dt: float) -> None:  # fmt: skip
    """Any request sequence from any start inside the limits whose velocity can still stop
    (inside the braking envelope): velocity, acceleration and position limits all hold,
    with the axis integrating the command over each cycle."""
    v0 = data.draw(st.floats(-J.max_velocity, J.max_velocity))
    assume(_envelope_ok(v0, q0, dt))
    q, prev = q0, v0
    for target in targets:
        v = lim.shape_velocity(J, target, prev, q, dt)
        assert abs(v) <= J.max_velocity + EPS
        assert abs(v - prev) <= J.max_acceleration * dt + EPS
        q += v * dt
        assert J.lower - EPS <= q <= J.upper + EPS  # type: ignore[operator]
        prev = v


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 2.0), st.floats(-1.5, 1.5), dts, st.sampled_from([5.0, -5.0]))
def test_braking_never_passes_a_limit_from_any_start(q0: float, v0: float, dt: float,
                                                    push: float) -> None:  # fmt: skip
    """Even from a start too fast to stop at the deceleration, the position limit wins:
    pushing against a limit for long never crosses it, and the axis comes to rest."""
    q, prev = q0, v0
    for _ in range(3000):
        v = lim.shape_velocity(J, push, prev, q, dt)
        q += v * dt
        assert J.lower - EPS <= q <= J.upper + EPS  # type: ignore[operator]
        prev = v
    assert abs(prev) < 0.05


def test_brakes_at_the_joint_deceleration() -> None:
    """Full speed toward the upper limit: it decelerates at max_acceleration and stops
    close to the limit (within one cycle's travel of the ideal sqrt(2 a d) profile)."""
    dt, q, v = 0.004, 0.0, 0.0
    stopped_at = None
    for _ in range(2000):
        v_new = lim.shape_velocity(J, 1.5, v, q, dt)
        q, v = q + v_new * dt, v_new
        if v == 0.0 and stopped_at is None:
            stopped_at = q
    assert stopped_at is not None
    assert J.upper - 0.02 < stopped_at <= J.upper  # type: ignore[operator]


def test_envelope_formula() -> None:
    # continuous limit: sqrt(2 a d); discrete one is slightly smaller
    assert lim.braking_speed(0.5, 3.0, 1e-9) == pytest.approx(math.sqrt(3.0))
    v = lim.braking_speed(0.5, 3.0, 0.01)
    assert v < math.sqrt(3.0)
    assert v * 0.01 + v * v / 6.0 == pytest.approx(0.5)
    assert lim.braking_speed(0.0, 3.0, 0.01) == 0.0
    assert lim.braking_speed(-0.1, 3.0, 0.01) == 0.0


def test_beyond_a_limit_only_moving_back_is_allowed() -> None:
    assert lim.brake_at_limits(J, 1.0, 2.1, 0.004) == 0.0
    assert lim.brake_at_limits(J, -1.0, 2.1, 0.004) == -1.0
    assert lim.brake_at_limits(J, -1.0, -1.1, 0.004) == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "fast", None])
def test_non_finite_refused(bad: object) -> None:
    with pytest.raises(CommandError, match="j: velocity"):
        lim.shape_velocity(J, bad, 0.0, 0.0, 0.004)  # type: ignore[arg-type]
    with pytest.raises(CommandError):
        lim.clip_current(J, bad)  # type: ignore[arg-type]
    with pytest.raises(CommandError):
        lim.check_position(J, bad)  # type: ignore[arg-type]


def test_positions_outside_range_refused() -> None:
    assert lim.check_position(J, 1.0) == 1.0
    with pytest.raises(CommandError, match=r"outside -1\.\.2"):
        lim.check_position(J, 2.5)


@given(st.floats(-100, 100))
def test_current_clipped(amps: float) -> None:
    out = lim.clip_current(J, amps)
    assert abs(out) <= J.max_current
    assert lim.is_over_current(J, amps) == (abs(amps) > J.max_current)


@given(st.floats(-10, 10), st.floats(-1.0, 2.0), dts)
def test_approach_never_overshoots(target: float, q: float, dt: float) -> None:
    target = min(max(target, -1.0), 2.0)
    v = lim.approach_velocity(J, target, q, dt, gain=10.0)
    assert abs(v) <= J.max_velocity
    assert abs(v * dt) <= abs(target - q) + EPS


@settings(max_examples=200)
@given(st.lists(requests, min_size=4, max_size=4), st.lists(requests, min_size=4, max_size=4),
       dts)  # fmt: skip
def test_vector_shaping_keeps_direction_and_limits(targets: list[float], prev: list[float],
                                                   dt: float) -> None:  # fmt: skip
    bounds = [2.0, 2.0, 2.0, 1.0]
    capped = lim.scale_to_limits(targets, bounds)
    assert all(abs(c) <= b + EPS for c, b in zip(capped, bounds, strict=True))
    # a common factor: the direction is kept
    k = max(range(4), key=lambda i: abs(targets[i]))
    if abs(targets[k]) > 1e-6:
        f = capped[k] / targets[k]
        assert capped == pytest.approx([t * f for t in targets], abs=1e-9)
    stepped = lim.slew_vector(capped, prev, [3.0] * 4, dt)
    assert all(abs(s - p) <= 3.0 * dt + EPS for s, p in zip(stepped, prev, strict=True))


def test_limits_from_specs_and_validation() -> None:
    arm = AxisLimits.from_spec(ARM_JOINTS[0])
    assert (arm.lower, arm.upper) == (ARM_JOINTS[0].lower, ARM_JOINTS[0].upper)
    wheel = AxisLimits.from_spec(BASE_WHEELS[0])
    assert lim.brake_at_limits(wheel, 5.0, 1e6, 0.02) == 5.0  # no limits on a wheel
    with pytest.raises(ConfigError):
        AxisLimits("x", 1.0, 0.0, 1.0, 1.0, 1.0)
    with pytest.raises(ConfigError):
        AxisLimits("x", None, None, 1.0, -1.0, 1.0)
    with pytest.raises(CommandError, match="expected 5"):
        lim.require_length("arm", [0.0] * 4, 5)


def _reference_brake(limits: AxisLimits, v: float, q: float, bdt: float) -> float:
    """``brake_at_limits`` as its docstring has it, through ``braking_speed``."""
    if limits.lower is None or limits.upper is None:
        return v
    a = limits.max_acceleration
    if v > 0.0:
        return min(v, lim.braking_speed(limits.upper - q, a, bdt))
    if v < 0.0:
        return max(v, -lim.braking_speed(q - limits.lower, a, bdt))
    return v


def _reference_shape(limits: AxisLimits, target: float, prev: float, q: float, dt: float,
                     bdt: float) -> float:  # fmt: skip
    """``shape_velocity`` as its docstring composes it from the public pieces."""
    v = lim.clamp(lim.require_finite(limits.name, "velocity", target), limits.max_velocity)
    v = lim.slew(_reference_brake(limits, v, q, bdt), prev, limits.max_acceleration, dt)
    return _reference_brake(limits, v, q, bdt)


def _same(x: float, y: float) -> bool:
    return (x == y and math.copysign(1.0, x) == math.copysign(1.0, y)) or (
        math.isnan(x) and math.isnan(y)
    )


WHEEL = AxisLimits("w", None, None, max_velocity=16.8, max_acceleration=21.0, max_current=5.0)


@settings(max_examples=400)
@given(st.sampled_from([J, WHEEL]), st.floats(-20.0, 20.0), st.floats(-20.0, 20.0),
       st.floats(-3.0, 4.0) | st.just(math.nan), dts, dts)  # fmt: skip
def test_shape_velocity_is_its_composition_bit_for_bit(
    limits: AxisLimits, target: float, prev: float, q: float, dt: float, bdt: float
) -> None:
    """The inlined per-cycle forms give exactly (sign of zero included) what clamp,
    brake_at_limits (through braking_speed), slew and brake_at_limits give in turn."""
    got = lim.shape_velocity(limits, target, prev, q, dt, bdt)
    assert _same(got, _reference_shape(limits, target, prev, q, dt, bdt))
    assert _same(lim.brake_at_limits(limits, target, q, bdt),
                 _reference_brake(limits, target, q, bdt))  # fmt: skip
