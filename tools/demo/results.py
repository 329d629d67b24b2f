"""The demo's results: one JSON-ready dict, a printed table, and the JSON file.

Keys (all present in every run; units in the names):

goal_reached, failure (None, or {kind, reason}: a negative clearance is a failed run),
final_object_error_m, min_clearance_m {agent: m}, min_body_clearance_m {agent: {joints,
links, base}}, min_object_clearance_m (None: no obstacle), max_grasp_error_m /
max_grasp_error_rad (gripper frames, every pair), grasp_error_pairs {"a-b": {m, rad}},
max_object_frame_error_m / _rad (the tool frames at the object centre, relative to the first
robot), max_heading_change_rad {agent: rad} (base yaw from its start), cooperative_residual
{agent: {max, mean} [m/s, rad/s combined norm], reach_limited (TPIK2 solves that held a joint
at the velocity it can reach by the next write)}, projection {max_projected_share (of x_hat
that eqs. 10-11 removed), projected_ticks, min_admissible_rank {agent: smallest trace H_i}},
peak_avoidance_activation {agent: value}, mean_weight_toward_avoiding_agent (None when the
avoidance never activated), deadline_miss_ratio (on the loop clock: the virtual clock in
lockstep), cpu_overrun_ratio (steps whose measured CPU time exceeded the period, per step),
faults [..], injected [..], stops {..}, limits {..}, timing {loop: .. with cpu_overruns,
cpu_step_p99_us}, can {agent: counters}, wire {..}, mocap {agent: ..}, telemetry {..}, run
{..}. Process mode adds restarts [..] and memory {process: {samples, rss_settled_kb,
rss_end_kb, rss_max_kb, growth_after_settle}} (tools/demo/processes/memory.py).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from youbot_hil.control.agent.runtime import Agent, AgentFault, AgentState
from youbot_hil.control.cooperation.coordinator import Coordinator
from youbot_hil.tools.demo.metrics import TruthMetrics


def agent_summary(agent: Agent, sim_stats: Mapping[str, int] | None = None) -> dict[str, Any]:
    """What the results need of one agent, JSON-ready (a process-mode agent writes this)."""
    return {
        "name": agent.params.name,
        "agent_id": agent.params.agent_id,
        "state": agent.state.value,
        "stop_time_s": agent.stop_time_s,
        "records": [r.as_dict() for r in agent.records],
        "timing": {t.name: t.stats().as_dict() for t in (agent.fast_timer, agent.slow_timer)},
        "can": can_counters(agent, sim_stats),
        "cooperative_residual": {
            "max": agent.residual_max,
            "mean": agent.residual_sum / max(agent.residual_count, 1),
            "reach_limited": agent.ctrl.reach_limited,
        },
        "wire": {**agent.link.stats.as_dict(), "sent": agent.link.counters.sent},
        "mocap": {
            "fixes": agent.mocap_fixes,
            "frames": agent.mocap.stats.frames,
            "decode_errors": agent.mocap.stats.decode_errors,
            "missed_frames": agent.mocap.stats.missed_frames,
        },
    }


def agent_faults(name: str, summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The agent's own fault records (a coordinator stop is not a fault)."""
    return [
        {"source": name, **r}
        for r in summary["records"]
        if r["code"] != AgentFault.COORDINATOR_STOP.name
    ]


def coordinator_faults(coordinator: Coordinator, names: Mapping[int, str]) -> list[dict[str, Any]]:
    """The coordinator's fault records (the goal is not a fault)."""
    return [
        {
            "source": "coordinator",
            "time_s": f.time_s,
            "code": f.code.name,
            "agent": names.get(f.agent_id, f.agent_id) if f.agent_id is not None else None,
            "reason": f.reason,
        }
        for f in coordinator.faults
    ]


def timing(agents: Mapping[str, Mapping[str, Any]]) -> tuple[dict[str, Any], float, float]:
    """Per-loop timing, the overall deadline miss ratio (loop clock) and the CPU overrun
    ratio (measured step time > period, per step run)."""
    out: dict[str, Any] = {}
    ticks = misses = steps = overruns = 0
    for summary in agents.values():
        for name, st in summary["timing"].items():
            out[name] = dict(st)
            ticks += int(st["ticks"]) + int(st["skipped"])
            misses += int(st["misses"])
            steps += int(st["ticks"])
            overruns += int(st.get("cpu_overruns", st.get("overruns", 0)))
    return out, (misses / ticks if ticks else 0.0), (overruns / steps if steps else 0.0)


def failure(metrics: TruthMetrics) -> dict[str, str] | None:
    """A failed run regardless of the goal: any negative clearance (a body or the carried
    object inside an obstacle), with the reason."""
    hits = [
        f"{name} {kind} {1e3 * d:.1f} mm"
        for name, kinds in metrics.min_body_clearance.items()
        for kind, d in kinds.items()
        if d < 0.0
    ]
    if metrics.min_object_clearance < 0.0:
        hits.append(f"object {1e3 * metrics.min_object_clearance:.1f} mm")
    if not hits:
        return None
    return {"kind": "collision", "reason": "negative clearance: " + ", ".join(hits)}


def can_counters(agent: Agent, sim_stats: Mapping[str, int] | None) -> dict[str, Any]:
    """CAN frame and error counts of one robot (driver side, and simulator side)."""
    arm = agent.arm.transport.stats.as_dict()
    base = agent.base.transport.stats.as_dict()
    total = {k: arm[k] + base[k] for k in arm}
    return {"driver": total, "sim": dict(sim_stats or {})}


def build_results(
    *,
    goal_reached: bool,
    goal: tuple[float, float, float],
    metrics: TruthMetrics,
    agents: Mapping[str, Mapping[str, Any]],
    coordinator: Mapping[str, Any] | None,
    coordinator_faults_list: list[dict[str, Any]],
    peak_activation: Mapping[str, float],
    weights_while_avoiding: list[float],
    injected: list[dict[str, Any]],
    run: Mapping[str, Any],
    telemetry: Mapping[str, Any] | None = None,
    projection: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble the results dict (see the module docstring) from the agents' summaries
    (:func:`agent_summary`) and the coordinator's counters (``{**stats, "ticks": n}``)."""
    loop_timing, miss_ratio, overrun_ratio = timing(agents)
    faults = list(coordinator_faults_list)
    for name, summary in agents.items():
        faults += agent_faults(name, summary)
    faults.sort(key=lambda f: float(f["time_s"]))
    error = float(np.linalg.norm(np.asarray(goal) - metrics.object_position))
    mean_w = float(np.mean(weights_while_avoiding)) if weights_while_avoiding else None
    stops = {
        name: {
            "state": summary["state"],
            "stop_time_s": summary["stop_time_s"],
            "standstill_s": metrics.standstill_s.get(name),
            "records": list(summary["records"]),
        }
        for name, summary in agents.items()
    }
    wire: dict[str, Any] = {name: dict(summary["wire"]) for name, summary in agents.items()}
    if coordinator is not None:
        wire["coordinator"] = dict(coordinator)
    return {
        "goal_reached": bool(goal_reached),
        "failure": failure(metrics),
        "final_object_error_m": error,
        "min_clearance_m": {k: _finite(v) for k, v in metrics.min_clearance.items()},
        "min_body_clearance_m": {
            name: {k: _finite(v) for k, v in kinds.items()}
            for name, kinds in metrics.min_body_clearance.items()
        },
        "min_object_clearance_m": _finite(metrics.min_object_clearance),
        "max_grasp_error_m": metrics.max_grasp_m,
        "max_grasp_error_rad": metrics.max_grasp_rad,
        "grasp_error_pairs": {k: {"m": v[0], "rad": v[1]} for k, v in metrics.grasp_pairs.items()},
        "max_object_frame_error_m": metrics.max_object_frame_m,
        "max_object_frame_error_rad": metrics.max_object_frame_rad,
        "max_heading_change_rad": dict(metrics.max_heading_change),
        "cooperative_residual": {
            name: dict(summary.get("cooperative_residual", {})) for name, summary in agents.items()
        },
        "projection": dict(projection or projection_summary([], {})),
        "peak_avoidance_activation": dict(peak_activation),
        "mean_weight_toward_avoiding_agent": mean_w,
        "avoiding_samples": len(weights_while_avoiding),
        "deadline_miss_ratio": miss_ratio,
        "cpu_overrun_ratio": overrun_ratio,
        "faults": faults,
        "injected": injected,
        "stops": stops,
        "limits": {
            "max_joint_velocity_ratio": metrics.max_velocity_ratio,
            "min_position_limit_margin_rad": _finite(metrics.min_limit_margin),
        },
        "timing": loop_timing,
        "can": {name: dict(summary["can"]) for name, summary in agents.items()},
        "wire": wire,
        "mocap": {name: dict(summary["mocap"]) for name, summary in agents.items()},
        "telemetry": dict(telemetry or {}),
        "run": dict(run),
    }


PROJECTED_EPS = 1e-3
"""A coordinator tick whose projection removed more than this share of x_hat counts as one
where eqs. 10-11 acted."""


def projection_summary(
    ticks: Sequence[Mapping[str, Any]], names: Mapping[int, str]
) -> dict[str, Any]:
    """What the feasible-space projection (eqs. 10-11) did over the coordinator's ticks
    (each ``{"projected": share of x_hat removed, "admissible_ranks": {agent id: trace H}}``):
    its largest share, how many ticks it acted on (share > PROJECTED_EPS), and each agent's
    smallest trace(H) (6: every tool direction; None: no report)."""
    largest, acted = 0.0, 0
    ranks: dict[str, float | None] = {name: None for name in names.values()}
    for row in ticks:
        share = float(row.get("projected") or 0.0)
        largest = max(largest, share)
        acted += share > PROJECTED_EPS
        for aid, rank in (row.get("admissible_ranks") or {}).items():
            name = names.get(int(aid), str(aid))
            low = ranks.get(name)
            ranks[name] = float(rank) if low is None else min(low, float(rank))
    return {"max_projected_share": largest, "projected_ticks": acted, "min_admissible_rank": ranks}


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_fmt(v)}" for k, v in value.items())
    return str(value)


def print_table(results: Mapping[str, Any], stream: TextIO) -> None:
    """The headline figures as a two-column table."""
    fail = results.get("failure")
    proj = results.get("projection", {})
    rows = [
        ("goal reached", results["goal_reached"]),
        ("failure", "none" if fail is None else f"{fail['kind']}: {fail['reason']}"),
        ("final object error [m]", results["final_object_error_m"]),
        ("min clearance [m]", results["min_clearance_m"]),
        *[
            (f"{name} clearance joints/links/base [m]", "/".join(_fmt(v) for v in k.values()))
            for name, k in results.get("min_body_clearance_m", {}).items()
        ],
        ("min object clearance [m]", results.get("min_object_clearance_m")),
        ("max gripper displacement [m]", results["max_grasp_error_m"]),
        ("max gripper rotation [rad]", results["max_grasp_error_rad"]),
        ("max object-frame error [m]", results.get("max_object_frame_error_m", 0.0)),
        ("max heading change [rad]", results.get("max_heading_change_rad", {})),
        (
            "max cooperative residual",
            {k: v.get("max", 0.0) for k, v in results.get("cooperative_residual", {}).items()},
        ),
        (
            "TPIK2 solves held at reachable velocity",
            {
                k: v.get("reach_limited", 0)
                for k, v in results.get("cooperative_residual", {}).items()
            },
        ),
        (
            "projection: max share removed, ticks",
            f"{_fmt(proj.get('max_projected_share', 0.0))}, {proj.get('projected_ticks', 0)}",
        ),
        ("min trace H (admissible tool directions)", proj.get("min_admissible_rank", {})),
        ("peak avoidance activation", results["peak_avoidance_activation"]),
        ("mean weight toward avoiding agent", results["mean_weight_toward_avoiding_agent"]),
        ("deadline miss ratio (loop clock)", results["deadline_miss_ratio"]),
        ("CPU overrun ratio (step > period)", results.get("cpu_overrun_ratio", 0.0)),
        ("faults", len(results["faults"])),
        ("max |qdot| / limit", results["limits"]["max_joint_velocity_ratio"]),
        ("simulated time [s]", results["run"].get("sim_time_s")),
        ("wall time [s]", results["run"].get("wall_s")),
    ]
    for name, st in results["timing"].items():
        cpu = st.get("cpu_step_p99_us", st["step_p99_us"])
        rows.append(
            (
                f"{name} step mean/p99, CPU p99 / period [us]",
                f"{st['step_mean_us']:.0f} / {st['step_p99_us']:.0f}, {cpu:.0f} / "
                f"{st['period_us']:.0f} ({st.get('cpu_overruns', st['overruns'])} CPU overruns, "
                f"{st['misses']} clock misses)",
            )
        )
    backend = results["run"].get("backend")
    unit = {"direct": "process images", "ethercat": "EtherCAT frames"}.get(backend, "CAN frames")
    for name, can in results["can"].items():
        d = can["driver"]
        errors = d["decode_errors"] + d["bus_errors"] + d["send_errors"]
        rows.append((f"{name} {unit} sent/recv/errors", f"{d['frames_sent']} / "
                     f"{d['frames_received']} / {errors}"))  # fmt: skip
    check = results.get("object_check")
    if check:
        rows.append(("object estimates vs MoCap object: checks, max [m]/[rad]",
                     f"{check['checks']}, {_fmt(check['max_error_m'])}/"
                     f"{_fmt(check['max_error_rad'])}"))  # fmt: skip
    for name, link in (results.get("ethercat") or {}).items():
        if link:
            rows.append((f"{name} EtherCAT link, cycles, failed, lost",
                         f"{link['link']}, {link['cycles']}, {link['wkc_failures']}, "
                         f"{link['connection_losses']}"))  # fmt: skip
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        stream.write(f"{name:<{width}}  {_fmt(value)}\n")
    for fault in results["faults"]:
        stream.write(f"fault t={fault['time_s']:.3f} s {fault['source']}: {fault['code']}: "
                     f"{fault['reason']}\n")  # fmt: skip


def write_json(results: Mapping[str, Any], path: Path) -> None:
    """Write the results as indented JSON (creating the directory)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, default=_json_default) + "\n", encoding="utf-8")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, AgentState):
        return value.value
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
