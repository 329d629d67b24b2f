"""Vehicle-arm coordination (seed 3.2.6): TPIK1 for the base, TPIK2 for the arm.

* :meth:`VehicleArmController.tpik1` (base rate, e.g. 50 Hz): the whole hierarchy over
  y_dot; the base twist is kept (``Tpik1Result.base_twist``), the arm part is discarded.
* :meth:`VehicleArmController.tpik2` (arm rate, e.g. 250 Hz): the vehicle velocity
  constraint (non-reactive, J = [0 I3], x_dot = MEASURED base twist) on top, then the same
  hierarchy; returns the arm joint velocities that are optimal for what the base really does.

Both take the time ``t`` [s] (action transitions) and may run at different rates on
different configurations. Each call runs the model kinematics once.

Cooperation (seed 3.3, TPIK.md). Every slow tick, agent i:

1. ``r = ctrl.tpik1(q, t, report=True)`` - the non-cooperative run (no ``x_tilde``);
   ``r.tool_velocity`` is x_dot_t,i = J_t y_dot (eq. 8), 6-D [m/s; rad/s], tool frame
   origin, world axes (LOCAL_WORLD_ALIGNED; all agents must share the world frame);
   ``r.admissible`` is H_i (6, 6) = (J_t Q)(J_t Q)^#, Q the iCAT projector left after the
   levels ABOVE the tool level (``SolveResult.projectors``; Q = I if the tool level is the
   first one solved), so H_i excludes the tool directions the safety levels (joint limits,
   obstacles, ...) already hold, damped for continuity: H_Q = U diag(s^2 / (s^2 +
   h_damping^2)) U^T with X = J_t Q = U S V^T (``pinv.damped_range_projector``). With an
   iCAT solver H also says what that solver's own damping delivers along J_t: with
   K = J_t J_t^# = V diag(w^2 / (w^2 + p(w))) V^T over the eigenvalues w of J_t J_t^T and p
   the solver's damping law (``pinv.achieved_range_projector``), H = K^1/2 H_Q K^1/2. A tool
   direction the arm and base move well (w >= s_th) keeps H_Q; one they move poorly (an arm
   near a singularity; a far object frame, where the 5-DOF arm reaches the object's roll
   only through the lever arm) counts by the fraction the damped solve would deliver, so
   the coordinator's projection (eqs. 10-11) keeps it out of x_tilde instead of asking what
   this agent would not do. With another solver (QP): H = H_Q.
2. sends (x_dot_t,i, H_i) to the coordinator, receives x_tilde;
3. ``ctrl.tpik1(q, t, x_tilde=x_tilde)`` -> base twist; fast ticks:
   ``ctrl.tpik2(q, v_measured, t, x_tilde=x_tilde)`` -> arm joint velocities.

With ``x_tilde`` given, the cooperative tool velocity task (J = J_t, x_dot = x_tilde,
a = 1) is placed at the highest priority of TPIK1 and right below the vehicle constraint
in TPIK2 (action A_c); without it, that level is absent.

Bounds passed to the solver: arm |q_dot| <= arm_velocity with position-limit braking
(q_dot <= brake_gain (upper - q), q_dot >= brake_gain (lower - q)); base twist within
``base_velocity`` in TPIK1; in TPIK2 the base bound is widened to contain the measured twist
(the base is not commanded there, and the constraint must hold).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from youbot_hil.common.errors import ConfigError, SolverError
from youbot_hil.control.model.levels import (
    ARM_DOF,
    ARM_SLICE,
    BASE_DOF,
    BASE_SLICE,
    N_DOF,
    FloatArray,
    SolveResult,
    TaskLevel,
    VelocityBounds,
)
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.solvers.icat import IcatConfig, IcatSolver
from youbot_hil.control.solvers.pinv import (
    achieved_range_projector,
    damped_range_projector,
    unprojected_admissible_spectrum,
)
from youbot_hil.control.tasks import BaseVelocityLimitTask, CooperativeVelocityTask, Task
from youbot_hil.control.tasks.actions import ActionManager, Level, LevelStack
from youbot_hil.control.tasks.velocity import DampingTask, VehicleVelocityTask

YOUBOT_ICAT = IcatConfig(s_th=1e-2, lambda_=1e-4)
"""iCAT parameters of TPIK1 on the youBot (all 8 columns): the reference code's s_th = 0.01
in the squared units of X^T A X (damping below sigma = 0.1). With three or four robots the
end robots reach the object frame's roll only through the lever arm (sigma 0.063 at 1.35 m):
damped here, and H (eqs. 10-11) counts it as the fraction the solve delivers. With 1e-3 here
too the group asks that roll of them: gripper displacement seed 6.1 mm, three robots 10.4 mm,
four 18.8 mm, against 2.7, 4.7 and 5.4 mm with this pair (measured before the base's
wheel-ramp prediction, which brought them to 1.2, 2.3 and 2.1 mm; docs/object-avoidance.md,
"One tuning" and item 9)."""

YOUBOT_ICAT_ARM = IcatConfig(s_th=1e-3, lambda_=1e-4)
"""iCAT parameters of TPIK2 on the youBot (the 5 arm columns, the base measured): damping
below sigma = 0.03. A 6-D tool or cooperative task on 5 joints leaves no null space, so
whatever its damping withholds goes to the levels below it: with s_th = 0.01 the joint-limit
level leaked into the cooperative correction (residual 2.4 mm/s where TPIK1 left 0.6 mm/s)
and the shape level held the reached tool 2.5 cm off its target (7.7 mm with this)."""


def youbot_solvers(copy_result: bool = True) -> tuple[IcatSolver, IcatSolver]:
    """The youBot's one iCAT tuning, as used by the agent, the tests and the bench:
    (TPIK1 solver over 8 columns, TPIK2 solver over the 5 arm columns). ``copy_result``:
    see :class:`IcatConfig`."""
    return (
        IcatSolver(replace(YOUBOT_ICAT, copy_result=copy_result)),
        IcatSolver(replace(YOUBOT_ICAT_ARM, copy_result=copy_result), n=ARM_DOF),
    )


CORRECTION_LEVELS = frozenset({"physical", "obstacles", "damping"})
"""The levels of the default stack that TPIK2 keeps when it solves the correction to TPIK1's
arm part (see :meth:`VehicleArmController.tpik2`): the safety levels and the final damping.
The optimisation levels (heading, manipulability, tool, shape) already shaped TPIK1's
solution over all 8 columns; in the correction they would only leak into the directions
the arm alone moves the tool poorly in (damped near a singularity) and move the tool away
from the cooperative velocity."""


class Solver(Protocol):
    """What the controller needs of a TPIK solver (IcatSolver, HqpSolver)."""

    def solve(
        self, levels: Sequence[TaskLevel], bounds: VelocityBounds | None = None
    ) -> SolveResult: ...


@dataclass(frozen=True)
class ControllerLimits:
    """Hard velocity bounds handed to the solver.

    Attributes:
        arm_velocity: |q_dot| limit per arm joint [rad/s] (URDF: pi/2).
        base_velocity: |vx| [m/s], |vy| [m/s], |wz| [rad/s] limits of the base twist.
        brake_gain: position-limit braking gain [1/s]: q_dot <= brake_gain (upper - q).
        arm_acceleration: the acceleration [rad/s^2] at which the driver ramps each arm
            joint's velocity (``youbot_driver`` AxisLimits.max_acceleration), five values;
            TPIK2 then only commands what the joints can reach by the next write (see
            :meth:`VehicleArmController.tpik2`). None: not taken into account.
    """

    arm_velocity: float = np.pi / 2
    base_velocity: tuple[float, float, float] = (0.6, 0.6, 1.2)
    brake_gain: float = 10.0
    arm_acceleration: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        vals: tuple[float, ...] = (self.arm_velocity, *self.base_velocity, self.brake_gain)
        if self.arm_acceleration is not None:
            if len(self.arm_acceleration) != ARM_DOF:
                raise ConfigError(
                    f"controller limits: {len(self.arm_acceleration)} arm accelerations "
                    f"for {ARM_DOF} joints"
                )
            vals = (*vals, *self.arm_acceleration)
        if not all(np.isfinite(v) and v > 0.0 for v in vals):
            raise ConfigError(f"controller limits must be finite and > 0: {self}")


@dataclass
class Tpik1Result:
    """Output of TPIK1.

    Attributes:
        base_twist: commanded base twist [vx m/s, vy m/s, wz rad/s], base frame, (3,).
        ydot: the full solution y_dot (8,) (its arm part is not to be actuated).
        tool_velocity: x_dot_t = J_t y_dot [m/s (3); rad/s (3)], world axes (report only).
        admissible: H = (J_t Q)(J_t Q)^# (6, 6) (report only).
        admissible_spectrum: where no level above the tool's was solved (Q = I), the
            eigenvalues (6,) ascending and eigenvectors (6, 6, columns) of ``admissible``,
            from which it was formed (report only; else None).
        levels: names of the levels solved, in priority order.
    """

    base_twist: FloatArray
    ydot: FloatArray
    tool_velocity: FloatArray | None = None
    admissible: FloatArray | None = None
    admissible_spectrum: tuple[FloatArray, FloatArray] | None = None
    levels: list[str] = field(default_factory=list)


class VehicleArmController:
    """TPIK1 / TPIK2 over one ActionManager hierarchy.

    Args:
        model: the youBot model (its kinematics are re-run by each call).
        actions: the action manager (unified hierarchy and a_p(t)).
        tool_task: the task whose Jacobian defines J_t (x_dot_t and H); usually the
            ToolPoseTask of the hierarchy.
        solver: TPIK solver over the 8 columns of y_dot (TPIK1; TPIK2 when ``arm_solver``
            is None).
        arm_solver: a solver built for n = 5 (e.g. ``IcatSolver(n=5)``): TPIK2 then solves
            the REDUCED hierarchy (see :meth:`tpik2`). None: TPIK2 stacks the vehicle
            velocity level literally on top and uses ``solver``.
        limits: the hard bounds.
        h_damping: damping of the pseudo-inverse of J_t Q in H (singular values below it
            count as not admissible) [m/s per unit y_dot]; with an iCAT solver H is also
            limited to what that solver's own damping delivers along J_t (module docstring).
    """

    def __init__(
        self,
        model: YoubotModel,
        actions: ActionManager,
        tool_task: Task,
        solver: Solver,
        arm_solver: Solver | None = None,
        limits: ControllerLimits | None = None,
        h_damping: float = 1e-2,
    ) -> None:
        if not any(tool_task in lv.tasks for lv in actions.hierarchy):
            raise ConfigError(f"tool task {tool_task.name!r} is not in the hierarchy")
        self.model = model
        self.actions = actions
        self.tool_task = tool_task
        self.solver = solver
        self.arm_solver = arm_solver
        self.limits = limits if limits is not None else ControllerLimits()
        self.h_damping = float(h_damping)
        self.vehicle = VehicleVelocityTask()
        self.cooperative = CooperativeVelocityTask()
        coop = Level("cooperative_velocity", [self.cooperative])
        top = Level("vehicle_velocity", [self.vehicle])
        names = [lv.name for lv in (top, coop, *actions.hierarchy)]
        if len(set(names)) != len(names):
            raise ConfigError(f"level names must be unique: {names}")
        self._level_index = {name: i for i, name in enumerate(names)}
        # one stack for both solves: TPIK1 leaves the vehicle level out (a_p = 0)
        self._stack = LevelStack([top, coop, *actions.hierarchy])
        self._tool_index = next(
            i for i, lv in enumerate(actions.hierarchy) if tool_task in lv.tasks
        )
        self._base_limit_tasks = [
            t for lv in actions.hierarchy for t in lv.tasks if isinstance(t, BaseVelocityLimitTask)
        ]
        self._box = np.zeros((2, N_DOF))  # rows: lower, upper
        self._lower = self._box[0]
        self._upper = self._box[1]
        self._box_arm = self._box[:, ARM_SLICE]
        self._arm_limits = np.stack([model.arm_lower_view, model.arm_upper_view])
        self._ap1 = np.zeros(len(self._stack.levels))
        self._ap2 = np.zeros(len(self._stack.levels))
        self._base_limit = np.asarray(self.limits.base_velocity, dtype=float)
        self._bounds_obj = VelocityBounds.__new__(VelocityBounds)
        self._bounds_obj.lower, self._bounds_obj.upper = self._lower, self._upper
        self._arm_bounds = VelocityBounds.__new__(VelocityBounds)
        self._arm_bounds.lower = self._lower[ARM_SLICE]
        self._arm_bounds.upper = self._upper[ARM_SLICE]
        st = self._stack
        self._j_base = st.J[:, BASE_SLICE]
        self._j_arm = st.J[:, ARM_SLICE]
        # the reduced solve's columns, copied C-contiguous: the compiled solve then runs on
        # the one array layout TPIK1 uses too (jit.warmup compiles one signature, not two)
        self._j_arm_c = np.zeros((st.J.shape[0], ARM_DOF))
        self._xred = np.zeros_like(st.xdot)
        self._reduced = [
            _view(lv.name, st.J[sl, ARM_SLICE], self._xred[sl], st.A[sl])
            for lv, sl in zip(st.levels, st.slices, strict=True)
        ]
        self.last_base_twist = np.zeros(BASE_DOF)
        self.arm_prior = np.zeros(ARM_DOF)
        """The arm part of the last cooperative TPIK1 solution [rad/s] (TPIK2's prior)."""
        self._prior_valid = False
        self.use_prior = True
        """TPIK2 solves for the correction to ``arm_prior`` (see :meth:`tpik2`)."""
        self.last_residual = 0.0
        """||x_tilde - J_t y_dot|| of the last cooperative TPIK2 [m/s and rad/s, one norm]."""
        self._damping_rows = [
            sl
            for lv, sl in zip(self._stack.levels, self._stack.slices, strict=True)
            if any(isinstance(t, DampingTask) for t in lv.tasks)
        ]
        self._keep_rows = np.ones(len(st.xdot), dtype=np.int64)
        for sl in self._damping_rows:
            self._keep_rows[sl] = 0
        self._optional = np.array(
            [i for i, name in enumerate(names) if i >= 2 and name not in CORRECTION_LEVELS],
            dtype=np.intp,
        )
        self._y2 = np.zeros(N_DOF)
        acc = self.limits.arm_acceleration
        self._acc = None if acc is None else np.asarray(acc, dtype=np.float64)
        self._reach = np.zeros((2, ARM_DOF))  # rows: lower, upper of the reachable velocities
        self._last_idx: list[int] = []  # the levels of the last solve (stack indices)
        self.reach_limited = 0
        """TPIK2 solves in which a joint was held at its reachable velocity (see tpik2)."""
        # C-contiguous, as _j_arm_c: the re-solves pass the compiled solve the array types
        # jit.warmup compiled for (tests: no compile inside a tick)
        self._j_held = np.zeros_like(self._j_arm_c)
        self._x_held = np.zeros_like(st.xdot)
        self._held_box = np.zeros((2, ARM_DOF))
        self._held_bounds = VelocityBounds.__new__(VelocityBounds)
        self._held_bounds.lower, self._held_bounds.upper = self._held_box[0], self._held_box[1]
        self._keep_f = self._keep_rows.astype(np.float64)
        self._box5 = np.zeros((2, ARM_DOF))  # the compiled TPIK2's arm bounds (lower, upper)
        self._zero_arm = np.zeros(ARM_DOF)
        self._qdot = np.zeros(ARM_DOF)
        self.fused = kernels.JIT_ENABLED
        """TPIK2's reduced solve in one compiled call (``kernels.tpik2_reduced``) with an
        iCAT arm solver; False: the numpy path it reproduces."""

    # --- bounds --------------------------------------------------------------------------
    def _bounds(self, base_extra: FloatArray | None) -> VelocityBounds:
        lim = self.limits
        vmax = lim.arm_velocity
        arm = self._box_arm  # [lower; upper] - q, braked, clipped to the velocity limit
        q = self.model.q_view
        if kernels.JIT_ENABLED:
            kernels.arm_bounds_c(q, self._arm_limits, lim.brake_gain, vmax, self._box)
        else:
            np.subtract(self._arm_limits, q[:ARM_DOF], out=arm)
            np.multiply(arm, lim.brake_gain, out=arm)
            np.minimum(arm, vmax, out=arm)
            np.maximum(arm, -vmax, out=arm)
            np.minimum(arm[0], arm[1], out=arm[0])
        vb = self._upper[BASE_SLICE]
        vb[:] = self._base_limit
        if base_extra is not None:
            np.maximum(vb, np.abs(base_extra) + 1e-6, out=vb)
        np.negative(vb, out=self._lower[BASE_SLICE])
        return self._bounds_obj

    def bounds(self) -> VelocityBounds:
        """The TPIK1 bounds at the model's current configuration (copies)."""
        b = self._bounds(None)
        return VelocityBounds(b.lower.copy(), b.upper.copy())

    # --- solves --------------------------------------------------------------------------
    def _set_cooperative(self, x_tilde: FloatArray | None, ap: FloatArray, idx: int) -> None:
        if x_tilde is None:
            ap[idx] = 0.0
        else:
            self.cooperative.set_velocity(x_tilde)
            ap[idx] = 1.0

    def tpik1(
        self, q: FloatArray, t: float, x_tilde: FloatArray | None = None, report: bool = False
    ) -> Tpik1Result:
        """TPIK1 at configuration ``q`` (8,) and time ``t`` [s] -> base twist.

        Args:
            x_tilde: cooperative tool velocity (6,) on top (action A_c), or None.
            report: also compute x_dot_t and H (the cooperation report).
        """
        self.model.update(q)
        self._ap1[2:] = self.actions.activations(t)
        self._set_cooperative(x_tilde, self._ap1, 1)
        result, levels = self._solve(self.solver, self._ap1, None, False)
        ydot = _checked(result.ydot, N_DOF, "TPIK1")
        base = ydot[BASE_SLICE].copy()
        self.last_base_twist[:] = base
        if x_tilde is not None:
            self.arm_prior[:] = ydot[ARM_SLICE]
            self._prior_valid = True
        elif not report:
            self._prior_valid = False
        for task in self._base_limit_tasks:
            task.observe(base)
        out = Tpik1Result(base, ydot.copy(), levels=[lv.name for lv in levels])
        if report:
            j_t = self.model.tool_jacobian()
            out.tool_velocity = j_t @ ydot
            out.admissible, out.admissible_spectrum = self._admissible(result, j_t, levels)
        return out

    def tpik2(
        self,
        q: FloatArray,
        base_twist: FloatArray,
        t: float,
        x_tilde: FloatArray | None = None,
        arm_velocity: FloatArray | None = None,
        dt: float = 0.0,
    ) -> FloatArray:
        """TPIK2 at configuration ``q`` (8,), MEASURED base twist ``base_twist``
        [vx m/s, vy m/s, wz rad/s] (base frame) and time ``t`` [s] -> arm joint
        velocities (5,) [rad/s].

        With ``arm_velocity`` (5,) [rad/s], the velocities the driver last commanded, a
        ``dt`` > 0 [s] to the next write, and ``ControllerLimits.arm_acceleration``, the
        result stays within what the joints can reach by then,
        ``arm_velocity +- arm_acceleration * dt`` (inside the velocity bounds). The driver
        ramps every joint at that acceleration anyway; left to it, a joint asked for more
        lags alone and the tool leaves the hierarchy's solution (measured: a 28 mrad grasp
        rotation in 0.4 s while a base turned). Here, when the solution asks a joint for
        more than it can reach, that joint is held at its reachable velocity and the whole
        hierarchy is solved again over the other joints, which take over what they can
        (saturation in the null space, one joint at a time, at most five solves; Flacco,
        De Luca, Khatib 2012). Counted in ``reach_limited``. Applies to the reduced
        solve (``arm_solver``); a QP arm solver gets the reachable box as its bounds.

        With an ``arm_solver`` the top level (base twist = measured, J = [0 I3], always
        feasible and full rank) is eliminated exactly instead of solved: its solution
        manifold is {y_dot : v = v_measured}, so every lower level k is solved over the arm
        columns alone, J_k,arm q_dot = x_dot_k - J_k,base v_measured (eq. 4 restricted to
        S_1). That is the same hierarchy with one level and three columns less.

        With a cooperative ``x_tilde`` and a cooperative TPIK1 solution available, TPIK2
        solves for the CORRECTION delta to TPIK1's arm part q_dot_1 (``arm_prior``):
        every level's reference becomes x_dot_k - J_k,base v - J_k,arm q_dot_1, the bounds
        are shifted by -q_dot_1, the final damping level asks delta = 0 (stay with TPIK1,
        which already minimised the norm), and q_dot = q_dot_1 + delta. TPIK1 solves the
        cooperative task over all 8 columns, so it is exact along the directions where the
        arm alone is weak (the base takes them); TPIK2 then only corrects for the base
        doing something else than TPIK1 asked (measured twist, one base period of motion),
        and the singular-value damping of a near-singular arm acts on that small
        correction instead of on the whole cooperative velocity. Where the correction is
        infeasible (bounds, singular arm) it degrades as iCAT does: damped, then scaled.
        ``last_residual`` is the cooperative task's residual ||x_tilde - J_t y_dot||.
        """
        self.vehicle.set_measured(base_twist)
        v = self.vehicle.xdot
        self.model.update(q)
        reach = None  # (the arm's velocity now [rad/s], the step it can take [rad/s])
        if self._acc is not None and arm_velocity is not None and dt > 0.0:
            reach = (arm_velocity, self._acc * float(dt))
        self._ap2[0] = 1.0
        self._ap2[2:] = self.actions.activations(t)
        self._set_cooperative(x_tilde, self._ap2, 1)
        if self.arm_solver is None:
            result, _ = self._solve(self.solver, self._ap2, v, False)
            return _checked(result.ydot, N_DOF, "TPIK2")[ARM_SLICE].copy()
        self._ap2[0] = 0.0  # the vehicle level is eliminated, not solved
        prior = (
            self.arm_prior
            if (x_tilde is not None and self._prior_valid and self.use_prior)
            else None
        )
        if prior is not None:
            self._ap2[self._optional] = 0.0  # the correction keeps only the safety levels
        if self.fused and type(self.arm_solver) is IcatSolver and self.arm_solver.jit:
            return self._tpik2_compiled(self.arm_solver, v, prior, reach, x_tilde is not None)
        result, _ = self._solve(self.arm_solver, self._ap2, v, True, prior, reach)
        qdot = _checked(result.ydot, ARM_DOF, "TPIK2").copy()
        if prior is not None:
            qdot += prior
        if reach is not None and type(self.arm_solver) is IcatSolver:
            qdot = self._hold_reachable(self.arm_solver, qdot, prior)
        if x_tilde is not None:  # the cooperative row holds J_t of this update
            self._y2[ARM_SLICE] = qdot
            self._y2[BASE_SLICE] = v
            err = self.cooperative.J.dot(self._y2)
            err -= self.cooperative.xdot
            self.last_residual = math.sqrt(float(err.dot(err)))
        return qdot

    def _tpik2_compiled(
        self,
        solver: IcatSolver,
        v: FloatArray,
        prior: FloatArray | None,
        reach: tuple[FloatArray, FloatArray] | None,
        cooperative: bool,
    ) -> FloatArray:
        """The reduced TPIK2 solve of :meth:`tpik2` after the task updates in one compiled
        call (``kernels.tpik2_reduced``: the numpy path's operations in its order)."""
        st = self._stack
        idx = st.fill_indices(self.model, self._ap2)
        self._last_idx = idx
        starts, ends = st.row_ranges(idx)
        buffers = solver.kernel_buffers(len(idx))
        if buffers is None:  # pragma: no cover - the caller checked solver.jit
            raise SolverError("TPIK2: the arm solver runs no compiled kernel")
        eye, qs, rho, params, use_box = buffers
        now, step = reach if reach is not None else (self._zero_arm, self._zero_arm)
        lim, out = self.limits, self._qdot
        coop = st.slices[1] if cooperative else slice(0, 0)
        try:
            status, residual = kernels.tpik2_reduced_c(
                st.J, st.xdot, st.A, starts, ends, self._keep_rows, self._keep_f, v,
                self.arm_prior if prior is None else prior, prior is not None,
                self.model.q_view, self._arm_limits, float(lim.brake_gain), float(lim.arm_velocity),
                now, step, reach is not None, use_box, eye, qs, rho, params,
                self._j_arm_c, self._xred, self._box5, self._reach, self._j_held,
                self._x_held, self._held_box, coop.start, coop.stop, self._y2, out,
            )  # fmt: skip
        except (ValueError, np.linalg.LinAlgError) as exc:  # non-finite input to eigh
            raise SolverError(f"TPIK2: iCAT: {exc}") from exc
        if status < 0:
            raise SolverError(f"TPIK2: solver returned a non-finite y_dot {rho}")
        if status == 1:
            self.reach_limited += 1
        if cooperative:
            self.last_residual = residual
        return out.copy()

    def _solve(
        self,
        solver: Solver,
        ap: FloatArray,
        v: FloatArray | None,
        reduced: bool,
        prior: FloatArray | None = None,
        reach: tuple[FloatArray, FloatArray] | None = None,
    ) -> tuple[SolveResult, list[TaskLevel]]:
        """Fill the stack at activations ``ap`` and solve it (the full 8 columns, or with
        ``reduced`` the arm columns with x_dot_k - J_k,base v); returns the result and the
        levels solved. An IcatSolver solves the stack rows in one compiled call. ``reach``:
        (arm velocity now, step) [rad/s] of a reduced solve, see :meth:`tpik2`."""
        st = self._stack
        idx = st.fill_indices(self.model, ap)
        if reduced and v is not None:
            # x_dot_k - J_k,base v_measured, for the whole stack at once (rows of levels
            # that are not solved are never read)
            if kernels.JIT_ENABLED:
                kernels.reduced_rates_c(
                    st.J, st.xdot, v, self.arm_prior if prior is None else prior,
                    prior is not None, self._keep_rows, self._xred,
                )  # fmt: skip
            else:
                np.subtract(st.xdot, self._j_base.dot(v), out=self._xred)
                if prior is not None:  # solve for the correction to the prior (see tpik2)
                    self._xred -= self._j_arm.dot(prior)
                    for sl in self._damping_rows:
                        self._xred[sl] = 0.0
            self._bounds(None)
            if reach is not None:
                self._reachable(*reach, as_bounds=type(solver) is not IcatSolver)
            if prior is not None:
                self._lower[ARM_SLICE] -= prior
                self._upper[ARM_SLICE] -= prior
            bounds, views = self._arm_bounds, self._reduced
            J, xdot = self._j_arm, self._xred
            if type(solver) is IcatSolver:
                np.copyto(self._j_arm_c, J)
                J = self._j_arm_c
        else:
            bounds, views = self._bounds(v), st.task_levels
            J, xdot = st.J, st.xdot
        levels = [views[i] for i in idx]
        self._last_idx = idx
        if type(solver) is IcatSolver:
            starts, ends = st.row_ranges(idx)
            return solver.solve_rows(J, xdot, st.A, starts, ends, bounds), levels
        return solver.solve(levels, bounds), levels

    def _reachable(self, now: FloatArray, step: FloatArray, as_bounds: bool) -> None:
        """The velocities [rad/s] the arm joints can reach by the next write, ``now`` +-
        ``step``, inside this solve's velocity bounds (so never outside them); with
        ``as_bounds`` they replace the arm bounds (a QP keeps them itself)."""
        box, reach = self._box_arm, self._reach  # rows: lower, upper
        np.subtract(now, step, out=reach[0])
        np.add(now, step, out=reach[1])
        np.maximum(reach, box[0], out=reach)
        np.minimum(reach, box[1], out=reach)
        if as_bounds:
            box[:] = reach

    def _hold_reachable(
        self, solver: IcatSolver, qdot: FloatArray, prior: FloatArray | None
    ) -> FloatArray:
        """``qdot`` (5,) [rad/s] with every joint inside its reachable velocities: the joint
        furthest outside is held at its reachable bound and the hierarchy solved again over
        the others, until none is outside (see :meth:`tpik2`)."""
        lo, hi = self._reach
        tol = kernels.REACH_TOL
        # plain floats: on 5 elements numpy's comparisons cost ten times more (this runs
        # every arm tick)
        if all(
            a - tol <= v <= b + tol
            for v, a, b in zip(qdot.tolist(), lo.tolist(), hi.tolist(), strict=True)
        ):
            return qdot
        self.reach_limited += 1
        st = self._stack
        starts, ends = st.row_ranges(self._last_idx)
        held_j, held_x = self._j_held, self._x_held
        np.copyto(held_j, self._j_arm_c)
        np.copyto(held_x, self._xred)
        np.copyto(self._held_box, self._box_arm)  # this solve's bounds (shifted by prior)
        base = prior if prior is not None else np.zeros(ARM_DOF)
        held = np.zeros(ARM_DOF, dtype=bool)
        values = np.zeros(ARM_DOF)
        for _ in range(ARM_DOF):
            excess = np.maximum(qdot - hi, lo - qdot)
            excess[held] = -np.inf
            j = int(np.argmax(excess))
            if excess[j] <= tol:
                break
            values[j] = hi[j] if qdot[j] > hi[j] else lo[j]
            held[j] = True
            # the held joint's motion is known: move it to the references, drop its column
            held_x -= self._keep_f * (held_j[:, j] * (values[j] - base[j]))
            held_j[:, j] = 0.0
            self._held_box[0, j], self._held_box[1, j] = -kernels.HELD_FREE, kernels.HELD_FREE
            result = solver.solve_rows(held_j, held_x, st.A, starts, ends, self._held_bounds)
            qdot = _checked(result.ydot, ARM_DOF, "TPIK2") + base
            qdot[held] = values[held]
        out: FloatArray = np.clip(qdot, lo, hi)
        return out

    # --- cooperation -----------------------------------------------------------------------
    def _admissible(
        self, result: SolveResult, j_t: FloatArray, levels: Sequence[TaskLevel]
    ) -> tuple[FloatArray, tuple[FloatArray, FloatArray] | None]:
        """H = K^1/2 (J_t Q)(J_t Q)^# K^1/2 with Q the projector after the levels above the
        tool level and K what an iCAT solver's damping delivers along J_t (module
        docstring); K = I with another solver. Returns H and, where Q = I (no level above
        the tool's was solved: the common case), its eigendecomposition, from which H is
        then formed (one eigendecomposition of J_t J_t^T gives both factors)."""
        tool_at = self._tool_index + 2  # stack index: vehicle, cooperative, hierarchy...
        solved_above = sum(1 for lv in levels if self._level_index[lv.name] < tool_at)
        icat = isinstance(self.solver, IcatSolver)
        cfg = self.solver.config if isinstance(self.solver, IcatSolver) else IcatConfig()
        if solved_above == 0 or not result.projectors:
            g, u = unprojected_admissible_spectrum(
                j_t, self.h_damping, cfg.lambda_, cfg.s_th, achieved=icat
            )
            h: FloatArray = (u * g) @ u.T
            return h, (g, u)
        proj = result.projectors[min(solved_above, len(result.projectors)) - 1]
        h = damped_range_projector(j_t @ proj, self.h_damping)
        if not icat:
            return h, None
        # what the damped solve delivers along J_t (module docstring)
        k = achieved_range_projector(j_t, cfg.lambda_, cfg.s_th, power=0.5)
        out: FloatArray = k @ h @ k
        return out, None


def _checked(ydot: FloatArray, n: int, what: str) -> FloatArray:
    # one dot product tests finiteness; an overflow to inf falls back to the exact test
    if ydot.shape != (n,) or (
        not math.isfinite(float(ydot.dot(ydot))) and not np.all(np.isfinite(ydot))
    ):
        raise SolverError(f"{what}: solver returned a non-finite or mis-shaped y_dot {ydot}")
    return ydot


def _view(name: str, j: FloatArray, xdot: FloatArray, a: FloatArray) -> TaskLevel:
    lv = TaskLevel.__new__(TaskLevel)
    lv.name, lv.J, lv.xdot, lv.A = name, j, xdot, a
    return lv
