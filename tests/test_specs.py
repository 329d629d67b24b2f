"""Joint specs and the official driver's SI <-> ticks / rpm / mA conversions, exact values."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.driver.specs import (
    ARM_JOINTS,
    BASE_WHEELS,
    GRIPPER,
    JointSpec,
    iround,
)

J1, J2, J3, J4, J5 = ARM_JOINTS


def test_real_constants() -> None:
    assert [j.node for j in ARM_JOINTS] == [5, 6, 7, 8, 9]
    assert [w.node for w in BASE_WHEELS] == [1, 2, 3, 4]
    assert [j.gear_ratio for j in ARM_JOINTS] == [1 / 156, 1 / 156, 1 / 100, 1 / 71, 1 / 71]
    assert [j.inverse for j in ARM_JOINTS] == [True, True, False, True, True]
    assert [j.torque_constant for j in ARM_JOINTS] == [0.0335, 0.0335, 0.0335, 0.051, 0.049]
    assert (J3.lower, J3.upper) == (-5.02655, -0.015708)
    assert all(j.ticks_per_rev == 4000 for j in ARM_JOINTS + BASE_WHEELS)
    assert all(w.gear_ratio == 364 / 9405 and not w.inverse for w in BASE_WHEELS)
    assert all(j.max_velocity == pytest.approx(math.radians(90)) for j in ARM_JOINTS)


def test_iround_is_half_away_from_zero() -> None:
    assert [iround(x) for x in (0.5, 1.5, 2.5, -0.5, -1.5, 2.4999, -2.5001)] == [
        1, 2, 3, -1, -2, 2, -3,
    ]  # fmt: skip


def test_position_exact_values() -> None:
    # 1 rad * 156 * 4000 / (2 pi) = 99312.68 -> 99313, negated for the inverse joint 1.
    assert J1.angle_to_ticks(1.0) == -99313
    # joint 3 is not inverse: -1.5 rad * 100 * 4000 / (2 pi) = -95492.97 -> -95493
    assert J3.angle_to_ticks(-1.5) == -95493
    # 2.5 rad * 71 * 4000 / (2 pi) = 113000.0096 -> 113000, inverse
    assert J4.angle_to_ticks(2.5) == -113000
    assert J1.ticks_to_angle(-99313) == pytest.approx(1.0, abs=2e-5)


def test_velocity_and_current_exact_values() -> None:
    # 0.5 rad/s / (2 pi / 156) * 60 = 744.85 rpm -> 745, inverse
    assert J1.velocity_to_rpm(0.5) == -745
    # wheel: 0.1 rad/s / (364/9405 * 2 pi) * 60 = 24.67 -> 25
    assert BASE_WHEELS[0].velocity_to_rpm(0.1) == 25
    assert BASE_WHEELS[0].rpm_to_velocity(25) == pytest.approx(25 / 60 * 364 / 9405 * 2 * math.pi)
    # wheel torque 1 Nm: 1 * (364/9405) / 0.0335 A = 1.1553 A -> 1155 mA
    assert BASE_WHEELS[0].torque_to_milliamps(1.0) == 1155
    assert J3.milliamps_to_torque(1000) == pytest.approx(0.0335 * 100)


@given(st.sampled_from(ARM_JOINTS + BASE_WHEELS), st.floats(-6.0, 6.0))
def test_position_round_trip_within_one_tick(spec: JointSpec, angle: float) -> None:
    back = spec.ticks_to_angle(spec.angle_to_ticks(angle))
    assert abs(back - angle) <= spec.gear_ratio * 2 * math.pi / spec.ticks_per_rev


@given(st.sampled_from(ARM_JOINTS + BASE_WHEELS), st.floats(-20.0, 20.0))
def test_velocity_round_trip_within_one_rpm(spec: JointSpec, omega: float) -> None:
    back = spec.rpm_to_velocity(spec.velocity_to_rpm(omega))
    assert abs(back - omega) <= spec.gear_ratio * 2 * math.pi / 60


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_refused(bad: float) -> None:
    with pytest.raises(CommandError, match="joint1"):
        J1.velocity_to_rpm(bad)
    with pytest.raises(CommandError):
        J1.angle_to_ticks(bad)


def test_invalid_spec_refused() -> None:
    with pytest.raises(ConfigError, match="lower limit"):
        JointSpec("x", 1, 0.01, False, 0.03, 1.0, 0.5, 1.0, 1.0, 1.0)
    with pytest.raises(ConfigError, match="node"):
        J1.with_node(0)


def test_gripper_counts() -> None:
    assert GRIPPER.spacing_to_counts(0.023) == 66000
    assert GRIPPER.spacing_to_counts(0.0115) == 33000
    assert GRIPPER.counts_to_spacing(33000) == pytest.approx(0.0115)
    with pytest.raises(CommandError, match="gripper"):
        GRIPPER.spacing_to_counts(0.03)


@given(st.sampled_from(ARM_JOINTS + BASE_WHEELS), st.integers(-(2**31), 2**31 - 1),
       st.integers(-(2**15), 2**15 - 1), st.integers(-(2**15), 2**15 - 1),
       st.floats(-50.0, 50.0))  # fmt: skip
def test_batch_conversions_equal_the_single_ones_bit_for_bit(
    spec: JointSpec, ticks: int, rpm: int, milliamps: int, omega: float
) -> None:
    """``status_to_si`` and ``quantize_velocity`` (one call per status / command on the
    per-cycle path) give exactly what the single conversions give."""
    assert spec.status_to_si(ticks, rpm, milliamps) == (
        spec.ticks_to_angle(ticks), spec.rpm_to_velocity(rpm),
        spec.milliamps_to_current(milliamps), spec.milliamps_to_torque(milliamps),
    )  # fmt: skip
    want = spec.velocity_to_rpm(omega)
    assert spec.quantize_velocity(omega) == (want, spec.rpm_to_velocity(want))
    with pytest.raises(CommandError, match="not finite"):
        spec.quantize_velocity(math.nan)
