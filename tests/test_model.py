"""YoubotModel: geometry, conventions and Jacobians against finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ModelError
from youbot_hil.control.model.youbot import YoubotModel

MODEL = YoubotModel()
LOWER = MODEL.arm_lower
UPPER = MODEL.arm_upper
CANDLE = np.array([2.9496, 1.1345, -2.5482, 1.7890, 2.9234])
H = 1e-6


@st.composite
def configurations(draw: st.DrawFn) -> np.ndarray:
    frac = np.array([draw(st.floats(0.02, 0.98)) for _ in range(5)])
    base = [draw(st.floats(-3, 3)), draw(st.floats(-3, 3)), draw(st.floats(-np.pi, np.pi))]
    return np.concatenate([LOWER + frac * (UPPER - LOWER), base])


@st.composite
def velocities(draw: st.DrawFn) -> np.ndarray:
    return np.array([draw(st.floats(-1, 1)) for _ in range(8)])


def step(q: np.ndarray, ydot: np.ndarray, h: float) -> np.ndarray:
    """Euler step of the configuration for a y_dot whose base twist is in the base frame."""
    out = q.copy()
    out[:5] += h * ydot[:5]
    c, s = np.cos(q[7]), np.sin(q[7])
    out[5] += h * (c * ydot[5] - s * ydot[6])
    out[6] += h * (s * ydot[5] + c * ydot[6])
    out[7] += h * ydot[7]
    return out


def tool_at(m: YoubotModel, q: np.ndarray) -> pin.SE3:
    m.update(q)
    return m.tool_placement()


def test_limits_are_the_driver_limits() -> None:
    np.testing.assert_allclose(LOWER, [0.0100692, 0.0100692, -5.02655, 0.0221239, 0.110619])
    np.testing.assert_allclose(UPPER, [5.84014, 2.61799, -0.015708, 3.4292, 5.64159])
    np.testing.assert_allclose(MODEL.velocity_limit[:5], np.pi / 2, rtol=1e-6)


def test_candle_points_straight_up() -> None:
    m = YoubotModel()
    q = np.concatenate([CANDLE, [0.0, 0.0, 0.0]])
    m.update(q)
    p = m.tool_placement().translation
    z_expected = 0.084 + 0.046 + 0.096 + 0.019 + 0.155 + 0.135 + 0.130 + 0.066
    assert abs(p[2] - z_expected) < 2e-3
    joints = m.joint_positions()
    horizontal = joints[1:, :2] - joints[1, :2]
    assert np.all(np.linalg.norm(horizontal, axis=1) < 5e-3)
    assert m.manipulability() < 1e-4  # stretched arm: singular


def test_base_columns_follow_yaw() -> None:
    m = YoubotModel()
    q = m.neutral()
    q[7] = np.pi / 2
    m.update(q)
    j = m.tool_jacobian()
    # forward base velocity moves the tool along world +y when the base faces +y
    np.testing.assert_allclose(j[:3, 5], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(j[:3, 6], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(j[3:, 7], [0.0, 0.0, 1.0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(configurations(), velocities())
def test_tool_jacobian_matches_finite_differences(q: np.ndarray, ydot: np.ndarray) -> None:
    m = YoubotModel()
    m.update(q)
    j = m.tool_jacobian()
    plus, minus = tool_at(m, step(q, ydot, H)), tool_at(m, step(q, ydot, -H))
    v_fd = (plus.translation - minus.translation) / (2 * H)
    w_fd = pin.log3(plus.rotation @ minus.rotation.T) / (2 * H)
    np.testing.assert_allclose(j[:3] @ ydot, v_fd, atol=1e-6)
    np.testing.assert_allclose(j[3:] @ ydot, w_fd, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(configurations(), velocities(), st.integers(0, 4))
def test_joint_and_point_jacobians(q: np.ndarray, ydot: np.ndarray, i: int) -> None:
    m = YoubotModel()
    m.update(q)
    jj = m.joint_jacobian(i)
    seg = m.link_segments()[i]
    point = 0.3 * seg.start + 0.7 * seg.end
    # the point expressed in the joint frame stays fixed as the robot moves
    local = m.data.oMi[m._arm_jids[i]].actInv(point)
    jp = m.point_jacobian(i, point)

    def at(qq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m.update(qq)
        return m.joint_positions()[i], m.data.oMi[m._arm_jids[i]].act(local)

    (j_plus, p_plus), (j_minus, p_minus) = at(step(q, ydot, H)), at(step(q, ydot, -H))
    np.testing.assert_allclose(jj[:3] @ ydot, (j_plus - j_minus) / (2 * H), atol=1e-6)
    np.testing.assert_allclose(jp @ ydot, (p_plus - p_minus) / (2 * H), atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(configurations(), velocities())
def test_base_point_jacobian(q: np.ndarray, ydot: np.ndarray) -> None:
    m = YoubotModel()
    m.update(q)
    corners = m.base_footprint_points()
    jp = m.point_jacobian(-1, corners[0])
    m.update(step(q, ydot, H))
    plus = m.base_footprint_points()[0]
    m.update(step(q, ydot, -H))
    minus = m.base_footprint_points()[0]
    np.testing.assert_allclose(jp @ ydot, (plus - minus) / (2 * H), atol=1e-6)
    assert np.all(jp[:, :5] == 0.0)


@settings(max_examples=15, deadline=None)
@given(configurations())
def test_manipulability_gradient(q: np.ndarray) -> None:
    m = YoubotModel()
    m.update(q)
    mu, grad = m.manipulability_gradient()
    assert mu == pytest.approx(m.manipulability())
    e = np.zeros(8)
    e[:5] = grad[:5] / (np.linalg.norm(grad[:5]) + 1e-12)
    h = 1e-4
    m.update(q + h * e)
    hi = m.manipulability()
    m.update(q - h * e)
    lo = m.manipulability()
    assert (hi - lo) / (2 * h) == pytest.approx(grad @ e, rel=1e-3, abs=1e-7)
    assert np.all(grad[5:] == 0.0)


def test_footprint_and_segments() -> None:
    m = YoubotModel()
    q = m.neutral()
    q[5:] = [1.0, 2.0, 0.0]
    m.update(q)
    c = m.base_footprint_points()
    np.testing.assert_allclose(c[0], [1.29, 2.188, 0.014])
    np.testing.assert_allclose(c[3], [0.71, 1.812, 0.014])
    segs = m.link_segments()
    joints = m.joint_positions()
    for i in range(4):
        np.testing.assert_allclose(segs[i].start, joints[i])
        np.testing.assert_allclose(segs[i].end, joints[i + 1])
    np.testing.assert_allclose(segs[4].end, m.tool_placement().translation)


def test_tool_offset_moves_the_tool_frame() -> None:
    m = YoubotModel()
    q = m.neutral()
    m.update(q)
    before = m.tool_placement()
    m.set_tool_offset(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])))
    m.update(q)
    after = m.tool_placement()
    np.testing.assert_allclose(after.translation, before.act(np.array([0.0, 0.0, 0.1])))
    m2 = YoubotModel(tool_offset=pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])))
    m2.update(q)
    np.testing.assert_allclose(m2.tool_placement().translation, after.translation)


@settings(max_examples=20, deadline=None)
@given(configurations(), configurations())
def test_an_update_at_the_same_configuration_is_the_same_state(
    q: np.ndarray, other: np.ndarray
) -> None:
    """update(q) twice leaves what one update leaves (it is skipped); any other q, even one
    bit of it, is run; the same bytes in another shape are still refused."""
    m, ref = YoubotModel(), YoubotModel()
    ref.update(q)
    m.update(other)
    m.update(q)
    m.update(q.copy())
    np.testing.assert_array_equal(m.tool_jacobian(), ref.tool_jacobian())
    np.testing.assert_array_equal(m.chain_points(), ref.chain_points())
    np.testing.assert_array_equal(m.tool_placement().homogeneous, ref.tool_placement().homogeneous)
    nudged = q.copy()
    nudged[7] = np.nextafter(nudged[7], np.inf)
    m.update(nudged)
    ref.update(nudged)
    np.testing.assert_array_equal(m.tool_jacobian(), ref.tool_jacobian())
    assert m.q_view[7] == nudged[7]
    with pytest.raises(ModelError):
        m.update(nudged.reshape(2, 4))


def test_bad_input_is_refused() -> None:
    m = YoubotModel()
    q = m.neutral()
    q[2] = np.nan
    with pytest.raises(ModelError):
        m.update(q)
    with pytest.raises(ModelError):
        m.update(np.zeros(7))
    with pytest.raises(ModelError, match="unknown frame"):
        m.frame_placement("no_such_frame")
    with pytest.raises(ModelError):
        YoubotModel(gripper_opening=0.05)
    with pytest.raises(ModelError):
        YoubotModel(urdf_path="/nonexistent.urdf")


@settings(max_examples=20, deadline=None)
@given(configurations(), st.integers(-1, 4), st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_point_normal_jacobian(q: np.ndarray, body: int, v: list[float]) -> None:
    m = YoubotModel()
    m.update(q)
    point = m.chain_points()[max(body, 0)] + 0.1 * np.array(v[:3])
    n = np.array(v[3:]) + np.array([0.0, 0.0, 1e-3])
    n /= np.linalg.norm(n)
    np.testing.assert_allclose(
        m.point_normal_jacobian(body, point, n), n @ m.point_jacobian(body, point), atol=1e-12
    )
