"""Ground-truth metrics of a demo run, from the SIMULATED robots (never from the agents).

* clearance: the smallest distance [m] of any arm joint frame, any point of a link segment
  (J1-J2 ... J5-tool) or any point of the base footprint rectangle to the surface of a
  hemisphere obstacle (``||p - c|| - r``), per robot;
* grasp: the largest change of the tool frames' relative pose (position [m] and rotation
  angle [rad]) from its value at the start, over every robot relative to the first;
* limits: the largest |joint velocity| / limit and the smallest margin to a position limit
  [rad] of the true arm joints;
* standstill: when every motor of a robot last fell below a speed threshold after a stop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from youbot_hil.control.model.youbot import BASE_BOTTOM_Z, BASE_LENGTH, BASE_WIDTH, YoubotModel
from youbot_hil.control.tasks import closest_on_segment
from youbot_hil.driver.specs import ARM_JOINTS
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot

FloatArray = NDArray[np.float64]
STILL = 1e-3  # [rad/s]: a motor slower than this is at rest


def true_configuration(sim: SimulatedYoubot) -> FloatArray:
    """q = [arm (5) true angles; base x, y, yaw true pose] of a simulated youBot."""
    pose = sim.base_pose()
    return np.array([*sim.joint_angles(), pose.x, pose.y, pose.yaw])


def footprint_closest(q: FloatArray, c: FloatArray) -> FloatArray:
    """The point of the base footprint rectangle (at the box bottom) closest to ``c``."""
    x, y, yaw = q[5], q[6], q[7]
    cs, sn = math.cos(yaw), math.sin(yaw)
    dx, dy = c[0] - x, c[1] - y
    lx = min(max(cs * dx + sn * dy, -BASE_LENGTH / 2), BASE_LENGTH / 2)
    ly = min(max(-sn * dx + cs * dy, -BASE_WIDTH / 2), BASE_WIDTH / 2)
    return np.array([x + cs * lx - sn * ly, y + sn * lx + cs * ly, BASE_BOTTOM_Z])


def clearance(
    model: YoubotModel, q: FloatArray, obstacles: Sequence[tuple[FloatArray, float]]
) -> float:
    """Smallest surface distance [m] of the robot at ``q`` to any obstacle (inf: none)."""
    model.update(q)
    chain = model.chain_points()
    best = math.inf
    for c, r in obstacles:
        pts = [chain[i] for i in range(5)]
        pts += [closest_on_segment(chain[i], chain[i + 1], c) for i in range(5)]
        pts.append(footprint_closest(q, c))
        d = min(float(np.linalg.norm(p - c)) for p in pts) - r
        best = min(best, d)
    return best


def relative_error(rel0: pin.SE3, rel: pin.SE3) -> tuple[float, float]:
    """(position [m], angle [rad]) of ``rel0^-1 rel``."""
    delta = rel0.inverse() * rel
    return float(np.linalg.norm(delta.translation)), float(np.linalg.norm(pin.log3(delta.rotation)))


@dataclass
class TruthMetrics:
    """Accumulates the ground-truth figures of a run over its robots (names in order).

    Args:
        names: robot names; models: one model per robot with its tool frame at the object.
        obstacles: (centre (3,), radius) pairs [m].
    """

    names: Sequence[str]
    models: Sequence[YoubotModel]
    obstacles: Sequence[tuple[FloatArray, float]]
    min_clearance: dict[str, float] = field(default_factory=dict)
    max_grasp_m: float = 0.0
    max_grasp_rad: float = 0.0
    max_velocity_ratio: float = 0.0
    min_limit_margin: float = math.inf
    object_position: FloatArray = field(default_factory=lambda: np.zeros(3))
    object_quaternion: FloatArray = field(default_factory=lambda: np.array([0.0, 0, 0, 1]))
    standstill_s: dict[str, float | None] = field(default_factory=dict)
    _rel0: list[pin.SE3] = field(default_factory=list)

    def sample(self, sims: Sequence[SimulatedYoubot]) -> None:
        """Take one sample of every robot (call at the base rate)."""
        tools = []
        for name, model, sim in zip(self.names, self.models, sims, strict=True):
            q = true_configuration(sim)
            c = clearance(model, q, self.obstacles)  # also updates the model at q
            self.min_clearance[name] = min(self.min_clearance.get(name, math.inf), c)
            tools.append(model.tool_placement())
            self._limits(sim)
        rels = [tools[0].inverse() * t for t in tools[1:]]
        if not self._rel0:
            self._rel0 = rels
        for rel0, rel in zip(self._rel0, rels, strict=True):
            dp, dr = relative_error(rel0, rel)
            self.max_grasp_m = max(self.max_grasp_m, dp)
            self.max_grasp_rad = max(self.max_grasp_rad, dr)
        xyzq = [pin.SE3ToXYZQUAT(t) for t in tools]
        self.object_position = np.mean([x[:3] for x in xyzq], axis=0)
        self.object_quaternion = np.asarray(xyzq[0][3:])

    def _limits(self, sim: SimulatedYoubot) -> None:
        for spec, angle, vel in zip(
            ARM_JOINTS, sim.joint_angles(), sim.joint_velocities(), strict=True
        ):
            self.max_velocity_ratio = max(self.max_velocity_ratio, abs(vel) / spec.max_velocity)
            if spec.lower is not None and spec.upper is not None:
                margin = min(angle - spec.lower, spec.upper - angle)
                self.min_limit_margin = min(self.min_limit_margin, margin)

    def watch_standstill(self, now: float, name: str, sim: SimulatedYoubot) -> None:
        """After a stop: note the first time every motor of ``name`` is at rest."""
        if self.standstill_s.get(name) is not None:
            return
        speeds = (*sim.joint_velocities(), *sim.wheel_velocities())
        if all(abs(v) < STILL for v in speeds):
            self.standstill_s[name] = now
