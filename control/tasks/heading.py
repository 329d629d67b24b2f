"""Base heading: the mecanum base steps aside instead of turning (inequality, one row).

An omnidirectional base can leave an obstacle's way by translating, but the minimum-norm
solution of a base-footprint avoidance row turns the base too: the row's Jacobian
``n^T [I2, omega x r]`` has a yaw component for every footprint point off the base centre,
so the solution rotates the base about as much as it moves it (up to 1.6 rad over a seed
run, with arm joint 1 turning back to keep the tool). This task bounds how far the base
heading may depart from the carried object's heading:

    x = wrap(psi_base - psi_base0 - (psi_object - psi_object0)),   |x| <= max_dev

where ``psi_base0``, ``psi_object0`` are captured at the first update after :meth:`reset`
(the grasp), ``psi_object - psi_object0`` is the object frame's rotation about the world
vertical since then (so a group that turns the object turns the bases with it), and the
object rotation is treated as a moving reference (J = the base yaw column only). Each side
is active (a -> 1) as |x| enters the band of width ``band`` next to ``max_dev``; its
reference drives x back to the band's inner edge. Below the obstacle level and above the
tool, the task leaves the avoidance every translation it needs and takes only the yaw: once
the heading has used its free range, the footprint rows are met by stepping sideways.
"""

from __future__ import annotations

import math

import numpy as np

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.activation import bell
from youbot_hil.control.model.levels import ARM_DOF
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.tasks.base import Task, check_positive

YAW_COLUMN = ARM_DOF + 2  # y_dot = [arm (5); vx, vy, wz]


def wrap(angle: float) -> float:
    """``angle`` [rad] wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def vertical_rotation(r: np.ndarray, r0: np.ndarray) -> float:
    """The rotation [rad] about the world vertical that takes ``r0`` to ``r`` (both 3x3
    world rotations): the yaw of ``r r0^T`` read from its horizontal 2x2 block, which
    stays defined for any orientation of the frame's own axes."""
    m = r @ r0.T
    return math.atan2(float(m[1, 0] - m[0, 1]), float(m[0, 0] + m[1, 1]))


class BaseHeadingTask(Task):
    """|base heading change relative to the object's| <= ``max_dev`` (see module docstring).

    Args:
        max_dev: the largest heading change kept [rad] (default 20 degrees).
        band: activation band inside ``max_dev`` [rad] (default 10 degrees).
        gain: [1/s]. max_rate: [rad/s].
    """

    def __init__(
        self,
        name: str = "base_heading",
        max_dev: float = math.radians(20.0),
        band: float = math.radians(10.0),
        gain: float = 1.0,
        max_rate: float = 0.3,
    ) -> None:
        super().__init__(name, 1, gain, max_rate)
        check_positive(name, max_dev=max_dev, band=band)
        if band >= max_dev:
            raise ConfigError(f"task {name!r}: band {band} must be below max_dev {max_dev}")
        self.max_dev, self.band = float(max_dev), float(band)
        self.J[0, YAW_COLUMN] = 1.0
        self.a_int[:] = 0.0
        self._yaw0: float | None = None
        self._rot0 = np.eye(3)

    def reset(self) -> None:
        """Capture the reference headings again at the next update (a new grasp)."""
        self._yaw0 = None

    @property
    def deviation(self) -> float:
        """The last heading change relative to the object's [rad] (0 before capture)."""
        return float(self.x[0])

    def update(self, model: YoubotModel) -> None:
        yaw = float(model.q_view[YAW_COLUMN])
        rot = model.tool_rotation()
        if self._yaw0 is None:
            self._yaw0 = yaw
            self._rot0[:] = rot
        dev = wrap(yaw - self._yaw0 - vertical_rotation(rot, self._rot0))
        self.x[0] = dev
        inner = self.max_dev - self.band
        excess = abs(dev) - inner
        if excess <= 0.0:
            self.a_int[0] = 0.0
            self.xdot[0] = 0.0
            return
        self.a_int[0] = bell(excess / self.band)
        rate = -math.copysign(self.gain * excess, dev)
        self.xdot[0] = max(-self.max_rate, min(self.max_rate, rate))
