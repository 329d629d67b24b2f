"""The task library of the youBot TPIK (TPIK.md). Every task fills J (dim, 8) in y_dot
columns, a saturated reference rate and its internal activation at each update."""

from control.tasks.base import Task, saturate
from control.tasks.limits import ArmShapeTask, JointLimitsTask
from control.tasks.manipulability import ManipulabilityTask
from control.tasks.obstacle import (
    BaseObstacleTask,
    Hemisphere,
    JointObstacleTask,
    LinkObstacleTask,
    closest_on_segment,
)
from control.tasks.tool import ToolPoseTask
from control.tasks.velocity import (
    BaseVelocityLimitTask,
    CooperativeVelocityTask,
    DampingTask,
    VehicleVelocityTask,
)

__all__ = [
    "ArmShapeTask",
    "BaseObstacleTask",
    "BaseVelocityLimitTask",
    "CooperativeVelocityTask",
    "DampingTask",
    "Hemisphere",
    "JointLimitsTask",
    "JointObstacleTask",
    "LinkObstacleTask",
    "ManipulabilityTask",
    "Task",
    "ToolPoseTask",
    "VehicleVelocityTask",
    "closest_on_segment",
    "saturate",
]
