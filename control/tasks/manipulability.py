"""Manipulability (singularity avoidance): inequality mu > mu_min."""

from __future__ import annotations

from youbot_hil.control.model.activation import bell
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.tasks.base import Task, check_positive


class ManipulabilityTask(Task):
    """Keep the arm manipulability mu = sqrt(det(Jp Jp^T)) [m^3] above ``mu_min``.

    Active as mu falls from mu_min + band to mu_min; reference gain * (mu_min + band - mu),
    Jacobian d mu / d y_dot (computed only while active, so the task costs nothing when
    the arm is well conditioned). Defaults: over random arm configurations the median mu is
    about 0.01 m^3; the candle pose gives 0.

    Args:
        mu_min [m^3], band [m^3], gain [1/s], max_rate [m^3/s].
    """

    def __init__(
        self,
        name: str = "manipulability",
        mu_min: float = 0.001,
        band: float = 0.002,
        gain: float = 1.0,
        max_rate: float = 0.01,
    ) -> None:
        super().__init__(name, 1, gain, max_rate)
        check_positive(name, mu_min=mu_min, band=band)
        self.mu_min = float(mu_min)
        self.band = float(band)

    def update(self, model: YoubotModel) -> None:
        mu = model.manipulability()
        self.x[0] = mu
        a = bell((self.mu_min + self.band - mu) / self.band)  # decreasing on the band
        self.a_int[0] = a
        if a > 0.0:
            _, grad = model.manipulability_gradient()
            self.J[0] = grad
        else:
            self.J[0] = 0.0
        ref = self.gain * (self.mu_min + self.band - mu)
        self.xdot[0] = min(max(ref, -self.max_rate), self.max_rate)
