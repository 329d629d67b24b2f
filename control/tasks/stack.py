"""The default task stack of one youBot and its actions (idle, reach).

Priority (highest first), after the seed: physical constraints (joint limits, base
velocity limits), obstacle avoidance (joint frames, link segments, base footprint), arm
manipulability, tool pose, arm preferred shape, damping. ``reach`` has them all; ``idle``
drops the tool pose (the robot holds still, keeping its safety tasks).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from youbot_hil.control.model.youbot import READY_POSE, YoubotModel
from youbot_hil.control.tasks.actions import Action, ActionManager, Level
from youbot_hil.control.tasks.carried import ObjectAvoidanceTask, ObjectShape
from youbot_hil.control.tasks.heading import BaseHeadingTask
from youbot_hil.control.tasks.limits import ArmShapeTask, JointLimitsTask
from youbot_hil.control.tasks.manipulability import ManipulabilityTask
from youbot_hil.control.tasks.obstacle import Hemisphere, ObstacleTask
from youbot_hil.control.tasks.tool import ToolPoseTask
from youbot_hil.control.tasks.velocity import BaseVelocityLimitTask, DampingTask

SHAPE_GAIN = 0.1
"""Gain [1/s] of the arm preferred-shape task in the default stack (time constant 10 s).

The shape task sits below the tool (or cooperative) task, so it acts through the tool's
null space: every return of the arm toward its shape is a motion of the base as well (the
base moves so that the tool stays). At 0.5/s the arm's return after an avoidance turned the
avoiding base's yaw rate from -0.05 to +0.12 rad/s within 0.2 s (obstacle-ahead, t = 16.9 s),
and the grasp felt the base's lag: gripper displacement 5.0 mm there, 10.2 mm with four
robots; at 0.1/s 3.9 mm and 6.3 mm, the seed 2.8 mm either way (docs/object-avoidance.md).
The arm still holds its shape against the slow drift of the minimum-norm split (about
0.016 rad at the seed's 0.15 m/s)."""


@dataclass
class DefaultStack:
    """The tasks and levels of the default hierarchy (kept for tuning and telemetry)."""

    joint_limits: JointLimitsTask
    base_limits: BaseVelocityLimitTask
    obstacles: ObstacleTask | None
    object_obstacles: ObjectAvoidanceTask | None
    heading: BaseHeadingTask
    manipulability: ManipulabilityTask
    tool: ToolPoseTask
    shape: ArmShapeTask
    damping: DampingTask
    levels: dict[str, Level]
    manager: ActionManager


def default_stack(
    model: YoubotModel,
    target: pin.SE3 | None = None,
    obstacles: Sequence[Hemisphere] = (),
    initial: str = "reach",
    transition_time: float = 1.0,
    carried: ObjectShape | None = None,
) -> DefaultStack:
    """Build the default tasks, levels and the ``idle`` / ``reach`` actions.

    Args:
        model: the robot model (limits).
        target: tool target (world); default the tool placement at the model's current q.
        obstacles: hemispheres; without any the obstacle level is left out.
        initial: the action active at start. transition_time: [s].
        carried: the carried object's shape in the tool (object) frame: its avoidance rows
            join the obstacle level (tasks/carried.py); None: no object rows.
    """
    joint_limits = JointLimitsTask(model.arm_lower, model.arm_upper)
    base_limits = BaseVelocityLimitTask()
    obs = ObstacleTask(obstacles) if obstacles else None
    obj = ObjectAvoidanceTask(carried, obstacles) if obstacles and carried is not None else None
    heading = BaseHeadingTask()
    manip = ManipulabilityTask()
    tool = ToolPoseTask(target if target is not None else model.tool_placement())
    shape = ArmShapeTask(np.array(READY_POSE), gain=SHAPE_GAIN)
    damping = DampingTask()
    levels = {"physical": Level("physical", [joint_limits, base_limits])}
    if obs is not None:
        levels["obstacles"] = Level("obstacles", [obs] if obj is None else [obs, obj])
    levels["heading"] = Level("heading", [heading])
    levels["manipulability"] = Level("manipulability", [manip])
    levels["tool"] = Level("tool", [tool])
    levels["shape"] = Level("shape", [shape])
    levels["damping"] = Level("damping", [damping])
    reach = Action("reach", tuple(levels.values()))
    idle = Action("idle", tuple(lv for k, lv in levels.items() if k != "tool"))
    manager = ActionManager([reach, idle], initial, transition_time)
    return DefaultStack(
        joint_limits, base_limits, obs, obj, heading, manip, tool, shape, damping, levels, manager
    )
