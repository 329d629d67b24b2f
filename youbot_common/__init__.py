"""Shared base of every layer: the one exception tree and the clocks.

This tiny package sits below ``youbot_hil.driver``, ``mocap``, ``control`` and
``youbot_hil.sim_backend`` so that all of them can raise from one exception tree and run
on one clock abstraction without importing each other (ARCHITECTURE.md keeps
``youbot_hil.driver`` and ``mocap`` independent of the rest).
"""

from youbot_hil.common.clock import Clock, VirtualClock, WallClock
from youbot_hil.common.errors import YoubotHilError

__all__ = ["Clock", "VirtualClock", "WallClock", "YoubotHilError"]
