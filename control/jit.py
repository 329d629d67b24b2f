"""Public switch and warm-up of the compiled control kernels
(:mod:`youbot_hil.control.solvers.kernels`).

Call :func:`warmup` once at start-up, before enabling motors: the first use of each compiled
kernel otherwise compiles it (about 25 s on a desktop core, several times that on the Atom) or
loads it from numba's disk cache (about 0.5 s) inside a control tick. With numba missing or
``YOUBOT_HIL_NO_JIT=1`` in the environment the controller runs its pure-numpy reference code
(same results, about 3x slower) and :func:`warmup` returns at once.

This module sits above the tasks and the solvers: the kernels import no task, and the task
kernels are warmed up here through the real task objects, so every signature compiled is the
one a control tick uses.
"""

from __future__ import annotations

import os
import sys
import time
from typing import TextIO

import numpy as np

from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.solvers import kernels
from youbot_hil.control.tasks.carried import ObjectAvoidanceTask, ObjectBox, ObjectCapsule
from youbot_hil.control.tasks.limits import ArmShapeTask, JointLimitsTask
from youbot_hil.control.tasks.obstacle import Hemisphere, ObstacleTask
from youbot_hil.control.tasks.tool import ToolPoseTask
from youbot_hil.control.tasks.velocity import BaseVelocityLimitTask

__all__ = ["cache_description", "enabled", "warmup"]

EXPECTED_COMPILE = "about 25 s on a desktop core, 1 to 2 min on the youBot's Atom D510"
"""What a cold start costs (docs/onboard-install.md); a warm cache loads in about 0.5 s."""


def enabled() -> bool:
    """True when the compiled kernels are in use."""
    return kernels.JIT_ENABLED


def cache_description() -> str:
    """Where the compiled kernels are cached, in words (one line)."""
    if not kernels.JIT_ENABLED:
        why = "YOUBOT_HIL_NO_JIT=1" if kernels._numba is not None else "numba missing"
        return f"compiled kernels off ({why}): the numpy reference code runs"
    if kernels.CACHE_PROBLEM is not None:
        return f"compiled kernels NOT cached on disk: {kernels.CACHE_PROBLEM}"
    paths = kernels.cache_paths()
    where = os.path.dirname(paths[0]) if paths else "(unknown)"
    state = "warm" if kernels.cache_is_warm() else "cold"
    env = os.environ.get("NUMBA_CACHE_DIR")
    source = f"NUMBA_CACHE_DIR={env}" if env else "next to the installed package"
    return f"compiled kernel cache {state}: {where} ({source})"


def warmup(announce: TextIO | None = sys.stderr, complete: bool = False) -> dict[str, float]:
    """Compile (or load from the disk cache) every kernel signature the controller uses;
    ``complete``: also those only the solvers' other entry points use (``IcatSolver.solve``
    on a list of levels, strided arrays): install time, ``youbot-hil warmup``.

    When the cache is cold (or there is no writable cache) the compile is announced first,
    one line on ``announce`` (stderr by default; None: silent) with the expected time, so no
    command pays it silently.

    Returns the wall time [s] per kernel group (``{"icat": ..., "tasks": ...}``); all zero
    when JIT is disabled.
    """
    times: dict[str, float] = {"icat": 0.0, "tasks": 0.0}
    if not kernels.JIT_ENABLED:
        return times
    if announce is not None and not kernels.cache_is_warm():
        cached = "" if kernels.CACHE_PROBLEM is None else " (not cached: every start pays it)"
        print(
            f"youbot-hil: compiling the control kernels (numba), {EXPECTED_COMPILE}{cached}; "
            f"`youbot-hil warmup` builds the cache at install time [{cache_description()}]",
            file=announce,
            flush=True,
        )
    t0 = time.perf_counter()
    kernels.warm_icat(complete)
    t1 = time.perf_counter()
    _warm_tasks()
    times["icat"] = t1 - t0
    times["tasks"] = time.perf_counter() - t1
    return times


def _warm_tasks() -> None:
    """Run every task kernel once through the task objects a controller builds."""
    model = YoubotModel()
    tip = model.chain_points()[-1]
    task = ObstacleTask([Hemisphere((float(tip[0]), float(tip[1]), 0.0), 0.1)])
    task.update(model)
    limits = JointLimitsTask(model.arm_lower, model.arm_upper)
    q = model.neutral()
    q[0] = model.arm_lower_view[0] + 0.1  # inside a band
    model.update(q)
    limits.update(model)
    base = BaseVelocityLimitTask()
    base.observe(np.array([0.45, -0.1, 0.0]))
    base.update(model)
    shape = ArmShapeTask(model.q_view[:5].copy())
    shape.update(model)
    tool = ToolPoseTask(model.tool_placement())
    tool.update(model)
    tip_hemisphere = [Hemisphere((float(tip[0]), float(tip[1]), 0.0), 0.3)]
    for body in (ObjectBox((0.1, 0.1, 0.1)), ObjectCapsule((0, -0.4, 0), (0, 0.4, 0), 0.03)):
        ObjectAvoidanceTask(body, tip_hemisphere, delta=1.0).update(model)
    rows = np.zeros(3, dtype=np.int64)
    J, v = np.zeros((3, 8)), np.zeros(3)
    kernels.stack_activations_c(v, np.ones(1), rows, v.copy(), np.zeros(1), J, v)
    kernels.all_far_c(task.centers, model.q_view, 5, task._far2)
    keep = np.ones(3, dtype=np.int64)
    kernels.reduced_rates_c(J, v, np.zeros(3), np.zeros(5), True, keep, np.zeros(3))
    kernels.arm_bounds_c(model.q_view, np.zeros((2, 5)), 10.0, 1.5, np.zeros((2, 8)))
