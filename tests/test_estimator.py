"""The pose estimator against the simulated Motive and a simulated base, in lockstep."""

from __future__ import annotations

import bisect
import math
import random
from typing import NamedTuple

import pytest

from youbot_hil.common.clock import VirtualClock
from youbot_hil.common.errors import ConfigError, MocapInconsistent, MocapTimeout
from youbot_hil.mocap.client import NatNetClient, PlanarFix
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
from youbot_hil.mocap.estimator import (
    BaseEstimate,
    EstimatorConfig,
    OdometryIncrement,
    PoseEstimator,
    between,
    compose,
)
from youbot_hil.mocap.natnet import ConnectRequest, encode_connect
from youbot_hil.mocap.transform import MocapTransform, Quat, Vec3, quat_from_yaw, wrap_angle
from youbot_hil.sim_backend.mocap_server import SimBody, SimMocapConfig, SimMocapServer

DT = 0.004  # control loop: 250 Hz
Pose2 = tuple[float, float, float]


class Rig:
    """A simulated base (truth + slipping wheel odometry), the simulated Motive streaming it
    y-up, our client, and the estimator, all on one VirtualClock."""

    def __init__(
        self,
        latency: float = 0.03,
        noise: float = 0.001,
        config: EstimatorConfig | None = None,
        odom_scale: float = 1.03,
        seed: int = 1,
    ) -> None:
        self.clock = VirtualClock()
        self.transform = MocapTransform.y_up()
        self.truth: Pose2 = (0.5, -0.2, 0.3)
        self.times = [0.0]
        self.poses = [self.truth]
        self.jump: tuple[float, float, Pose2] | None = None  # (start, end, offset) in MoCap
        sim = SimMocapConfig(latency=latency, position_noise=noise, orientation_noise=noise * 3,
                             seed=seed)  # fmt: skip
        self.server = SimMocapServer([SimBody(1, "base")], self.clock, sim, self.mocap_truth)
        client_config = ClientConfig(multicast_group=None, bodies=(BodyMapping("base", 1),),
                                     network_latency=0.0, transform=self.transform)  # fmt: skip
        self.client = NatNetClient(client_config, self.clock)
        for reply in self.server.handle_command(encode_connect(ConnectRequest()), "agent"):
            self.client.handle_datagram(reply, 0.0)
        self.estimator = PoseEstimator(self.clock, config)
        self.odom_scale = odom_scale
        self.rng = random.Random(seed)
        self.raw_fix: PlanarFix | None = None

    def truth_at(self, t: float) -> Pose2:
        i = min(max(bisect.bisect_right(self.times, t), 1), len(self.times) - 1)
        t0, t1 = self.times[i - 1], self.times[i]
        f = 0.0 if t1 <= t0 else min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        d = between(self.poses[i - 1], self.poses[i])
        return compose(self.poses[i - 1], (d[0] * f, d[1] * f, d[2] * f))

    def mocap_truth(self, t: float) -> dict[int, tuple[Vec3, Quat]]:
        x, y, yaw = self.truth_at(t)
        if self.jump is not None and self.jump[0] <= t < self.jump[1]:
            x, y, yaw = x + self.jump[2][0], y + self.jump[2][1], yaw + self.jump[2][2]
        position, orientation = self.transform.inverse_apply((x, y, 0.1), quat_from_yaw(yaw))
        return {1: (position, orientation)}

    def step(self, twist: tuple[float, float, float]) -> None:
        """Move the base by a body twist (vx, vy [m/s], wz [rad/s]) for one control tick."""
        d = (twist[0] * DT, twist[1] * DT, twist[2] * DT)
        mid = compose((0.0, 0.0, d[2] / 2), (d[0], d[1], d[2] / 2))
        self.truth = compose(self.truth, mid)
        self.clock.advance(DT)
        self.times.append(self.clock.now())
        self.poses.append(self.truth)
        noisy = [v * self.odom_scale + self.rng.gauss(0.0, 3e-5) for v in d]
        self.estimator.add_odometry(OdometryIncrement(self.clock.now(), *noisy))
        for packet in self.server.step():
            for pose in self.client.handle_datagram(packet, self.clock.now()):
                self.raw_fix = pose.planar()
                self.estimator.add_mocap(self.raw_fix)

    def error(self, estimate: BaseEstimate) -> tuple[float, float]:
        x, y, yaw = self.truth
        return math.hypot(estimate.x - x, estimate.y - y), abs(wrap_angle(estimate.yaw - yaw))

    def teleport(self, offset: Pose2) -> None:
        """Move the true base without odometry seeing it (kicked, lifted)."""
        self.truth = (self.truth[0] + offset[0], self.truth[1] + offset[1], self.truth[2])
        self.times.append(self.clock.now() + 1e-9)
        self.poses.append(self.truth)


CIRCLE = (0.4, 0.1, 0.5)


class Tick(NamedTuple):
    estimate: BaseEstimate
    error_xy: float  # [m] against the truth at that tick


def drive(rig: Rig, seconds: float, twist: tuple[float, float, float] = CIRCLE) -> list[Tick]:
    out = []
    for _ in range(round(seconds / DT)):
        rig.step(twist)
        if rig.estimator.initialized:  # the first fix arrives one latency after start
            est = rig.estimator.estimate()
            out.append(Tick(est, rig.error(est)[0]))
    return out


def test_no_fix_yet_is_a_timeout() -> None:
    estimator = PoseEstimator(VirtualClock())
    with pytest.raises(MocapTimeout, match="no MoCap fix yet"):
        estimator.estimate()


def test_error_bounds_with_noise_and_latency() -> None:
    rig = Rig(latency=0.03, noise=0.001)
    drive(rig, 0.5)
    pos_errors, yaw_errors, raw_errors = [], [], []
    for _ in range(round(8.0 / DT)):
        rig.step(CIRCLE)
        est = rig.estimator.estimate()
        ep, ey = rig.error(est)
        pos_errors.append(ep)
        yaw_errors.append(ey)
        assert rig.raw_fix is not None
        raw_errors.append(math.hypot(rig.raw_fix.x - rig.truth[0], rig.raw_fix.y - rig.truth[1]))
        assert not est.dead_reckoning
    assert max(pos_errors) < 0.006  # 1 mm MoCap noise, 3 % wheel slip, 30 ms latency
    assert max(yaw_errors) < 0.02
    # the latest raw fix lags by latency + frame age: the estimator is several times better
    assert sum(pos_errors) / len(pos_errors) < 0.3 * sum(raw_errors) / len(raw_errors)
    assert rig.estimator.stats.outliers == 0 and rig.estimator.stats.accepted > 900


def test_velocity_matches_the_base_twist() -> None:
    rig = Rig(odom_scale=1.0)
    est = drive(rig, 2.0)[-1].estimate
    assert est.body_velocity == pytest.approx(CIRCLE, abs=0.01)
    assert math.hypot(est.vx, est.vy) == pytest.approx(math.hypot(0.4, 0.1), abs=0.01)


def test_rides_through_a_dropout_with_growing_uncertainty() -> None:
    rig = Rig()
    rig.server.drop_between(3.0, 3.2)
    before = drive(rig, 3.0)[-1].estimate
    during = drive(rig, 0.2)
    after = drive(rig, 0.5)[-1]
    assert not before.dead_reckoning
    riding = [t.estimate for t in during if t.estimate.dead_reckoning]
    assert len(riding) > 30
    sigmas = [e.sigma_xy for e in riding]
    assert sigmas == sorted(sigmas) and sigmas[-1] > 2 * before.sigma_xy
    assert all(t.error_xy < 0.03 for t in during)  # 3 % slip over ~0.1 m travelled
    assert not after.estimate.dead_reckoning and after.estimate.sigma_xy < sigmas[-1] / 2
    assert after.error_xy < 0.006


def test_timeout_faults_and_latches_until_reset() -> None:
    rig = Rig(config=EstimatorConfig(timeout=0.25))
    rig.server.drop_between(2.0, 3.0)
    drive(rig, 2.0)
    ok_until = None
    with pytest.raises(MocapTimeout, match="no MoCap fix accepted"):
        for _ in range(round(1.0 / DT)):
            rig.step(CIRCLE)
            est = rig.estimator.estimate()
            ok_until = est.time
    assert ok_until is not None and 2.2 < ok_until < 2.32  # 0.25 s after the last capture
    for _ in range(round(1.2 / DT)):  # MoCap returns at 3.0 + latency ...
        rig.step(CIRCLE)
    with pytest.raises(MocapTimeout):  # ... but the fault is latched
        rig.estimator.estimate()
    rig.estimator.reset()
    assert rig.error(rig.estimator.estimate())[0] < 0.006


def test_reset_refused_while_mocap_is_gone() -> None:
    rig = Rig(config=EstimatorConfig(timeout=0.1))
    rig.server.drop_between(1.0, 10.0)
    drive(rig, 1.0)
    for _ in range(100):
        rig.step(CIRCLE)
    with pytest.raises(MocapTimeout, match="cannot reset"):
        rig.estimator.reset()


def test_outlier_jumps_are_rejected() -> None:
    rig = Rig()
    rig.jump = (2.0, 2.05, (0.5, 0.0, 0.0))  # six frames 0.5 m off (a marker swap)
    ticks = drive(rig, 3.0)
    assert rig.estimator.stats.outliers == 6
    assert max(t.error_xy for t in ticks[100:]) < 0.006


def test_persistent_disagreement_latches_mocap_inconsistent_and_never_relocks() -> None:
    rig = Rig()
    drive(rig, 1.0, (0.0, 0.0, 0.0))
    rig.teleport((0.3, 0.0, 0.0))  # the base was pushed: odometry and MoCap disagree
    with pytest.raises(MocapInconsistent, match=r"MOCAP_INCONSISTENT: .* fixes in a row"):
        drive(rig, 0.5, (0.0, 0.0, 0.0))
    # 0.1 s of outliers at 120 Hz (+ the 30 ms latency) latched it; no fix was fused since
    assert rig.estimator.inconsistent and rig.estimator.stats.inconsistent == 1
    assert 12 <= rig.estimator.stats.outliers <= 14
    with pytest.raises(MocapInconsistent):
        rig.estimator.estimate()
    rig.estimator.reset()  # the operator checked the robot: the next fix locks again
    drive(rig, 0.1, (0.0, 0.0, 0.0))
    assert rig.error(rig.estimator.estimate())[0] < 0.006


def test_gate_size_follows_the_noise_model() -> None:
    cfg = EstimatorConfig(outlier_xy=0.0, outlier_yaw=0.0)
    lag = cfg.max_speed * cfg.latency_uncertainty
    assert cfg.gate_xy(0.0) == pytest.approx(6.0 * math.hypot(cfg.mocap_sigma_xy, lag))
    assert cfg.gate_xy(0.01**2) > cfg.gate_xy(0.0)
    assert EstimatorConfig().gate_xy(0.0) == 0.03  # the floor
    assert EstimatorConfig().gate_xy(0.0) < 0.15 / 4  # a 0.15 m spoof is far outside


def test_a_slow_drag_inside_the_gate_is_caught_by_the_pull_check() -> None:
    rig = Rig(odom_scale=1.0)
    drive(rig, 1.0, (0.0, 0.0, 0.0))
    start = rig.clock.now()
    # MoCap drifts 6 cm/s sideways (0.5 mm a frame, well inside the gate), the base stands
    # still: the bound of a resting base is 6 sigma of 1 s of drift (0.005 m/sqrt(s)) and
    # twice the MoCap noise, 0.038 m in 1 s
    drag_speed = 0.06

    def dragged(t: float) -> dict[int, tuple[Vec3, Quat]]:
        x, y, yaw = rig.truth_at(t)
        y += drag_speed * max(t - start, 0.0)
        position, orientation = rig.transform.inverse_apply((x, y, 0.1), quat_from_yaw(yaw))
        return {1: (position, orientation)}

    rig.server.pose_source = dragged
    with pytest.raises(MocapInconsistent, match="pulled the estimate"):
        drive(rig, 3.0, (0.0, 0.0, 0.0))
    assert rig.estimator.stats.outliers == 0  # never outside the per-fix gate
    assert rig.clock.now() - start < 1.5


def test_bad_inputs_are_ignored() -> None:
    clock = VirtualClock()
    estimator = PoseEstimator(clock)
    estimator.add_odometry(OdometryIncrement(0.0, 0.0, 0.0, 0.0))
    estimator.add_mocap(PlanarFix(0.0, 1.0, 2.0, 0.5))
    estimator.add_odometry(OdometryIncrement(0.01, math.nan, 0.0, 0.0))
    estimator.add_odometry(OdometryIncrement(-1.0, 0.1, 0.0, 0.0))  # backwards in time
    assert not estimator.add_mocap(PlanarFix(0.005, math.inf, 0.0, 0.0))
    assert not estimator.add_mocap(PlanarFix(0.0, 1.0, 2.0, 0.5))  # not newer
    assert estimator.stats.invalid == 3 and estimator.stats.too_old == 1
    est = estimator.estimate()
    assert (est.x, est.y, est.yaw) == pytest.approx((1.0, 2.0, 0.5))


def test_latency_correction_reapplies_odometry_since_capture() -> None:
    clock = VirtualClock()
    estimator = PoseEstimator(clock)
    for k in range(11):  # straight ahead at 1 m/s, 10 ms steps
        clock.advance(0.01 if k else 0.0)
        estimator.add_odometry(OdometryIncrement(clock.now(), 0.01 if k else 0.0, 0.0, 0.0))
    # a fix exposed 50 ms ago at x = 2.0, facing +y: the base has moved 5 cm along +y since
    estimator.add_mocap(PlanarFix(clock.now() - 0.05, 2.0, 0.0, math.pi / 2))
    est = estimator.estimate()
    assert (est.x, est.y) == pytest.approx((2.0, 0.05), abs=1e-9)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="timeout"):
        EstimatorConfig(timeout=-1.0)
    with pytest.raises(ConfigError):
        EstimatorConfig(inconsistent_min_fixes=0)
