"""Ground-truth metrics of a demo run, from the SIMULATED robots (never from the agents).

* clearance: the smallest distance [m] to the surface of a hemisphere obstacle
  (``||p - c|| - r``) per robot and body kind: ``joints`` (the arm joint frames), ``links``
  (any point of a link segment J1-J2 ... J5-tool), ``base`` (any point of the base footprint
  rectangle); and of the carried object (its shape from the scenario, placed at the object
  frame given by the robots' true tool frames);
* grasp: the largest change of the GRIPPER frames' relative pose (position [m] and rotation
  angle [rad]) from their relative pose at grasp (the start), over every pair of robots: the
  physical displacement that loads the object. The same figure for the object-frame tool
  frames (what each agent controls) is kept as ``max_object_frame_m`` / ``_rad``;
* heading: the largest change of each base's heading (yaw) from its start [rad];
* limits: the largest |joint velocity| / limit and the smallest margin to a position limit
  [rad] of the true arm joints;
* standstill: when every motor of a robot last fell below a speed threshold after a stop.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from youbot_hil.control.model.youbot import BASE_BOTTOM_Z, BASE_LENGTH, BASE_WIDTH, YoubotModel
from youbot_hil.control.tasks import closest_on_segment
from youbot_hil.control.tasks.carried import ObjectShape, object_clearance
from youbot_hil.driver.specs import ARM_JOINTS
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot

FloatArray = NDArray[np.float64]
STILL = 1e-3  # [rad/s]: a motor slower than this is at rest
GRIPPER_FRAME = "tool_link"  # the grasp point between the finger pads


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


BODY_KINDS = ("joints", "links", "base")


def clearances(
    model: YoubotModel, q: FloatArray, obstacles: Sequence[tuple[FloatArray, float]]
) -> dict[str, float]:
    """Smallest surface distance [m] of the robot at ``q`` to any obstacle per body kind
    (``BODY_KINDS``; inf: no obstacle). Updates ``model`` at ``q``."""
    model.update(q)
    chain = model.chain_points()
    best = dict.fromkeys(BODY_KINDS, math.inf)
    for c, r in obstacles:
        joints = min(float(np.linalg.norm(chain[i] - c)) for i in range(5))
        links = min(
            float(np.linalg.norm(closest_on_segment(chain[i], chain[i + 1], c) - c))
            for i in range(5)
        )
        base = float(np.linalg.norm(footprint_closest(q, c) - c))
        for kind, d in zip(BODY_KINDS, (joints, links, base), strict=True):
            best[kind] = min(best[kind], d - r)
    return best


def clearance(
    model: YoubotModel, q: FloatArray, obstacles: Sequence[tuple[FloatArray, float]]
) -> float:
    """Smallest surface distance [m] of the robot at ``q`` to any obstacle (inf: none)."""
    return min(clearances(model, q, obstacles).values())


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
        object_shape: the carried object's shape in the object frame (None: not measured).
    """

    names: Sequence[str]
    models: Sequence[YoubotModel]
    obstacles: Sequence[tuple[FloatArray, float]]
    object_shape: ObjectShape | None = None
    min_clearance: dict[str, float] = field(default_factory=dict)
    min_body_clearance: dict[str, dict[str, float]] = field(default_factory=dict)
    min_object_clearance: float = math.inf
    max_grasp_m: float = 0.0
    max_grasp_rad: float = 0.0
    grasp_pairs: dict[str, tuple[float, float]] = field(default_factory=dict)
    max_object_frame_m: float = 0.0
    max_object_frame_rad: float = 0.0
    max_velocity_ratio: float = 0.0
    min_limit_margin: float = math.inf
    object_position: FloatArray = field(default_factory=lambda: np.zeros(3))
    object_quaternion: FloatArray = field(default_factory=lambda: np.array([0.0, 0, 0, 1]))
    standstill_s: dict[str, float | None] = field(default_factory=dict)
    max_heading_change: dict[str, float] = field(default_factory=dict)
    _yaw0: dict[str, float] = field(default_factory=dict)
    _rel0: list[pin.SE3] = field(default_factory=list)
    _grip0: dict[str, pin.SE3] = field(default_factory=dict)

    def sample(self, sims: Sequence[SimulatedYoubot]) -> None:
        """Take one sample of every robot (call at the base rate)."""
        tools, grippers = [], []
        for name, model, sim in zip(self.names, self.models, sims, strict=True):
            q = true_configuration(sim)
            kinds = clearances(model, q, self.obstacles)  # also updates the model at q
            mine = self.min_body_clearance.setdefault(name, dict.fromkeys(BODY_KINDS, math.inf))
            for kind, d in kinds.items():
                mine[kind] = min(mine[kind], d)
            self.min_clearance[name] = min(mine.values())
            self.add_heading(name, float(q[7]))
            tools.append(model.tool_placement())
            grippers.append(model.frame_placement(GRIPPER_FRAME))
            self._limits(sim)
        self.add_grippers(grippers, self.names)
        rels = [tools[0].inverse() * t for t in tools[1:]]
        if not self._rel0:
            self._rel0 = rels
        for rel0, rel in zip(self._rel0, rels, strict=True):
            dp, dr = relative_error(rel0, rel)
            self.max_object_frame_m = max(self.max_object_frame_m, dp)
            self.max_object_frame_rad = max(self.max_object_frame_rad, dr)
        xyzq = [pin.SE3ToXYZQUAT(t) for t in tools]
        self.object_position = np.mean([x[:3] for x in xyzq], axis=0)
        self.object_quaternion = np.asarray(xyzq[0][3:])
        if self.object_shape is not None and self.obstacles:
            placement = pin.XYZQUATToSE3(
                np.concatenate([self.object_position, self.object_quaternion])
            )
            d = object_clearance(self.object_shape, placement, self.obstacles)
            self.min_object_clearance = min(self.min_object_clearance, d)

    def add_grippers(self, grippers: Sequence[pin.SE3], names: Sequence[str]) -> None:
        """One sample of the gripper frames of the robots ``names`` (world placements):
        the relative pose change of every pair since that pair's first sample."""
        for i, j in itertools.combinations(range(len(grippers)), 2):
            rel = grippers[i].inverse() * grippers[j]
            key = f"{names[i]}-{names[j]}"
            rel0 = self._grip0.setdefault(key, rel)
            dp, dr = relative_error(rel0, rel)
            old = self.grasp_pairs.get(key, (0.0, 0.0))
            self.grasp_pairs[key] = (max(old[0], dp), max(old[1], dr))
            self.max_grasp_m = max(self.max_grasp_m, dp)
            self.max_grasp_rad = max(self.max_grasp_rad, dr)

    def add_heading(self, name: str, yaw: float) -> None:
        """One sample of robot ``name``'s base yaw [rad] (the first one is its start)."""
        yaw0 = self._yaw0.setdefault(name, yaw)
        change = abs(math.remainder(yaw - yaw0, 2.0 * math.pi))
        self.max_heading_change[name] = max(self.max_heading_change.get(name, 0.0), change)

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
