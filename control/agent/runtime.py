"""The onboard agent: driver + MoCap + TPIK + coordinator link in one dual-rate loop.

One :class:`Agent` per robot composes

* the driver: an :class:`~youbot_hil.driver.devices.Arm` and a
  :class:`~youbot_hil.driver.devices.Base` over any Transport (CAN, EtherCAT; each with its own
  transport object);
* the MoCap client (:class:`~youbot_hil.mocap.client.NatNetClient`) and the pose estimator (MoCap
  fused with wheel odometry) for the base pose in the world;
* the control layer: a :class:`~youbot_hil.control.agent.vehicle_arm.VehicleArmController` over the
  default task stack, with the object frame as its tool frame;
* the coordinator link (:class:`~youbot_hil.control.link.agent_link.CoordinatorLink`, signed UDP).

Ticks (``fast_tick`` at the arm rate, default 250 Hz; ``slow_tick`` at the base rate,
default 50 Hz, on the same instants as every ``arm_rate / base_rate``-th fast tick, after it):

fast: read the arm; watchdogs; TPIK2 (measured base twist on top, then x_tilde, then the
  hierarchy) -> arm joint velocities; write the arm.
slow: read the base; odometry + MoCap -> estimator; take the newest verified command;
  watchdogs; the non-cooperative TPIK1 (as if alone, desired object velocity x_dot_d as the
  tool task's feed-forward) -> x_dot_t,i and H_i; TPIK1 of action A_c (x_tilde on top) ->
  base twist; write the base; send the signed report.

The coordinator's command of tick k is used from the agent's tick k + 1 (one base tick of
latency, the same in lockstep and over UDP).

H_i is sent *sharpened*: the controller's damped projector ``(J_t Q)(J_t Q)^#`` has
eigenvalues slightly below 1 in every direction (s^2 / (s^2 + h^2)); the coordinator's
C = H_a - H_b then has tiny but non-zero singular values in every direction and projects
nearly all of x_hat away. Each eigenvalue g is mapped through the C1 raised cosine
``increasing(g; lo, hi)`` (default 0.05, 0.95): exactly 1 when the direction is freely
available, exactly 0 when it is taken, continuous in between.

Faults (lost coordinator, lost MoCap, a driver fault or stop, a deadline overrun beyond
``max_consecutive_misses``, a NaN anywhere, a solver failure) stop the robot at once (both
devices ramp to zero at their deceleration) and are reported to the coordinator at once with
status FAULT, a fault code and the reason; a STOP from the coordinator stops it too (status
STOPPED). Neither restarts by itself. :attr:`Agent.records` keeps what happened and when.

In lockstep the host calls :meth:`Agent.fast_tick` / :meth:`Agent.slow_tick` and feeds the
MoCap datagrams with :meth:`Agent.take_mocap`; on the wall clock :meth:`Agent.run` ticks on
absolute deadlines and polls the MoCap socket itself.
"""

from __future__ import annotations

import enum
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import (
    ConfigError,
    DriverError,
    MocapInconsistent,
    MocapTimeout,
    YoubotHilError,
)
from youbot_hil.common.threads import prompt_lock_handoff
from youbot_hil.control.agent.realtime import GcControl
from youbot_hil.control.agent.timing import LoopTimer
from youbot_hil.control.agent.vehicle_arm import (
    ControllerLimits,
    Solver,
    VehicleArmController,
    youbot_solvers,
)
from youbot_hil.control.link.agent_link import CoordinatorLink
from youbot_hil.control.link.wire import Action, AgentReport, AgentStatus, CoordinatorCommand
from youbot_hil.control.model.activation import increasing
from youbot_hil.control.model.levels import ARM_DOF, FloatArray
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers.hqp import HqpSolver
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.control.tasks.carried import ObjectShape
from youbot_hil.control.tasks.stack import DefaultStack, default_stack
from youbot_hil.driver.devices import Arm, Base, DeviceState, clear_timeouts
from youbot_hil.driver.mecanum import Pose2D
from youbot_hil.mocap.client import NatNetClient, RigidBodyPose
from youbot_hil.mocap.estimator import OdometryIncrement, PoseEstimator, between
from youbot_hil.mocap.transform import quat_rotate, wrap_angle

log = logging.getLogger(__name__)

IDENTITY_H = tuple(np.eye(6).ravel().tolist())
ZERO6 = np.zeros(6)


class AgentState(enum.Enum):
    """Lifecycle of an agent."""

    INIT = "init"  # devices configured, waiting for statuses and a MoCap fix
    READY = "ready"  # devices enabled, holding still, waiting for TRANSPORT
    ACTIVE = "active"  # executing the cooperative command
    STOPPED = "stopped"  # stopped on the coordinator's command
    FAULT = "fault"  # stopped on a fault of its own


class AgentFault(enum.IntEnum):
    """The agent's fault codes (sent as ``fault_code``)."""

    NONE = 0
    LOST_COORDINATOR = 1
    LOST_MOCAP = 2
    DRIVER = 3
    DEADLINE = 4
    NON_FINITE = 5
    SOLVER = 6
    STARTUP = 7
    OPERATOR = 8
    COORDINATOR_STOP = 9  # not a fault: the group was stopped
    MOCAP_INCONSISTENT = 10  # MoCap poses persistently outside the odometry gate


@dataclass(frozen=True)
class AgentRecord:
    """Why the agent stopped: time [s], code, reason."""

    time_s: float
    code: AgentFault
    reason: str

    def as_dict(self) -> dict[str, object]:
        """JSON-ready."""
        return {"time_s": self.time_s, "code": self.code.name, "reason": self.reason}


@dataclass(frozen=True)
class AgentParams:
    """What one agent needs besides its parts.

    Attributes:
        agent_id: sender id of its packets (1..). name: its MoCap robot name and label.
        arm_rate_hz / base_rate_hz: the two loop rates; arm_rate must be an integer
            multiple of base_rate.
        coordinator_timeout_s: no verified command for this long -> LOST_COORDINATOR [s].
        mocap_timeout_s: no MoCap pose of this robot for this long -> LOST_MOCAP [s].
        startup_timeout_s: INIT longer than this -> STARTUP fault [s].
        max_consecutive_misses: deadline misses in a row tolerated (wall clock).
        tool_offset: the object frame relative to the gripper's tool frame:
            (x, y, z [m], qx, qy, qz, qw).
        obstacles: hemispheres (world) for the obstacle task.
        object_shape: the carried object's shape in the object (tool) frame; with obstacles
            it gets avoidance rows (tasks/carried.py). None: the object is not protected.
        solver: "icat" or "qp".
        admissible_band: (lo, hi) of the sharpening of H's eigenvalues.
        transition_time_s: action transition time of the stack [s].
        tracking_gain: gain [1/s] of the correction toward the integrated cooperative
            reference (see :meth:`Agent._tracked`); 0 disables it.
        tracking_max: saturation of that correction: linear [m/s], angular [rad/s].
        detour_speed: the sideways speed [m/s] this agent adds to its own desire when an
            obstacle stands dead ahead of its base (:meth:`Agent._with_detour`); 0: none.
        base_velocity: TPIK1's hard bounds on the base twist |vx|, |vy| [m/s], |wz| [rad/s].
            Kept low: TPIK2 sees the base twist measured at the last base tick (up to one
            base period old), so a fast base turn with the object frame ~0.45 m off the
            gripper shows up as grasp error.
        start_pose: the pre-motion check's expected base pose (x [m], y [m], yaw [rad],
            world), or None to check only level and agreement with odometry.
        max_start_error_m / max_start_error_rad: the pre-motion check's tolerances: MoCap
            against ``start_pose``, and MoCap displacement against odometry while the robot
            waits in INIT [m] / [rad].
        max_tilt_rad: the MoCap base orientation must be level within this [rad]; a wrong
            MoCap up axis shows as a base tilted by 90 degrees (unless it stands at yaw 0).
        max_height_m: the MoCap base must be this close to the floor (|z|) [m]; a wrong up
            axis turns a horizontal coordinate into the height.
    """

    agent_id: int
    name: str
    arm_rate_hz: float = 250.0
    base_rate_hz: float = 50.0
    coordinator_timeout_s: float = 0.05
    mocap_timeout_s: float = 0.1
    startup_timeout_s: float = 3.0
    max_consecutive_misses: int = 3
    tool_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    obstacles: tuple[Hemisphere, ...] = ()
    object_shape: ObjectShape | None = None
    solver: str = "icat"
    admissible_band: tuple[float, float] = (0.05, 0.95)
    transition_time_s: float = 1.0
    tracking_gain: float = 2.0
    tracking_max: tuple[float, float] = (0.05, 0.2)
    detour_speed: float = 0.15
    base_velocity: tuple[float, float, float] = (0.3, 0.3, 0.15)
    start_pose: tuple[float, float, float] | None = None
    max_start_error_m: float = 0.2
    max_start_error_rad: float = 0.3
    max_tilt_rad: float = 0.15
    max_height_m: float = 0.3

    def __post_init__(self) -> None:
        if not 1 <= self.agent_id <= 0xFFFF:
            raise ConfigError(f"agent id {self.agent_id} must be 1..65535 (0 is the coordinator)")
        finite = (self.arm_rate_hz, self.base_rate_hz, self.tracking_gain, *self.base_velocity,
                  self.max_start_error_m, self.max_start_error_rad, self.max_tilt_rad,
                  self.max_height_m, self.detour_speed)  # fmt: skip
        if not all(math.isfinite(v) for v in finite):
            raise ConfigError(f"agent {self.name}: rates, gains and bounds must be finite")
        if (
            self.tracking_gain < 0
            or self.detour_speed < 0
            or any(v < 0 for v in self.base_velocity)
        ):
            raise ConfigError(
                f"agent {self.name}: tracking_gain, detour_speed and base_velocity must be >= 0"
            )
        ratio = self.arm_rate_hz / self.base_rate_hz if self.base_rate_hz > 0 else 0.0
        if not (self.base_rate_hz > 0 and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ConfigError(
                f"agent {self.name}: arm rate {self.arm_rate_hz} Hz must be an integer "
                f"multiple of the base rate {self.base_rate_hz} Hz"
            )
        for key in ("coordinator_timeout_s", "mocap_timeout_s", "startup_timeout_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"agent {self.name}: {key} must be > 0, got {value}")
        if self.max_consecutive_misses < 1:
            raise ConfigError(f"agent {self.name}: max_consecutive_misses must be >= 1")
        if len(self.tool_offset) != 7 or not all(math.isfinite(v) for v in self.tool_offset):
            raise ConfigError(f"agent {self.name}: tool_offset needs 7 finite numbers")
        if self.solver not in ("icat", "qp"):
            raise ConfigError(f"agent {self.name}: solver {self.solver!r}: 'icat' or 'qp'")
        lo, hi = self.admissible_band
        if not 0.0 <= lo < hi <= 1.0:
            raise ConfigError(f"agent {self.name}: admissible_band needs 0 <= lo < hi <= 1")

    @property
    def ratio(self) -> int:
        """Fast ticks per slow tick."""
        return round(self.arm_rate_hz / self.base_rate_hz)

    def tool_offset_se3(self) -> pin.SE3:
        """The tool offset as a Pinocchio placement."""
        return pin.XYZQUATToSE3(np.asarray(self.tool_offset, dtype=float))


@dataclass
class AgentSample:
    """What the last slow tick computed (telemetry; the seed's Fig. 7 per agent)."""

    time_s: float = 0.0
    q: FloatArray = field(default_factory=lambda: np.zeros(8))
    tool_velocity: FloatArray = field(default_factory=lambda: np.zeros(6))
    cooperative: FloatArray = field(default_factory=lambda: np.zeros(6))
    desired: FloatArray = field(default_factory=lambda: np.zeros(6))
    admissible_rank: float = 6.0
    avoidance_activation: float = 0.0
    avoidance_rate: float = 0.0
    base_command: FloatArray = field(default_factory=lambda: np.zeros(3))


def sharpen_admissible(
    h: FloatArray,
    lo: float = 0.05,
    hi: float = 0.95,
    spectrum: tuple[FloatArray, FloatArray] | None = None,
) -> FloatArray:
    """H with each eigenvalue g mapped to increasing(g; lo, hi) (see the module docstring).
    ``spectrum``: H's eigenvalues and eigenvectors (columns) where they are known already
    (``Tpik1Result.admissible_spectrum``); else they are computed from H."""
    if spectrum is None:
        w, u = np.linalg.eigh(0.5 * (h + h.T))  # ascending
    else:
        w, u = spectrum
    if float(w.min()) >= hi:  # every direction fully admissible (the common case): exactly I
        return np.eye(len(w))
    g = increasing(w, lo, hi)  # all six eigenvalues in one call
    out: FloatArray = (u * g) @ u.T
    return out


def build_controller(
    params: AgentParams, arm_acceleration: Sequence[float] | None = None
) -> tuple[VehicleArmController, DefaultStack]:
    """The agent's model (tool frame = object frame), default stack and controller.
    ``arm_acceleration``: the driver's acceleration limit per arm joint [rad/s^2] (TPIK2
    then commands only what the joints can reach; None: not taken into account)."""
    model = YoubotModel(tool_offset=params.tool_offset_se3())
    stack = default_stack(
        model,
        obstacles=params.obstacles,
        transition_time=params.transition_time_s,
        carried=params.object_shape,
    )
    solver: Solver
    arm_solver: Solver
    if params.solver == "qp":
        solver, arm_solver = HqpSolver(), HqpSolver(n=ARM_DOF)
    else:
        solver, arm_solver = youbot_solvers()
    limits = ControllerLimits(
        base_velocity=params.base_velocity,
        arm_acceleration=None if arm_acceleration is None else tuple(arm_acceleration),
    )
    ctrl = VehicleArmController(model, stack.manager, stack.tool, solver, arm_solver, limits)
    return ctrl, stack


class Agent:
    """One robot's onboard agent (see the module docstring).

    Args:
        params: ids, rates, timeouts, grasp, obstacles.
        arm, base: the driver devices, configured by :meth:`prepare`.
        mocap: the NatNet client tracking this robot's body (``params.name``).
        estimator: the base pose estimator.
        link: the coordinator link.
        clock: the loop clock.
        poll_mocap: poll the MoCap client's sockets in the fast tick (wall-clock runs).
    """

    def __init__(
        self,
        params: AgentParams,
        arm: Arm,
        base: Base,
        mocap: NatNetClient,
        estimator: PoseEstimator,
        link: CoordinatorLink,
        clock: Clock,
        poll_mocap: bool = False,
    ) -> None:
        self.params = params
        self.arm, self.base = arm, base
        self.mocap, self.estimator = mocap, estimator
        self.link, self.clock = link, clock
        self.poll_mocap = poll_mocap
        self.ctrl, self.stack = build_controller(
            params, [lim.max_acceleration for lim in arm.limits]
        )
        self.state = AgentState.INIT
        self.records: list[AgentRecord] = []
        self.stop_time_s: float | None = None
        self.fast_timer = LoopTimer(f"{params.name}_arm", 1.0 / params.arm_rate_hz)
        self.slow_timer = LoopTimer(f"{params.name}_base", 1.0 / params.base_rate_hz)
        self.sample = AgentSample()
        self.slow_ticks = 0
        self.mocap_fixes = 0
        self._x_tilde: FloatArray | None = None
        self._desired: FloatArray = np.zeros(6)
        self._started_at: float | None = None
        self._odom_last: Pose2D | None = None
        self._inject_nan = False
        self._last_pose: RigidBodyPose | None = None
        self._admissible: FloatArray = np.eye(6)
        self._reference: pin.SE3 | None = None
        self._x_command: FloatArray | None = None
        self.residual_max = 0.0
        """Largest residual of the cooperative task in TPIK2 [m/s, rad/s in one norm]."""
        self.residual_sum = 0.0
        self.residual_count = 0
        self._first_fix: tuple[float, float] | None = None
        self._odom_first: tuple[float, float] | None = None

    # --- lifecycle -------------------------------------------------------------------------
    def prepare(self) -> None:
        """Configure both devices (blocking mailbox calls: the controllers must answer).

        Enabling comes later, in the first slow tick that has every status and a MoCap fix,
        and only after :meth:`premotion_problem` found the MoCap pose of the base consistent
        with the robot (else a STARTUP fault: nothing is enabled).

        The controllers' timeout flags are cleared last, for both devices in one pass
        (``clear_timeouts``): a clear re-arms a node's timeout, and the loop that commands
        the nodes starts right after."""
        self.arm.configure(clear=False)
        self.base.configure(clear=False)
        clear_timeouts([self.arm, self.base])

    @property
    def moving_allowed(self) -> bool:
        """True in READY and ACTIVE."""
        return self.state in (AgentState.READY, AgentState.ACTIVE)

    @property
    def stopped(self) -> bool:
        """True once stopped (fault or command)."""
        return self.state in (AgentState.STOPPED, AgentState.FAULT)

    def stop(self, reason: str, code: AgentFault = AgentFault.OPERATOR) -> None:
        """Stop from outside (operator): a fault record, devices ramp down, coordinator told."""
        self._fault(self.clock.now(), code, reason)

    def inject_nan_report(self) -> None:
        """Fault injection: the next report carries NaN in its tool velocity."""
        self._inject_nan = True

    def _halt(self, now: float, state: AgentState, code: AgentFault, reason: str) -> None:
        if self.stopped:
            return
        self.state = state
        self.stop_time_s = now
        self.records.append(AgentRecord(now, code, reason))
        self.arm.stop()
        self.base.stop()
        self._x_tilde = self._x_command = None
        log_fn = log.error if state is AgentState.FAULT else log.info
        log_fn("agent %s: %s at t=%.3f s: %s", self.params.name, state.value, now, reason)

    def _fault(self, now: float, code: AgentFault, reason: str) -> None:
        if self.stopped:
            return
        self._halt(now, AgentState.FAULT, code, reason)
        self._send_report(now)  # tell the coordinator at once, not at the next slow tick

    # --- inputs ----------------------------------------------------------------------------
    def take_mocap(self, data: bytes, now: float) -> None:
        """Feed one NatNet datagram received at ``now`` [s] (lockstep: in-process bytes)."""
        self._take_poses(self.mocap.handle_datagram(data, now))

    def _take_poses(self, poses: Sequence[RigidBodyPose]) -> None:
        for pose in poses:
            if pose.robot == self.params.name:
                self._last_pose = pose
                if self._first_fix is None and self.state is AgentState.INIT:
                    self._first_fix = (pose.position[0], pose.position[1])
                    odom = self.base.pose
                    self._odom_first = (odom.x, odom.y)
                if self.estimator.add_mocap(pose.planar()):
                    self.mocap_fixes += 1

    def _odometry(self, now: float) -> None:
        pose = self.base.pose
        last, self._odom_last = self._odom_last, pose
        if last is None:
            return
        d = between((last.x, last.y, last.yaw), (pose.x, pose.y, pose.yaw))
        self.estimator.add_odometry(OdometryIncrement(now, d[0], d[1], d[2]))

    def _configuration(self, now: float) -> FloatArray | None:
        """q = [arm (5) measured; base x, y, yaw estimated]; None when not available."""
        arm = self.arm.joint_state.positions
        if any(math.isnan(a) for a in arm):
            return None
        est = self.estimator.estimate(now)
        return np.array([*arm, est.x, est.y, est.yaw])

    # --- watchdogs -------------------------------------------------------------------------
    def _watch(self, now: float) -> None:
        """Check every hop; any failure -> fault (stop + tell the coordinator)."""
        if self.stopped:
            return
        for dev in (self.arm, self.base):
            if dev.state is DeviceState.FAULT:
                self._fault(now, AgentFault.DRIVER, f"{dev.name}: {dev.fault}")
                return
            if self.moving_allowed and dev.state is not DeviceState.ENABLED:
                self._fault(now, AgentFault.DRIVER, f"{dev.name}: stopped: {dev.last_stop}")
                return
        age = self.link.command_age(now)
        if age is not None and age > self.params.coordinator_timeout_s:
            self._fault(now, AgentFault.LOST_COORDINATOR, f"no command for {1e3 * age:.0f} ms")
            return
        if self.state is not AgentState.INIT:
            self._watch_mocap(now)

    def _watch_mocap(self, now: float) -> None:
        pose = self._last_pose
        age = math.inf if pose is None else now - pose.received_at
        if age > self.params.mocap_timeout_s:
            self._fault(now, AgentFault.LOST_MOCAP, f"no MoCap pose for {1e3 * age:.0f} ms")

    def _watch_startup(self, now: float) -> None:
        if self._started_at is None:
            self._started_at = now
        if now - self._started_at > self.params.startup_timeout_s:
            missing = []
            if any(math.isnan(a) for a in self.arm.joint_state.positions):
                missing.append("arm statuses")
            if not self.estimator.initialized:
                missing.append("a MoCap fix")
            self._fault(now, AgentFault.STARTUP, f"no {' and '.join(missing) or 'enable'}")

    def _try_enable(self, now: float) -> None:
        ready = self.estimator.initialized and not any(
            math.isnan(a)
            for a in (*self.arm.joint_state.positions, *self.base.joint_state.positions)
        )
        if not ready:
            self._watch_startup(now)
            return
        problem = self.premotion_problem()
        if problem is not None:
            self._fault(now, AgentFault.STARTUP, f"pre-motion check: {problem}")
            return
        try:
            self.arm.enable()
            self.base.enable()
        except YoubotHilError as exc:
            self._fault(now, AgentFault.DRIVER, f"enable failed: {exc}")
            return
        self.state = AgentState.READY
        log.info("agent %s: ready at t=%.3f s", self.params.name, now)

    def premotion_problem(self) -> str | None:
        """Why the MoCap pose of the base disagrees with the robot, or None (before enable).

        Four checks: the MoCap base is level (``max_tilt_rad``) and near the floor
        (``max_height_m``): a wrong up axis tilts it by 90 degrees and turns a horizontal
        coordinate into its height; it is where ``start_pose`` says (when set); and since
        the first fix it moved as the wheel odometry did (``max_start_error_m``: the robot
        stands still in INIT, so a moving body is someone else's rigid body).
        """
        pose, p = self._last_pose, self.params
        if pose is None:
            return "no MoCap pose of this robot"
        up = quat_rotate(pose.orientation, (0.0, 0.0, 1.0))
        tilt = math.acos(max(-1.0, min(1.0, up[2])))
        if tilt > p.max_tilt_rad:
            return (
                f"the MoCap pose of {p.name}'s base is tilted {math.degrees(tilt):.0f} deg "
                f"(allowed {math.degrees(p.max_tilt_rad):.0f}): the MoCap up axis does not "
                "match Motive's streaming Up Axis ([mocap.transform] up, docs/bring-up.md), or "
                "the rigid body was not created level"
            )
        x, y, yaw = pose.position[0], pose.position[1], pose.yaw
        z = pose.position[2]
        if abs(z) > p.max_height_m:
            return (
                f"the MoCap pose of {p.name}'s base is at height {z:.3f} m (allowed "
                f"+-{p.max_height_m} m for a base on the floor): the MoCap up axis does not "
                "match Motive's streaming Up Axis ([mocap.transform] up, docs/bring-up.md)"
            )
        if p.start_pose is not None:
            sx, sy, syaw = p.start_pose
            dist, dyaw = math.hypot(x - sx, y - sy), abs(wrap_angle(yaw - syaw))
            if dist > p.max_start_error_m or dyaw > p.max_start_error_rad:
                return (
                    f"MoCap has {p.name} at ({x:.3f} m, {y:.3f} m, {yaw:.3f} rad), its "
                    f"start_pose is ({sx:.3f}, {sy:.3f}, {syaw:.3f}): {dist:.3f} m and "
                    f"{dyaw:.3f} rad apart (allowed {p.max_start_error_m} m, "
                    f"{p.max_start_error_rad} rad): wrong rigid body id or robot placed wrong"
                )
        if self._first_fix is not None and self._odom_first is not None:
            odom = self.base.pose
            moved_mocap = math.hypot(x - self._first_fix[0], y - self._first_fix[1])
            moved_odom = math.hypot(odom.x - self._odom_first[0], odom.y - self._odom_first[1])
            if abs(moved_mocap - moved_odom) > p.max_start_error_m:
                return (
                    f"the MoCap body of {p.name} moved {moved_mocap:.3f} m while its wheel "
                    f"odometry moved {moved_odom:.3f} m (allowed difference "
                    f"{p.max_start_error_m} m): the rigid body is not this robot's base"
                )
        return None

    # --- ticks -----------------------------------------------------------------------------
    def fast_tick(self, now: float, deadline: float | None = None) -> None:
        """The arm tick at ``now`` [s] (released at ``deadline``, default ``now``)."""
        self.fast_timer.begin(now if deadline is None else deadline, now)
        try:
            self._fast(now)
        finally:
            self.fast_timer.end(self.clock.now())

    def _fast(self, now: float) -> None:
        if self.poll_mocap:
            self._poll_mocap_socket(now)
        self.arm.read(now)
        if self.moving_allowed:
            self._watch(now)
        if self.state is AgentState.ACTIVE and self._x_tilde is not None:
            self._arm_command(now, self._x_tilde)
        elif self.arm.state is DeviceState.ENABLED:
            self.arm.set_joint_velocities([0.0] * ARM_DOF)
        self.arm.write(now)

    def _poll_mocap_socket(self, now: float) -> None:
        try:
            self._take_poses(self.mocap.poll(0.0))
        except YoubotHilError as exc:
            log.warning("agent %s: mocap poll: %s", self.params.name, exc)

    def _arm_command(self, now: float, x_tilde: FloatArray) -> None:
        try:
            q = self._configuration(now)
            if q is None:
                raise MocapTimeout("no arm state")
            twist = self.base.predicted_twist_at(now)
            qdot = self.ctrl.tpik2(
                q,
                np.array([twist.vx, twist.vy, twist.wz]),
                now,
                x_tilde,
                np.asarray(self.arm.commanded_velocities),
                self.arm.ramp_interval(now),  # late ticks: the driver ramps further
            )
            res = self.ctrl.last_residual
            self.residual_max = max(self.residual_max, res)
            self.residual_sum += res
            self.residual_count += 1
            self.arm.set_joint_velocities(qdot.tolist())
        except MocapInconsistent as exc:
            self._fault(now, AgentFault.MOCAP_INCONSISTENT, str(exc))
        except MocapTimeout as exc:
            self._fault(now, AgentFault.LOST_MOCAP, str(exc))
        except YoubotHilError as exc:
            self._fault(now, _code_of(exc), f"TPIK2: {exc}")

    def slow_tick(self, now: float, deadline: float | None = None) -> None:
        """The base tick at ``now`` [s] (released at ``deadline``, default ``now``)."""
        self.slow_timer.begin(now if deadline is None else deadline, now)
        try:
            self._slow(now)
        finally:
            self.slow_timer.end(self.clock.now())
            self.slow_ticks += 1

    def _slow(self, now: float, part: str = "both") -> None:
        """The base tick; ``part``: "both" (one piece: lockstep, or rates without a fast
        tick in between), or its two halves on the wall clock (:meth:`run`): "report"
        (sense, the cooperation report) and, after the next fast tick, "base" (TPIK1 and
        the base command)."""
        if part == "base":
            if self.moving_allowed:
                self._control(now, "base")
            self.base.write(now)
            return
        self.base.read(now)
        if not any(math.isnan(p) for p in self.base.joint_state.positions):
            self._odometry(now)
        command = self.link.poll(now)
        if self.state is AgentState.INIT:
            self.link.register(self.params.name, self.params.base_rate_hz)
            self._try_enable(now)
        self._watch(now)
        if command is not None:
            self._on_command(now, command)
        if self.moving_allowed:
            self._control(now, part)
        self._send_report(now)
        if part == "both":
            self.base.write(now)

    def _slow_begin(self, now: float, deadline: float) -> None:
        """First half of a split base tick: sense and report; its timer is suspended."""
        self.slow_timer.begin(deadline, now)
        try:
            self._slow(now, "report")
        finally:
            self.slow_timer.suspend()

    def _slow_finish(self, now: float) -> None:
        """Second half, after the next fast tick: TPIK1 and the base command."""
        self.slow_timer.resume()
        try:
            self._slow(now, "base")
        finally:
            self.slow_timer.end(self.clock.now())
            self.slow_ticks += 1

    def _on_command(self, now: float, command: CoordinatorCommand) -> None:
        if self.stopped or self.state is AgentState.INIT:
            return
        if command.stop or command.action is Action.STOP:
            why = f"coordinator stop ({command.stop_code}): {command.reason}"
            self._halt(now, AgentState.STOPPED, AgentFault.COORDINATOR_STOP, why)
            return
        self._desired = np.asarray(command.desired_velocity, dtype=np.float64)
        if command.action is Action.TRANSPORT:
            self.state = AgentState.ACTIVE
            self._x_command = command.velocity_array()
        else:
            self._x_command = None

    def _control(self, now: float, part: str = "both") -> None:
        """``part`` "both": the cooperation report (non-cooperative TPIK1) and the base
        command (TPIK1 with x_tilde) at one configuration; "report" or "base": one of them
        (the split base tick), each at the configuration of its own time."""
        try:
            q = self._configuration(now)
            if q is None:
                raise MocapTimeout("no arm state")
            if part != "base":
                self._noncooperative(now, q)
                if part == "report":
                    return
            else:
                self.ctrl.model.update(q)  # the fast tick in between moved the model
            self._x_tilde = self._tracked(q)
            if self.state is AgentState.ACTIVE and self._x_tilde is not None:
                r = self.ctrl.tpik1(q, now, x_tilde=self._x_tilde)
                self.base.set_twist(*(float(v) for v in r.base_twist))
                self.sample.base_command = r.base_twist
            else:
                self.base.set_twist(0.0, 0.0, 0.0)
        except MocapInconsistent as exc:
            self._fault(now, AgentFault.MOCAP_INCONSISTENT, str(exc))
        except MocapTimeout as exc:
            self._fault(now, AgentFault.LOST_MOCAP, str(exc))
        except YoubotHilError as exc:
            self._fault(now, _code_of(exc), f"TPIK1: {exc}")

    def _tracked(self, q: FloatArray) -> FloatArray | None:
        """x_tilde plus a saturated correction toward the cooperative reference.

        Every agent integrates the same x_tilde (the coordinator's commands) into a reference
        object pose, starting from its own tool pose when TRANSPORT begins; the top task then
        tracks ``x_tilde + k (reference - tool pose)`` (position error, and log3 of the
        rotation error, world axes). Without it each agent's tracking errors (wheel slew,
        estimator noise, discrete time) integrate into a drift of the tool frames apart: the
        grasp would not hold.
        """
        if self._x_command is None or self.state is not AgentState.ACTIVE:
            self._reference = None
            return None
        x = self._x_command
        tool = self.ctrl.model.tool_placement()
        if self._reference is None:
            self._reference = tool.copy()
        else:
            dt = 1.0 / self.params.base_rate_hz
            ref = self._reference
            ref.translation = ref.translation + dt * x[:3]
            ref.rotation = pin.exp3(dt * x[3:]) @ ref.rotation
        k = self.params.tracking_gain
        lin = k * (self._reference.translation - tool.translation)
        ang = k * np.asarray(pin.log3(self._reference.rotation @ tool.rotation.T))
        lin_max, ang_max = self.params.tracking_max
        lin *= min(1.0, lin_max / max(float(np.linalg.norm(lin)), 1e-12))
        ang *= min(1.0, ang_max / max(float(np.linalg.norm(ang)), 1e-12))
        out: FloatArray = x + np.concatenate([lin, ang])
        return out

    def _noncooperative(self, now: float, q: FloatArray) -> None:
        """TPIK1 as if alone: tool task = hold the current object pose + x_dot_d."""
        model = self.ctrl.model
        model.update(q)
        self.stack.tool.set_target(model.tool_placement(), self._with_detour(model))
        r = self.ctrl.tpik1(q, now, report=True)
        if r.tool_velocity is None or r.admissible is None:
            raise MocapTimeout("no cooperation report")  # pragma: no cover - report=True
        lo, hi = self.params.admissible_band
        h = sharpen_admissible(r.admissible, lo, hi, r.admissible_spectrum)
        s = self.sample
        s.time_s, s.q = now, q.copy()
        s.tool_velocity, s.desired = r.tool_velocity.copy(), self._desired.copy()
        s.cooperative = ZERO6.copy() if self._x_command is None else self._x_command.copy()
        s.admissible_rank = float(np.trace(h))
        self._admissible = h
        s.avoidance_activation, s.avoidance_rate = 0.0, 0.0
        for obs in (self.stack.obstacles, self.stack.object_obstacles):
            if obs is None:
                continue
            row = int(np.argmax(obs.a_int))
            if float(obs.a_int[row]) > s.avoidance_activation:
                s.avoidance_activation = float(obs.a_int[row])
                s.avoidance_rate = float(obs.xdot[row])

    def _with_detour(self, model: YoubotModel) -> FloatArray:
        """The desired tool velocity of this agent's non-cooperative solve: the group's
        ``x_dot_d`` plus a sideways detour when an obstacle stands dead ahead of its base
        (:meth:`ObstacleTask.detour`, toward the carried object's side, from the obstacle
        rows of the last solve). The detour enters the cooperation as this agent's own
        desire, so the compromise (eq. 9) moves the group around the obstacle; the
        cooperative solve stays the coordinator's."""
        obs = self.stack.obstacles
        speed = self.params.detour_speed
        if obs is None or speed <= 0.0 or not obs.a_int.any():
            return self._desired  # no avoidance row active: nothing to compute
        q = model.q_view
        toward = model.tool_placement().translation[:2] - q[ARM_DOF : ARM_DOF + 2]
        side = obs.detour(self._desired[:2], toward, speed)
        if not side.any():
            return self._desired
        out = self._desired.copy()
        share = math.hypot(float(side[0]), float(side[1])) / speed  # head-on share in [0, 1]
        out[:2] *= 1.0 - share  # blocked ahead: ask for the step aside instead
        out[:2] += side
        return out

    # --- report ----------------------------------------------------------------------------
    def _status(self) -> AgentStatus:
        return {
            AgentState.INIT: AgentStatus.IDLE,
            AgentState.READY: AgentStatus.READY,
            AgentState.ACTIVE: AgentStatus.ACTIVE,
            AgentState.STOPPED: AgentStatus.STOPPED,
            AgentState.FAULT: AgentStatus.FAULT,
        }[self.state]

    def _object_pose(self) -> tuple[FloatArray, FloatArray]:
        placement = self.ctrl.model.tool_placement()
        xyzquat = pin.SE3ToXYZQUAT(placement)
        return np.asarray(xyzquat[:3]), np.asarray(xyzquat[3:])

    def _send_report(self, now: float) -> None:
        moving = self.moving_allowed and self.sample.time_s == now
        velocity = self.sample.tool_velocity if moving else ZERO6
        admissible = self._admissible if moving else np.eye(6)
        if self._inject_nan and moving:
            velocity = np.full(6, np.nan)
        position, quaternion = self._object_pose()
        last = self.records[-1] if self.records else None
        code = int(last.code) if last is not None and self.state is AgentState.FAULT else 0
        reason = last.reason if last is not None and self.stopped else ""
        try:
            report = AgentReport.from_arrays(
                self.slow_ticks, now, velocity, admissible, position, quaternion,
                self._status(), code, reason,
            )  # fmt: skip
        except YoubotHilError as exc:  # NaN/inf never leaves the agent
            self._inject_nan = False
            self._fault(now, AgentFault.NON_FINITE, f"report refused: {exc}")
            return
        self.link.report(report)

    # --- wall-clock loop -------------------------------------------------------------------
    def run(
        self,
        duration_s: float | None = None,
        should_stop: Callable[[], bool] | None = None,
        linger_s: float = 0.5,
        gc_control: GcControl | None = None,
        before_tick: Callable[[float, bool], None] | None = None,
    ) -> None:
        """Tick on absolute deadlines of the clock until ``duration_s`` passes, or
        ``should_stop()`` (-> operator stop), or ``linger_s`` after the robot stopped
        (the devices keep ramping down and the stop keeps being reported meanwhile).

        ``before_tick(now, slow)`` runs before each fast tick (``slow``: a slow tick
        follows), outside the timed step: a host that steps a simulated robot uses it.

        A release that is already past when the loop gets to it is skipped (counted as a
        miss); more than ``max_consecutive_misses`` in a row is a DEADLINE fault.

        The base tick runs in two halves so that no arm period carries all of it: after its
        fast tick, the sensing and the cooperation report (the non-cooperative TPIK1); after
        the next fast tick, TPIK1 with the coordinator's velocity and the base command, at
        that tick's configuration (one arm period, 4 ms, later). Its timer counts both
        halves (not the fast tick between). Lockstep (:meth:`slow_tick`) runs it whole.

        While it runs, the interpreter's switch interval is
        ``youbot_hil.common.threads.RT_SWITCH_INTERVAL_S`` (0.2 ms): another Python thread
        of the process (the telemetry consumer, a transport's) that is inside one long
        call hands the lock to the loop within that, not after CPython's default 5 ms,
        more than one arm period's slack.
        """
        interval = sys.getswitchinterval()
        prompt_lock_handoff()
        try:
            self._run(duration_s, should_stop, linger_s, gc_control, before_tick)
        finally:
            sys.setswitchinterval(interval)

    def _run(
        self,
        duration_s: float | None,
        should_stop: Callable[[], bool] | None,
        linger_s: float,
        gc_control: GcControl | None,
        before_tick: Callable[[float, bool], None] | None,
    ) -> None:
        period = 1.0 / self.params.arm_rate_hz
        ratio = self.params.ratio
        split = ratio > 1  # the base tick in two halves around the next fast tick
        pending = False  # the second half is due
        t0 = self.clock.now()
        k = 0
        while True:
            deadline = t0 + k * period
            self.clock.sleep_until(deadline)
            now = self.clock.now()
            behind = int((now - deadline) / period)
            if behind > 0:
                self.fast_timer.skip(behind)
                k += behind
                deadline = t0 + k * period
            if before_tick is not None:
                before_tick(now, k % ratio == 0)
            self.fast_tick(now, deadline)
            if pending:
                pending = False
                self._slow_finish(now)
                if gc_control is not None:
                    gc_control.collect_young()
            if k % ratio == 0 and split:
                self._slow_begin(now, deadline)
                pending = True
            elif k % ratio == 0:
                self.slow_tick(now, deadline)
                if gc_control is not None:
                    gc_control.collect_young()
            self._check_budget(now)
            k += 1
            if self._done(now, t0, duration_s, should_stop, linger_s):
                return

    def _check_budget(self, now: float) -> None:
        worst = max(self.fast_timer.consecutive_misses, self.slow_timer.consecutive_misses)
        if worst > self.params.max_consecutive_misses and not self.stopped:
            why = f"{worst} deadline misses in a row (budget {self.params.max_consecutive_misses})"
            self._fault(now, AgentFault.DEADLINE, why)

    def _done(
        self,
        now: float,
        t0: float,
        duration_s: float | None,
        should_stop: Callable[[], bool] | None,
        linger_s: float,
    ) -> bool:
        if should_stop is not None and not self.stopped and should_stop():
            self.stop("operator stop")
        if self.stop_time_s is not None and now - self.stop_time_s >= linger_s:
            return True
        return duration_s is not None and now - t0 >= duration_s

    def close(self) -> None:
        """Send zeros and let go of the devices and sockets (never raises)."""
        for dev in (self.arm, self.base):
            dev.close()
        self.mocap.close()
        self.link.close()


def _code_of(exc: YoubotHilError) -> AgentFault:
    text = str(exc).lower()
    if "nan" in text or "finite" in text:
        return AgentFault.NON_FINITE
    return AgentFault.DRIVER if isinstance(exc, DriverError) else AgentFault.SOLVER
