"""Grasp calibration: the tool -> object offset from forward kinematics and MoCap poses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.control.model.grasp_calibration import (
    MAX_SPREAD_M,
    CalibrationError,
    GraspSample,
    calibrate_grasp,
    mean_placement,
)
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.tools.cli.calibrate import PreserveError, set_tool_offset, write_tool_offset

MODEL = YoubotModel()
ARM = (2.95, 1.1, -2.5, 1.7, 2.9)


def _object(arm: tuple[float, ...], base: tuple[float, float, float], offset: pin.SE3) -> pin.SE3:
    """Where the object is when held with ``offset`` (the synthetic MoCap reading)."""
    model = YoubotModel()
    model.update(np.array([*arm, *base]))
    return model.tool_placement() * offset


def _close(a: pin.SE3, b: pin.SE3, tol: float) -> bool:
    return bool(np.max(np.abs(a.homogeneous - b.homogeneous)) < tol)


def test_a_known_offset_is_recovered_exactly() -> None:
    q = np.array([0.1, -0.5, 0.05, 0.86])
    offset = pin.XYZQUATToSE3(np.array([0.01, -0.45, 0.02, *(q / np.linalg.norm(q))]))
    base = (1.2, -0.4, 0.7)
    samples = [GraspSample(ARM, base, _object(ARM, base, offset))] * 5
    result = calibrate_grasp(samples, MODEL)
    assert _close(result.offset, offset, 1e-9)
    assert result.samples == 5
    assert result.spread_m < 1e-9 and result.spread_rad < 1e-6
    v = result.tool_offset()
    assert len(v) == 7 and v[6] >= 0.0
    assert _close(pin.XYZQUATToSE3(np.array(v)), offset, 1e-9)


angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    arm=st.tuples(
        st.floats(0.1, 5.8),
        st.floats(0.1, 2.5),
        st.floats(-5.0, -0.1),
        st.floats(0.1, 3.4),
        st.floats(0.2, 5.6),
    ),
    base=st.tuples(coords, coords, angles),
    t=st.tuples(*[st.floats(-0.5, 0.5, allow_nan=False)] * 3),
    axis=st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 3),
    angle=angles,
)
def test_any_pose_any_offset_is_recovered(
    arm: tuple[float, ...],
    base: tuple[float, float, float],
    t: tuple[float, float, float],
    axis: tuple[float, float, float],
    angle: float,
) -> None:
    a = np.array(axis)
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-3 else np.array([0.0, 0.0, 1.0])
    offset = pin.SE3(pin.exp3(a * angle), np.array(t))
    samples = [GraspSample(arm, base, _object(arm, base, offset))] * 3
    result = calibrate_grasp(samples, MODEL)
    assert _close(result.offset, offset, 1e-9)


def _noisy(n: int, sigma_m: float, seed: int = 1) -> tuple[list[GraspSample], pin.SE3]:
    rng = np.random.default_rng(seed)
    offset = pin.SE3(pin.exp3(np.array([0.1, -0.2, 0.3])), np.array([0.0, -0.45, 0.01]))
    base = (1.0, 2.0, 0.3)
    out = []
    for _ in range(n):
        obj = _object(ARM, base, offset)
        obj.translation = obj.translation + rng.normal(0.0, sigma_m, 3)
        obj.rotation = obj.rotation @ pin.exp3(rng.normal(0.0, sigma_m, 3))
        out.append(GraspSample(ARM, base, obj))
    return out, offset


def test_noise_is_averaged_and_its_spread_reported() -> None:
    samples, offset = _noisy(200, 0.0005)
    result = calibrate_grasp(samples, MODEL)
    assert np.linalg.norm(result.offset.translation - offset.translation) < 0.0002
    assert 0.0005 < result.spread_m < MAX_SPREAD_M


def test_a_wide_spread_is_refused() -> None:
    samples, _ = _noisy(50, 0.01)
    with pytest.raises(CalibrationError, match="spread"):
        calibrate_grasp(samples, MODEL)


def test_a_moving_robot_is_refused() -> None:
    offset = pin.SE3.Identity()
    samples = []
    for k in range(10):
        base = (0.01 * k, 0.0, 0.0)  # 9 cm of travel; the object moves with it
        samples.append(GraspSample(ARM, base, _object(ARM, base, offset)))
    with pytest.raises(CalibrationError, match="base moved"):
        calibrate_grasp(samples, MODEL)
    moved = [GraspSample((ARM[0] + 0.01 * k, *ARM[1:]), (0.0, 0.0, 0.0),
                         _object(ARM, (0.0, 0.0, 0.0), offset)) for k in range(3)]  # fmt: skip
    with pytest.raises(CalibrationError, match="joint moved"):
        calibrate_grasp(moved, MODEL)


def test_bad_samples_are_refused() -> None:
    with pytest.raises(CalibrationError):
        calibrate_grasp([], MODEL)
    with pytest.raises(CalibrationError, match="finite"):
        calibrate_grasp([GraspSample((math.nan, 0, 0, 0, 0), (0, 0, 0), pin.SE3.Identity())])


def test_mean_of_opposite_sign_quaternions() -> None:
    r = pin.exp3(np.array([0.0, 0.0, 0.5]))
    a, b = pin.SE3(r, np.zeros(3)), pin.SE3(r, np.ones(3))
    m = mean_placement([a, b])  # same rotation; pinocchio may give either quaternion sign
    assert np.allclose(m.rotation, r, atol=1e-12)
    assert np.allclose(m.translation, 0.5)


ROBOT_TOML = """# robot a: comments stay
[agent]  # the agent table
id = 1
name = "a"
tool_offset = [0, 0, 0, 0, 0, 0, 1]   # filled by calibrate grasp

[mocap]
# NatNet
server_address = "10.0.0.5"
"""


def test_toml_edit_keeps_every_other_line() -> None:
    values = [0.1, -0.45, 0.0, 0.0, 0.0, 0.0, 1.0]
    new = set_tool_offset(ROBOT_TOML, values)
    old_lines, new_lines = ROBOT_TOML.splitlines(), new.splitlines()
    changed = [i for i, (a, b) in enumerate(zip(old_lines, new_lines, strict=True)) if a != b]
    assert changed == [4]
    assert new_lines[4] == "tool_offset = [0.1, -0.45, 0.0, 0.0, 0.0, 0.0, 1.0]   # filled by " \
                           "calibrate grasp"  # fmt: skip
    assert tomllib.loads(new)["agent"]["tool_offset"] == values


def test_toml_edit_inserts_when_missing_and_writes_the_file(tmp_path: Path) -> None:
    text = ROBOT_TOML.replace("tool_offset = [0, 0, 0, 0, 0, 0, 1]   # filled by calibrate grasp\n",
                              "")  # fmt: skip
    path = tmp_path / "robot.toml"
    path.write_text(text, encoding="utf-8")
    write_tool_offset(path, [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0])
    new = path.read_text(encoding="utf-8")
    assert "# robot a: comments stay" in new and "# NatNet" in new
    doc = tomllib.loads(new)
    assert doc["agent"]["tool_offset"] == [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0]
    assert doc["mocap"]["server_address"] == "10.0.0.5"


def test_toml_edit_refuses_what_it_cannot_preserve() -> None:
    multi = ROBOT_TOML.replace("[0, 0, 0, 0, 0, 0, 1]", "[\n  0, 0, 0,\n  0, 0, 0, 1,\n]")
    with pytest.raises(PreserveError, match="one-line"):
        set_tool_offset(multi, [0.0] * 6 + [1.0])
    with pytest.raises(PreserveError, match=r"\[agent\]"):
        set_tool_offset("[driver]\nbus = 'x'\n", [0.0] * 6 + [1.0])
