"""Planar base pose (x, y, yaw) and velocity from MoCap fused with wheel odometry.

The control loop asks for the pose at its own rate. Between MoCap fixes the pose
rides on odometry, whose uncertainty grows with distance and time. A MoCap fix
arrives late (it was exposed ``latency`` ago), so it is moved forward by the
odometry travelled since its capture time (kept in a short history), then fused
with a per-axis Kalman gain.

Every fix is gated against that odometry prediction (docs/mocap-trust.md). The gate is
``gate`` standard deviations of the innovation, whose variance is the estimator's own
covariance + the MoCap noise + (max speed x capture-time uncertainty)^2, never below
``outlier_xy`` / ``outlier_yaw``. A fix outside the gate is not fused (a counted outlier).
Outliers without an accepted fix in between for ``inconsistent_after`` [s] of capture time
latch the MOCAP_INCONSISTENT fault (:class:`~youbot_hil.common.errors.MocapInconsistent`):
the estimator never re-locks on a MoCap stream that disagrees with odometry, so a spoofed
offset cannot take the estimate over. A spoof that stays inside the gate and drags the
estimate slowly is bounded by the pull check: the MoCap corrections summed over the last
``pull_window`` [s] may not exceed the gate of the odometry error accumulated over that
window, else the same fault. When no fix has been accepted for ``timeout`` the estimator
faults (MocapTimeout). Both faults latch until :meth:`PoseEstimator.reset` is called with
fresh, consistent MoCap again.

Inputs are plain typed values (no driver import): :class:`OdometryIncrement` and
:class:`~youbot_hil.mocap.client.PlanarFix`.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import ConfigError, MocapInconsistent, MocapTimeout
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
        gate: pose gate in standard deviations of the innovation.
        outlier_xy / outlier_yaw: the gate is never smaller than these [m] / [rad].
        max_speed / max_yaw_rate: fastest base motion [m/s] / [rad/s]; with
            ``latency_uncertainty`` they size the gate's capture-time term.
        latency_uncertainty: error of a fix's capture time (latency jitter) [s].
        inconsistent_after: outliers in a row spanning this much capture time (and at
            least ``inconsistent_min_fixes`` of them) latch MOCAP_INCONSISTENT [s].
        inconsistent_min_fixes: fewest outliers in a row that may latch it.
        pull_window: window of the pull check (summed MoCap corrections) [s].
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
    outlier_xy: float = 0.03
    outlier_yaw: float = 0.06
    max_speed: float = 0.5
    max_yaw_rate: float = 1.0
    latency_uncertainty: float = 0.005
    inconsistent_after: float = 0.1
    inconsistent_min_fixes: int = 3
    pull_window: float = 1.0
    dead_reckoning_after: float = 0.03
    max_extrapolation: float = 0.1
    velocity_time_constant: float = 0.03

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"estimator: {name}={value!r} must be finite and >= 0")
        if self.timeout <= 0 or self.history <= 0 or self.pull_window <= 0:
            raise ConfigError("estimator: timeout, history and pull_window must be > 0")
        if self.gate <= 0 or self.inconsistent_min_fixes < 1:
            raise ConfigError("estimator: gate must be > 0 and inconsistent_min_fixes >= 1")

    def gate_xy(self, var_xy: float) -> float:
        """Position gate [m] for an estimator position variance ``var_xy`` [m^2]."""
        lag = self.max_speed * self.latency_uncertainty
        return max(self.outlier_xy, self.gate * math.sqrt(var_xy + self.mocap_sigma_xy**2 + lag**2))

    def gate_yaw(self, var_yaw: float) -> float:
        """Heading gate [rad] for an estimator heading variance ``var_yaw`` [rad^2]."""
        lag = self.max_yaw_rate * self.latency_uncertainty
        return max(
            self.outlier_yaw, self.gate * math.sqrt(var_yaw + self.mocap_sigma_yaw**2 + lag**2)
        )

    def pull_bound(self, distance: float, turn: float, span: float) -> tuple[float, float]:
        """Largest summed MoCap correction (position [m], heading [rad]) consistent with the
        odometry error of ``distance`` [m] travelled and ``turn`` [rad] turned in ``span`` [s]."""
        var_xy = (self.odom_sigma_per_m * distance) ** 2 + self.drift_xy**2 * span
        var_yaw = (self.odom_yaw_sigma_per_rad * turn) ** 2 + self.drift_yaw**2 * span
        lag_xy = self.max_speed * self.latency_uncertainty
        lag_yaw = self.max_yaw_rate * self.latency_uncertainty
        # the estimate's error at both ends of the window (two MoCap variances) + odometry
        return (
            self.gate * math.sqrt(var_xy + 2 * self.mocap_sigma_xy**2 + lag_xy**2),
            self.gate * math.sqrt(var_yaw + 2 * self.mocap_sigma_yaw**2 + lag_yaw**2),
        )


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
    """Counters: fixes accepted, rejected as outliers (outside the gate), too old / out of
    order, invalid inputs, MOCAP_INCONSISTENT latches; the largest innovation seen as a
    fraction of its gate (``max_gate_ratio``: < 1 for every accepted fix)."""

    accepted: int = 0
    outliers: int = 0
    too_old: int = 0
    invalid: int = 0
    inconsistent: int = 0
    max_gate_ratio: float = 0.0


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
        self._reject_since: float | None = None  # capture time of the first outlier in a row
        self._inconsistent = False  # the latched fault is MOCAP_INCONSISTENT
        self._relock = False  # reset() after an inconsistency: the next fix locks
        self._last_seen: float | None = None  # capture time of the newest fix, fused or not
        self._travel = 0.0  # odometry distance [m] and turn [rad] since start
        self._turned = 0.0
        # corrections fused: (capture time, dx, dy, dyaw, travel, turned), and their sums
        self._pulls: deque[tuple[float, float, float, float, float, float]] = deque()
        self._pull_sum = [0.0, 0.0, 0.0]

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
        self._travel += math.hypot(inc.dx, inc.dy)
        self._turned += abs(inc.dyaw)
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
        self._last_seen = fix.time
        if self._pose is None or self._relock:
            self._relock = False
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
        gate_xy, gate_yaw = cfg.gate_xy(self._var_xy), cfg.gate_yaw(self._var_yaw)
        ratio = max(math.hypot(ix, iy) / gate_xy, abs(iyaw) / gate_yaw)
        self.stats.max_gate_ratio = max(self.stats.max_gate_ratio, ratio)
        if ratio > 1.0:
            self._outlier(t, math.hypot(ix, iy), iyaw, gate_xy, gate_yaw)
            return False
        k_xy = self._var_xy / (self._var_xy + r_xy)
        k_yaw = self._var_yaw / (self._var_yaw + r_yaw)
        correction = (k_xy * ix, k_xy * iy, k_yaw * iyaw)
        self._pose = (pose[0] + correction[0], pose[1] + correction[1],
                      wrap_angle(pose[2] + correction[2]))  # fmt: skip
        self._var_xy *= 1.0 - k_xy
        self._var_yaw *= 1.0 - k_yaw
        self._accepted(t)
        self._check_pull(t, correction)
        return True

    def _outlier(self, t: float, dxy: float, dyaw: float, gate_xy: float, gate_yaw: float) -> None:
        """One fix outside the gate: counted; persistent ones latch MOCAP_INCONSISTENT."""
        cfg = self.config
        self.stats.outliers += 1
        self._rejects_in_row += 1
        if self._reject_since is None:
            self._reject_since = t
        span = t - self._reject_since
        if self._rejects_in_row >= cfg.inconsistent_min_fixes and span >= cfg.inconsistent_after:
            self._latch_inconsistent(
                f"MOCAP_INCONSISTENT: {self._rejects_in_row} MoCap fixes in a row over "
                f"{span:.3f} s disagree with odometry (last {dxy:.3f} m / {dyaw:.3f} rad, "
                f"gate {gate_xy:.3f} m / {gate_yaw:.3f} rad)"
            )

    def _check_pull(self, t: float, correction: Pose2) -> None:
        """The pull check: MoCap corrections summed over ``pull_window`` within the bound of
        the odometry error accumulated over the same window."""
        pulls, total = self._pulls, self._pull_sum
        pulls.append((t, *correction, self._travel, self._turned))
        for i in range(3):
            total[i] += correction[i]
        while len(pulls) > 1 and pulls[0][0] < t - self.config.pull_window:
            old = pulls.popleft()
            for i in range(3):
                total[i] -= old[i + 1]
        first = pulls[0]
        bound_xy, bound_yaw = self.config.pull_bound(
            self._travel - first[4], self._turned - first[5], t - first[0]
        )
        pulled_xy, pulled_yaw = math.hypot(total[0], total[1]), abs(total[2])
        if pulled_xy > bound_xy or pulled_yaw > bound_yaw:
            self._latch_inconsistent(
                f"MOCAP_INCONSISTENT: MoCap pulled the estimate {pulled_xy:.3f} m / "
                f"{pulled_yaw:.3f} rad against odometry in {t - first[0]:.3f} s "
                f"(bound {bound_xy:.3f} m / {bound_yaw:.3f} rad)"
            )

    def _latch_inconsistent(self, reason: str) -> None:
        if self.fault is None:
            self.fault = f"estimator: {reason}; reset() after MoCap agrees again"
            self._inconsistent = True
            self.stats.inconsistent += 1

    def _accepted(self, t: float) -> None:
        self._last_fix = t
        self._last_accept_at = self.clock.now()
        self._rejects_in_row = 0
        self._reject_since = None
        self.stats.accepted += 1

    # --- output ----------------------------------------------------------------------

    def estimate(self, now: float | None = None) -> BaseEstimate:
        """The pose at ``now`` [s] (default: the clock's now), extrapolated from the last
        odometry. Raises MocapTimeout before the first fix, after ``timeout`` without an
        accepted fix, and (latched) until :meth:`reset`; raises MocapInconsistent (latched)
        once the pose gate tripped."""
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
            raise MocapInconsistent(self.fault) if self._inconsistent else MocapTimeout(self.fault)
        return age

    @property
    def inconsistent(self) -> bool:
        """True while the MOCAP_INCONSISTENT fault is latched."""
        return self.fault is not None and self._inconsistent

    def reset(self, now: float | None = None) -> None:
        """Clear a latched fault; raises MocapTimeout if MoCap is still not fresh, and
        MocapInconsistent while fixes still fall outside the gate.

        After an inconsistency, the next fix re-locks the pose (the operator has checked
        the robot and the MoCap rigid body before re-enabling)."""
        now = self.clock.now() if now is None else now
        last = self._last_seen if self._inconsistent else self._last_fix
        if last is None or now - last > self.config.timeout:
            raise MocapTimeout("estimator: cannot reset, MoCap is still not fresh")
        if self._inconsistent:
            self._relock = True  # the next fix locks again
            self._pulls.clear()
            self._pull_sum = [0.0, 0.0, 0.0]
        self._rejects_in_row, self._reject_since = 0, None
        self.fault = None
        self._inconsistent = False
