"""Planar base pose (x, y, yaw) and velocity from MoCap fused with wheel odometry.

The control loop asks for the pose at its own rate. Between MoCap fixes the pose
rides on odometry, whose uncertainty grows with distance and time. A MoCap fix
arrives late (it was exposed ``latency`` ago), so it is moved forward by the
odometry travelled since its capture time (kept in a short history), then fused
with a per-axis Kalman gain. Fixes that jump further than the gate are rejected
as outliers (after ``relock_after`` rejections in a row the estimator re-locks on
MoCap: the odometry was wrong, not the cameras). When no fix has been accepted
for ``timeout`` the estimator faults (MocapTimeout) and stays faulted until
:meth:`PoseEstimator.reset` is called with fresh MoCap again.

Inputs are plain typed values (no driver import): :class:`OdometryIncrement` and
:class:`~youbot_hil.mocap.client.PlanarFix`.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import ConfigError, MocapTimeout
from youbot_hil.mocap.client import PlanarFix
from youbot_hil.mocap.transform import wrap_angle

Pose2 = tuple[float, float, float]


@dataclass(frozen=True)
class OdometryIncrement:
    """Base displacement in its own frame since the previous increment, ending at ``time`` [s].

    dx, dy [m] (forward, left), dyaw [rad].
    """

    time: float
    dx: float
    dy: float
    dyaw: float


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of :class:`PoseEstimator`.

    Attributes:
        timeout: fault when no MoCap fix was accepted for this long [s].
        history: odometry kept for latency correction [s] (>= the largest MoCap latency).
        mocap_sigma_xy / mocap_sigma_yaw: MoCap noise std [m] / [rad].
        odom_sigma_per_m: odometry position error std per metre travelled [m/m].
        odom_yaw_sigma_per_rad: odometry yaw error std per radian turned [rad/rad].
        drift_xy / drift_yaw: std growth of a resting base [m/sqrt(s)] / [rad/sqrt(s)].
        gate: outlier gate in standard deviations of the innovation.
        outlier_xy / outlier_yaw: innovations below these are never outliers [m] / [rad].
        relock_after: consecutive rejected fixes after which MoCap is trusted again.
        dead_reckoning_after: time since the last accepted fix arrived from which the
            estimate counts as dead reckoning [s].
        velocity_time_constant: low-pass time constant of the odometry velocity [s].
        max_extrapolation: furthest the pose is extrapolated past the last odometry [s].
    """

    timeout: float = 0.25
    history: float = 1.0
    mocap_sigma_xy: float = 0.002
    mocap_sigma_yaw: float = 0.005
    odom_sigma_per_m: float = 0.05
    odom_yaw_sigma_per_rad: float = 0.05
    drift_xy: float = 0.005
    drift_yaw: float = 0.01
    gate: float = 6.0
    outlier_xy: float = 0.05
    outlier_yaw: float = 0.15
    relock_after: int = 10
    dead_reckoning_after: float = 0.03
    max_extrapolation: float = 0.1
    velocity_time_constant: float = 0.03

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"estimator: {name}={value!r} must be finite and >= 0")
        if self.timeout <= 0 or self.history <= 0 or self.relock_after < 1:
            raise ConfigError("estimator: timeout, history must be > 0 and relock_after >= 1")


@dataclass(frozen=True)
class BaseEstimate:
    """The base pose for the control loop.

    Attributes:
        time: time of the estimate [s]; x, y [m], yaw [rad] in the world frame.
        vx, vy [m/s], wz [rad/s]: world-frame velocity from (low-passed) odometry.
        sigma_xy [m], sigma_yaw [rad]: one-sigma uncertainty.
        mocap_age: time since the capture of the last accepted fix [s].
        dead_reckoning: True while riding on odometry through a MoCap dropout.
    """

    time: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float
    wz: float
    sigma_xy: float
    sigma_yaw: float
    mocap_age: float
    dead_reckoning: bool

    @property
    def body_velocity(self) -> tuple[float, float, float]:
        """(forward [m/s], left [m/s], yaw rate [rad/s]) in the base frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (c * self.vx + s * self.vy, -s * self.vx + c * self.vy, self.wz)


@dataclass
class EstimatorStats:
    """Counters: fixes accepted, rejected as outliers, too old / out of order, re-locks."""

    accepted: int = 0
    outliers: int = 0
    too_old: int = 0
    invalid: int = 0
    relocks: int = 0


def compose(a: Pose2, d: Pose2) -> Pose2:
    """Pose ``a`` moved by ``d`` expressed in ``a``'s frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], wrap_angle(a[2] + d[2]))


def between(a: Pose2, b: Pose2) -> Pose2:
    """The motion from ``a`` to ``b`` in ``a``'s frame (``compose(a, between(a, b)) == b``)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2]))


class PoseEstimator:
    """MoCap + odometry fusion for one base (see the module docstring)."""

    def __init__(self, clock: Clock, config: EstimatorConfig | None = None) -> None:
        self.clock = clock
        self.config = config or EstimatorConfig()
        self.stats = EstimatorStats()
        self.fault: str | None = None
        self._pose: Pose2 | None = None
        self._var_xy = 0.0
        self._var_yaw = 0.0
        self._odom: Pose2 = (0.0, 0.0, 0.0)
        self._times: deque[float] = deque()
        self._odoms: deque[Pose2] = deque()
        self._odom_time: float | None = None
        self._velocity: Pose2 = (0.0, 0.0, 0.0)
        self._last_fix: float | None = None
        self._last_accept_at = -math.inf
        self._rejects_in_row = 0

    @property
    def initialized(self) -> bool:
        """True once a first MoCap fix set the pose."""
        return self._pose is not None

    # --- odometry --------------------------------------------------------------------

    def add_odometry(self, inc: OdometryIncrement) -> None:
        """Move the pose by one odometry increment (non-finite ones are ignored)."""
        if not all(math.isfinite(v) for v in (inc.time, inc.dx, inc.dy, inc.dyaw)):
            self.stats.invalid += 1
            return
        if self._odom_time is not None and inc.time < self._odom_time:
            self.stats.invalid += 1
            return
        half = (0.0, 0.0, inc.dyaw / 2.0)
        step = compose(half, (inc.dx, inc.dy, inc.dyaw / 2.0))  # mid-point heading
        dt = 0.0 if self._odom_time is None else inc.time - self._odom_time
        self._odom = compose(self._odom, step)
        if self._pose is not None:
            self._pose = compose(self._pose, step)
            self._grow(math.hypot(inc.dx, inc.dy), abs(inc.dyaw), dt)
        if dt > 0:
            alpha = dt / (self.config.velocity_time_constant + dt)
            twist = (step[0] / dt, step[1] / dt, inc.dyaw / dt)
            self._velocity = tuple(  # type: ignore[assignment]
                v + alpha * (w - v) for v, w in zip(self._velocity, twist, strict=True)
            )
        self._odom_time = inc.time
        self._remember(inc.time, self._odom)

    def _grow(self, distance: float, turn: float, dt: float) -> None:
        cfg = self.config
        self._var_xy += (cfg.odom_sigma_per_m * distance) ** 2 + cfg.drift_xy**2 * dt
        self._var_yaw += (cfg.odom_yaw_sigma_per_rad * turn) ** 2 + cfg.drift_yaw**2 * dt

    def _remember(self, t: float, odom: Pose2) -> None:
        self._times.append(t)
        self._odoms.append(odom)
        while len(self._times) > 2 and self._times[1] < t - self.config.history:
            self._times.popleft()
            self._odoms.popleft()

    def _odom_at(self, t: float) -> Pose2 | None:
        """Odometry pose at time ``t`` (interpolated); None if older than the history."""
        if not self._times:
            return None
        if t >= self._times[-1]:
            return self._odoms[-1]
        if t < self._times[0]:
            return None
        i = bisect.bisect_right(self._times, t)
        t0, t1 = self._times[i - 1], self._times[i]
        a, b = self._odoms[i - 1], self._odoms[i]
        f = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        d = between(a, b)
        return compose(a, (d[0] * f, d[1] * f, d[2] * f))

    # --- MoCap -----------------------------------------------------------------------

    def add_mocap(self, fix: PlanarFix) -> bool:
        """Fuse one MoCap fix (capture time on the local clock); True if accepted."""
        if not all(math.isfinite(v) for v in (fix.time, fix.x, fix.y, fix.yaw)):
            self.stats.invalid += 1
            return False
        if self._last_fix is not None and fix.time <= self._last_fix:
            self.stats.too_old += 1
            return False
        then = self._odom_at(fix.time) if self._times else self._odom
        if then is None:
            self.stats.too_old += 1
            return False
        moved = between(then, self._odom)
        predicted = compose((fix.x, fix.y, fix.yaw), moved)
        if self._pose is None:
            return self._lock(predicted, fix.time)
        return self._fuse(predicted, fix.time)

    def _lock(self, pose: Pose2, t: float) -> bool:
        self._pose = pose
        self._var_xy = self.config.mocap_sigma_xy**2
        self._var_yaw = self.config.mocap_sigma_yaw**2
        self._accepted(t)
        return True

    def _fuse(self, predicted: Pose2, t: float) -> bool:
        cfg = self.config
        pose = self._pose if self._pose is not None else predicted
        ix, iy = predicted[0] - pose[0], predicted[1] - pose[1]
        iyaw = wrap_angle(predicted[2] - pose[2])
        r_xy, r_yaw = cfg.mocap_sigma_xy**2, cfg.mocap_sigma_yaw**2
        gate_xy = max(cfg.outlier_xy, cfg.gate * math.sqrt(self._var_xy + r_xy))
        gate_yaw = max(cfg.outlier_yaw, cfg.gate * math.sqrt(self._var_yaw + r_yaw))
        if math.hypot(ix, iy) > gate_xy or abs(iyaw) > gate_yaw:
            self.stats.outliers += 1
            self._rejects_in_row += 1
            if self._rejects_in_row < cfg.relock_after:
                return False
            self.stats.relocks += 1
            return self._lock(predicted, t)
        k_xy = self._var_xy / (self._var_xy + r_xy)
        k_yaw = self._var_yaw / (self._var_yaw + r_yaw)
        self._pose = (pose[0] + k_xy * ix, pose[1] + k_xy * iy, wrap_angle(pose[2] + k_yaw * iyaw))
        self._var_xy *= 1.0 - k_xy
        self._var_yaw *= 1.0 - k_yaw
        self._accepted(t)
        return True

    def _accepted(self, t: float) -> None:
        self._last_fix = t
        self._last_accept_at = self.clock.now()
        self._rejects_in_row = 0
        self.stats.accepted += 1

    # --- output ----------------------------------------------------------------------

    def estimate(self, now: float | None = None) -> BaseEstimate:
        """The pose at ``now`` [s] (default: the clock's now), extrapolated from the last
        odometry. Raises MocapTimeout before the first fix, after ``timeout`` without an
        accepted fix, and (latched) until :meth:`reset`."""
        now = self.clock.now() if now is None else now
        age = self._check(now)
        pose = self._pose if self._pose is not None else (0.0, 0.0, 0.0)
        last = self._odom_time if self._odom_time is not None else now
        dt = min(max(now - last, 0.0), self.config.max_extrapolation)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        bx, by, wz = self._velocity
        vx, vy = c * bx - s * by, s * bx + c * by
        var_xy = self._var_xy + self.config.drift_xy**2 * dt
        var_yaw = self._var_yaw + self.config.drift_yaw**2 * dt
        return BaseEstimate(now, pose[0] + vx * dt, pose[1] + vy * dt,
                            wrap_angle(pose[2] + wz * dt), vx, vy, wz, math.sqrt(var_xy),
                            math.sqrt(var_yaw), age,
                            now - self._last_accept_at > self.config.dead_reckoning_after,
                            )  # fmt: skip

    def _check(self, now: float) -> float:
        if self._last_fix is None:
            raise MocapTimeout("estimator: no MoCap fix yet")
        age = now - self._last_fix
        if self.fault is None and age > self.config.timeout:
            self.fault = (
                f"estimator: no MoCap fix accepted for {age:.3f} s "
                f"(timeout {self.config.timeout} s); reset() after MoCap returns"
            )
        if self.fault is not None:
            raise MocapTimeout(self.fault)
        return age

    def reset(self, now: float | None = None) -> None:
        """Clear a latched fault; raises MocapTimeout if MoCap is still not fresh."""
        now = self.clock.now() if now is None else now
        if self._last_fix is None or now - self._last_fix > self.config.timeout:
            raise MocapTimeout("estimator: cannot reset, MoCap is still not fresh")
        self.fault = None
