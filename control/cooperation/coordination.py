"""The cooperative policy of the coordinator: seed eqs. 9-12 for N >= 2 agents, pure math.

Velocities are 6-vectors ``[vx, vy, vz, wx, wy, wz]`` [m/s, rad/s] of the object frame, all in
the same (world) coordinates; H_i are 6x6 projectors on the tool velocities agent i can produce
(TPIK.md, Cooperation). For N agents the constraint matrix stacks consecutive differences
``C = [H_1 - H_2; H_2 - H_3; ...]``, so ``C x = 0`` iff ``H_i x = H_j x`` for every pair.

The feasible-space projector is a continuous function of the agents' H (issue 13): from
the SVD ``C = U S V^T``,

    P = I - V diag(g(s)) V^T,   g(s) = s^2 / (s^2 + p(s)),
    p(s) = lambda (0.5 cos(pi s / s_th) + 0.5) for s < s_th, 0 above,  lambda = s_th^2,

the seed's own singular-value regularisation applied to ``C^# C``. A direction where the
agents' H differ by ``s >= s_th`` (``threshold``) is removed exactly, as in eq. 11; one
where they differ by less is removed by the fraction g(s), which rises smoothly from 0
(numerical noise, H all equal: P = I) to 1 at s_th. So x_tilde changes continuously while
an agent's admissible space shrinks, instead of jumping when a singular value crosses a
cut-off; the price is that, for s below s_th, the agents' H may differ on the velocity
by ``(1 - g(s)) s`` per unit of that component of x_hat, at most 0.335 s_th (at s near
0.48 s_th): with s_th = 0.1, a third of a tenth of it. Eq. 11 exactly is
``threshold`` -> 0.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from youbot_hil.common.errors import CommandError, ConfigError
from youbot_hil.control.solvers.pinv import sv_damping

FloatArray = NDArray[np.float64]

MU_0 = 1e-4
"""The floor of eq. 12's weights [m/s] (the seed asks only mu_0 > 0). It keeps a sum of
weights positive when every agent meets x_dot_d; it is also the deviation below which an
agent's trouble does not yet lean the compromise: with 1e-3 the weight toward the seed's
avoiding agent averaged 0.799 while it avoided, with 1e-4 0.822 (the same runs' grasps
2.92 -> 2.84 mm)."""
PROJECTION_THRESHOLD = 0.1
"""s_th of the projector: C's singular values at or above it are removed exactly [-]."""
SHARE_FLOOR = 1e-4
"""||x_hat|| [m/s and rad/s in one norm] below which ``CooperativeVelocity.projected`` is 0:
the group at rest (start, goal) has x_hat of 1e-15 and a share of it is noise."""
TWIST = 6


@dataclass(frozen=True)
class CooperativeVelocity:
    """One coordinator solution, with what telemetry needs (the seed's Fig. 7b).

    Attributes:
        velocity: x_tilde, the feasible cooperative velocity, (6,) [m/s, rad/s].
        weighted: x_hat, the weighted compromise before projection (eq. 9), (6,).
        weights: mu_i per agent (eq. 12), (N,).
        projector: I - C^# C, (6, 6).
    """

    velocity: FloatArray
    weighted: FloatArray
    weights: FloatArray
    projector: FloatArray

    @property
    def projected(self) -> float:
        """||x_hat - x_tilde|| / ||x_hat||: the share of the compromise that the projection
        removed (0 when every agent can produce all of it, or when x_hat is below
        ``SHARE_FLOOR``: a share of a standstill says nothing)."""
        norm = float(np.linalg.norm(self.weighted))
        if norm < SHARE_FLOOR:
            return 0.0
        return float(np.linalg.norm(self.weighted - self.velocity)) / norm

    @property
    def shares(self) -> FloatArray:
        """mu_i / sum mu: each agent's share of the compromise, summing to 1."""
        out: FloatArray = self.weights / np.sum(self.weights)
        return out


def _twist(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (TWIST,):
        raise CommandError(f"{name}: need shape (6,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CommandError(f"{name}: NaN or inf in {arr.tolist()}")
    return arr


def _projector(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (TWIST, TWIST):
        raise CommandError(f"{name}: need shape (6, 6), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CommandError(f"{name}: NaN or inf")
    return arr


def weights(
    desired: ArrayLike, tool_velocities: Sequence[ArrayLike], mu_0: float = MU_0
) -> FloatArray:
    """mu_i = mu_0 + ||x_dot_d - x_dot_t,i|| (eq. 12), (N,)."""
    if not mu_0 > 0:
        raise ConfigError(f"mu_0 must be > 0, got {mu_0}")
    xd = _twist(desired, "desired velocity")
    xs = np.array([_twist(x, f"tool velocity {i}") for i, x in enumerate(tool_velocities)])
    out: FloatArray = mu_0 + np.linalg.norm(xs - xd, axis=1)
    return out


def weighted_velocity(tool_velocities: Sequence[ArrayLike], mu: ArrayLike) -> FloatArray:
    """x_hat = sum mu_i x_dot_t,i / sum mu_i (eq. 9), (6,)."""
    xs = np.array([_twist(x, f"tool velocity {i}") for i, x in enumerate(tool_velocities)])
    w = np.asarray(mu, dtype=np.float64)
    if w.shape != (len(xs),) or not np.all(w > 0):
        raise CommandError(f"weights must be {len(xs)} positive values, got {w.tolist()}")
    out: FloatArray = w @ xs / np.sum(w)
    return out


def constraint_matrix(admissible: Sequence[ArrayLike]) -> FloatArray:
    """C = [H_1 - H_2; H_2 - H_3; ...] (eq. 10 for N agents), (6 (N-1), 6)."""
    hs = [_projector(h, f"H_{i + 1}") for i, h in enumerate(admissible)]
    if len(hs) < 2:
        raise CommandError(f"cooperation needs at least 2 agents, got {len(hs)}")
    return np.vstack([a - b for a, b in itertools.pairwise(hs)])


def projection_gain(s: FloatArray, threshold: float = PROJECTION_THRESHOLD) -> FloatArray:
    """g(s) = s^2 / (s^2 + p(s)) of singular values ``s`` >= 0 (module docstring): 0 at
    s = 0, rising smoothly (monotone, continuous) to 1 at ``threshold`` and 1 above. p is
    iCAT's damping law (``pinv.sv_damping``) with lambda = threshold^2."""
    if not threshold > 0.0:
        raise ConfigError(f"projection threshold must be > 0, got {threshold}")
    s2 = np.square(np.asarray(s, dtype=np.float64))
    den = s2 + sv_damping(np.sqrt(s2), threshold**2, threshold)  # > 0 (lambda at s = 0)
    out: FloatArray = s2 / den
    return out


def feasible_projector(c: FloatArray, threshold: float = PROJECTION_THRESHOLD) -> FloatArray:
    """I - C^# C with C^# the regularised pseudo-inverse (eq. 11, module docstring): the
    projector on ker(C) for directions with singular value >= ``threshold``, continuous
    in C below it."""
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    g = projection_gain(s, threshold)
    out: FloatArray = np.eye(c.shape[1]) - (vt.T * g) @ vt
    return out


def cooperative_velocity(
    desired: ArrayLike,
    tool_velocities: Sequence[ArrayLike],
    admissible: Sequence[ArrayLike],
    mu_0: float = MU_0,
    threshold: float = PROJECTION_THRESHOLD,
) -> CooperativeVelocity:
    """x_tilde = (I - C^# C) x_hat from the agents' x_dot_t,i and H_i (eqs. 9-12).

    Args:
        desired: x_dot_d, the desired object velocity (6,) [m/s, rad/s].
        tool_velocities: x_dot_t,i per agent, each (6,) [m/s, rad/s].
        admissible: H_i per agent, each (6, 6), same order.
        mu_0: the weights' floor (> 0).
        threshold: s_th of the projector (module docstring).

    Raises:
        CommandError: NaN/inf, wrong shapes, fewer than 2 agents, or mismatched counts.
    """
    if len(tool_velocities) != len(admissible):
        raise CommandError(
            f"{len(tool_velocities)} tool velocities but {len(admissible)} H matrices"
        )
    mu = weights(desired, tool_velocities, mu_0)
    x_hat = weighted_velocity(tool_velocities, mu)
    projector = feasible_projector(constraint_matrix(admissible), threshold)
    return CooperativeVelocity(projector @ x_hat, x_hat, mu, projector)
