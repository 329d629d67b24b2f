"""Results of ``youbot-hil demo --processes`` from what the processes wrote.

Each agent process wrote time-stamped ground truth of its own simulated robot (one JSON line
per base tick) and a summary at exit; the coordinator wrote its summary with one row per
tick. The robots' base ticks are not aligned across processes, so figures that need every
robot at one instant (grasp error, object position) interpolate each robot's truth linearly
to the first robot's sample times (within the time all of them were sampled). The weight
toward the avoiding agent pairs each coordinator tick with that agent's nearest sample.
Times in the results are seconds since the run's t0 (every agent running).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.tasks.carried import ObjectShape, object_clearance
from youbot_hil.driver.specs import ARM_JOINTS
from youbot_hil.tools.demo.metrics import (
    BODY_KINDS,
    GRIPPER_FRAME,
    STILL,
    TruthMetrics,
    clearances,
    relative_error,
)

FloatArray = NDArray[np.float64]
PAIR_TOLERANCE_S = 0.025  # a coordinator tick and an agent sample this close are paired [s]


@dataclass
class Samples:
    """One robot's ground truth: t (N,), q (N, 8), qd (N, 5), wd (N, 4), act (N,), state."""

    t: FloatArray
    q: FloatArray
    qd: FloatArray
    wd: FloatArray
    act: FloatArray
    state: list[str]

    def __len__(self) -> int:
        return len(self.t)


def load_samples(path: Path) -> Samples:
    """Read a samples file (a torn last line, from a killed process, is skipped)."""
    rows = []
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    for line in text.splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    if not rows:
        empty = np.zeros((0,))
        return Samples(empty, np.zeros((0, 8)), np.zeros((0, 5)), np.zeros((0, 4)), empty, [])
    return Samples(
        np.array([r["t"] for r in rows], dtype=float),
        np.array([r["q"] for r in rows], dtype=float),
        np.array([r["qd"] for r in rows], dtype=float),
        np.array([r["wd"] for r in rows], dtype=float),
        np.array([r["act"] for r in rows], dtype=float),
        [str(r["state"]) for r in rows],
    )


def _interp(s: Samples, t: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(t, s.t, s.q[:, j]) for j in range(s.q.shape[1])])


def truth_metrics(
    names: Sequence[str],
    models: Sequence[YoubotModel],
    obstacles: Sequence[tuple[FloatArray, float]],
    samples: Mapping[str, Samples],
    stop_times: Mapping[str, float | None],
    object_shape: ObjectShape | None = None,
) -> TruthMetrics:
    """Clearance per body kind (and of the carried object), limits, grasp error at the
    grippers and at the object frame, final object position and standstill from samples:
    the same figures as a lockstep run's :class:`TruthMetrics`."""
    m = TruthMetrics(names, models, obstacles, object_shape)
    for name, model in zip(names, models, strict=True):
        s = samples[name]
        mine = m.min_body_clearance.setdefault(name, dict.fromkeys(BODY_KINDS, math.inf))
        for q in s.q:
            for kind, d in clearances(model, q, obstacles).items():
                mine[kind] = min(mine[kind], d)
            m.add_heading(name, float(q[7]))
        if len(s):
            m.min_clearance[name] = min(mine.values())
        _limits(m, s)
        m.standstill_s[name] = _standstill(s, stop_times.get(name))
    _grasp(m, names, models, samples)
    return m


def _limits(m: TruthMetrics, s: Samples) -> None:
    for j, spec in enumerate(ARM_JOINTS):
        if len(s):
            m.max_velocity_ratio = max(
                m.max_velocity_ratio, float(np.max(np.abs(s.qd[:, j]))) / spec.max_velocity
            )
        if spec.lower is not None and spec.upper is not None and len(s):
            margin = np.minimum(s.q[:, j] - spec.lower, spec.upper - s.q[:, j])
            m.min_limit_margin = min(m.min_limit_margin, float(np.min(margin)))


def _standstill(s: Samples, stop: float | None) -> float | None:
    if stop is None:
        return None
    for k in range(len(s)):
        speeds = np.concatenate([s.qd[k], s.wd[k]])
        if s.t[k] >= stop and bool(np.all(np.abs(speeds) < STILL)):
            return float(s.t[k])
    return None


def _grasp(
    m: TruthMetrics,
    names: Sequence[str],
    models: Sequence[YoubotModel],
    samples: Mapping[str, Samples],
) -> None:
    present = [(n, md) for n, md in zip(names, models, strict=True) if len(samples[n]) > 1]
    if not present:
        return
    lo = max(float(samples[n].t[0]) for n, _ in present)
    hi = min(float(samples[n].t[-1]) for n, _ in present)
    ref = samples[present[0][0]].t
    times = ref[(ref >= lo) & (ref <= hi)]
    if len(times) == 0:
        return
    qs = [_interp(samples[n], times) for n, _ in present]
    rel0: list[pin.SE3] = []
    tools: list[pin.SE3] = []
    for k in range(len(times)):
        tools, grippers = [], []
        for (_, model), q in zip(present, qs, strict=True):
            model.update(q[k])
            tools.append(model.tool_placement().copy())
            grippers.append(model.frame_placement(GRIPPER_FRAME).copy())
        m.add_grippers(grippers, [n for n, _ in present])
        rels = [tools[0].inverse() * t for t in tools[1:]]
        if not rel0:
            rel0 = rels
        for r0, r in zip(rel0, rels, strict=True):
            dp, dr = relative_error(r0, r)
            m.max_object_frame_m = max(m.max_object_frame_m, dp)
            m.max_object_frame_rad = max(m.max_object_frame_rad, dr)
        if m.object_shape is not None and m.obstacles:
            mean = pin.SE3(tools[0].rotation, np.mean([t.translation for t in tools], axis=0))
            d = object_clearance(m.object_shape, mean, m.obstacles)
            m.min_object_clearance = min(m.min_object_clearance, d)
    m.object_position = np.mean([t.translation for t in tools], axis=0)


def weights_while_avoiding(
    ticks: Sequence[Mapping[str, Any]], avoiding: Samples, agent_id: int
) -> list[float]:
    """mu_a / sum mu at every coordinator tick while the avoiding agent's avoidance task was
    active and the agent ACTIVE (its nearest sample within PAIR_TOLERANCE_S)."""
    out: list[float] = []
    if not len(avoiding):
        return out
    for row in ticks:
        weights = row.get("weights") or {}
        if str(agent_id) not in weights:
            continue
        k = int(np.argmin(np.abs(avoiding.t - float(row["t"]))))
        near = abs(float(avoiding.t[k]) - float(row["t"])) <= PAIR_TOLERANCE_S
        if near and avoiding.act[k] > 0 and avoiding.state[k] == "active":
            total = sum(float(w) for w in weights.values())
            out.append(float(weights[str(agent_id)]) / total)
    return out


def shift_times(summary: dict[str, Any], t0: float) -> dict[str, Any]:
    """An agent summary with its times made relative to ``t0`` [s]."""
    out = dict(summary)
    out["records"] = [{**r, "time_s": float(r["time_s"]) - t0} for r in summary["records"]]
    if out.get("stop_time_s") is not None:
        out["stop_time_s"] = float(out["stop_time_s"]) - t0
    return out
