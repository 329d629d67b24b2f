"""The task library of the youBot TPIK (TPIK.md). Every task fills J (dim, 8) in y_dot
columns, a saturated reference rate and its internal activation at each update."""

from youbot_hil.control.tasks.base import Task, saturate
from youbot_hil.control.tasks.limits import ArmShapeTask, JointLimitsTask
from youbot_hil.control.tasks.manipulability import ManipulabilityTask
from youbot_hil.control.tasks.obstacle import Hemisphere, ObstacleTask, closest_on_segment
from youbot_hil.control.tasks.tool import ToolPoseTask
from youbot_hil.control.tasks.velocity import (
    BaseVelocityLimitTask,
    CooperativeVelocityTask,
    DampingTask,
    VehicleVelocityTask,
)

__all__ = [
    "ArmShapeTask",
    "BaseVelocityLimitTask",
    "CooperativeVelocityTask",
    "DampingTask",
    "Hemisphere",
    "JointLimitsTask",
    "ManipulabilityTask",
    "ObstacleTask",
    "Task",
    "ToolPoseTask",
    "VehicleVelocityTask",
    "closest_on_segment",
    "saturate",
]
