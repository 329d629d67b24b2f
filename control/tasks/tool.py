"""Tool (or object) frame pose tracking: a 6-D equality task."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from youbot_hil.control.model.levels import FloatArray
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.base import Task, check_positive, saturate


class ToolPoseTask(Task):
    """Drive the tool frame to a target pose (world frame).

    Rows: [linear (3) [m/s]; angular (3) [rad/s]], LOCAL_WORLD_ALIGNED, matching
    :meth:`YoubotModel.tool_jacobian`. x holds [position error [m]; rotation error [rad]]
    (log3(R* R^T), world axes). Reference = gain * error, saturated separately to
    ``max_linear`` and ``max_angular``; plus an optional feed-forward target twist.

    Args:
        target: desired tool placement in the world.
        gain: [1/s]. max_linear: [m/s]. max_angular: [rad/s].
    """

    def __init__(
        self,
        target: pin.SE3,
        name: str = "tool_pose",
        gain: float = 1.0,
        max_linear: float = 0.2,
        max_angular: float = 0.5,
    ) -> None:
        super().__init__(name, 6, gain, max_linear)
        check_positive(name, max_angular=max_angular)
        self.max_angular = float(max_angular)
        self.target = target.copy()
        self.feedforward = np.zeros(6)
        self.jit = kernels.JIT_ENABLED
        """Use the compiled kernel (``youbot_hil.control.solvers.kernels``); False: the numpy
        reference."""

    def set_target(self, target: pin.SE3, twist: FloatArray | None = None) -> None:
        """New target placement, and optionally its twist [m/s; rad/s] (world axes)."""
        self.target = target.copy()
        self.feedforward[:] = 0.0 if twist is None else twist

    def update(self, model: YoubotModel) -> None:
        tool = model.data.oMf[model.tool_frame_id]
        self.x[:3] = self.target.translation - tool.translation
        self.x[3:] = pin.log3(self.target.rotation @ tool.rotation.T)
        model.tool_jacobian_into(self.J)
        if self.jit:
            kernels.tool_rates_c(
                self.x, self.gain, self.max_rate, self.max_angular, self.feedforward, self.xdot
            )
            return
        np.multiply(self.x, self.gain, out=self.xdot)
        saturate(self.xdot[:3], self.max_rate)
        saturate(self.xdot[3:], self.max_angular)
        self.xdot += self.feedforward

    def errors(self) -> tuple[float, float]:
        """(position error [m], orientation error [rad]) at the last update."""
        return float(np.linalg.norm(self.x[:3])), float(np.linalg.norm(self.x[3:]))
