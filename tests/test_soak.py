"""The soak's parts (tools/cli/soak.py, tools/demo/processes/memory.py): the memory
sampler, the figures and their verdicts, and one short soak in processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from youbot_hil.tools.cli import status
from youbot_hil.tools.cli.soak import soak_figures
from youbot_hil.tools.demo.processes.memory import MemoryWatch, rss_kb


@dataclass
class _Child:
    proc: subprocess.Popen[bytes]


def _sleeper() -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])


def test_rss_of_a_live_and_of_a_missing_process() -> None:
    if not Path(f"/proc/{os.getpid()}/status").exists():
        pytest.skip("no /proc on this system: nothing to sample")
    mine = rss_kb(os.getpid())
    assert mine is not None and mine > 1000  # an interpreter with numpy: megabytes
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    assert rss_kb(dead.pid) is None


def test_memory_watch_samples_on_its_period_and_restarts_a_series() -> None:
    if not Path("/proc/self/status").exists():
        pytest.skip("no /proc on this system: nothing to sample")
    first, second = _sleeper(), _sleeper()
    try:
        watch = MemoryWatch(period_s=5.0)
        children = {"a": _Child(first)}
        for now in (0.0, 1.0, 5.0, 7.0, 10.0):  # samples at 0, 5 and 10 only
            watch.maybe_sample(now, children)
        assert [t for t, _ in watch.series["a"]] == [0.0, 5.0, 10.0]
        summary = watch.summary(t0=0.0, settle_s=5.0)["a"]
        assert summary["samples"] == 3
        assert summary["rss_settled_kb"] == watch.series["a"][1][1]
        assert summary["rss_end_kb"] == watch.series["a"][2][1]
        assert summary["growth_after_settle"] == pytest.approx(
            summary["rss_end_kb"] / summary["rss_settled_kb"] - 1.0
        )
        # the agent restarted: a new process, a new series
        children["a"] = _Child(second)
        watch.maybe_sample(15.0, children)
        assert len(watch.series["a"]) == 1
        # a run shorter than the settling time has no growth figure
        assert watch.summary(t0=0.0, settle_s=60.0)["a"]["growth_after_settle"] is None
    finally:
        for p in (first, second):
            p.kill()
            p.wait()


def _results(miss_ratio: float, in_a_row: int, growth: float | None, faults: int = 0) -> Any:
    settled = 100_000
    memory = {} if growth is None else {
        "coordinator": {"samples": 10, "rss_settled_kb": settled,
                        "rss_end_kb": int(settled * (1 + growth)), "rss_max_kb": settled,
                        "growth_after_settle": growth},
    }  # fmt: skip
    loop = {"ticks": 10_000, "miss_ratio": miss_ratio, "max_consecutive_misses": in_a_row,
            "step_mean_us": 600.0, "step_p99_us": 1500.0, "step_max_us": 3000.0}  # fmt: skip
    return {
        "timing": {"a_arm": loop, "a_base": {**loop, "miss_ratio": 0.0}},
        "memory": memory,
        "faults": [{"code": "DEADLINE", "source": "a", "time_s": 3.0}] * faults,
        "run": {"wall_s": 100.0, "sim_time_s": 99.0, "end": "duration"},
        "final_object_error_m": 1.0,
    }


@pytest.mark.parametrize(
    ("results", "met"),
    [
        (_results(0.0005, 2, 0.01), [True, True, True, True]),
        (_results(0.002, 2, 0.01), [True, False, True, True]),
        (_results(0.0, 4, 0.01), [True, True, False, True]),
        (_results(0.0, 0, 0.06), [True, True, True, False]),
        (_results(0.0, 0, None), [True, True, True, False]),  # not measured is not met
        (_results(0.0, 0, 0.0, faults=1), [False, True, True, True]),
    ],
)
def test_soak_figures_judge_each_goal(results: Any, met: list[bool]) -> None:
    figures = soak_figures(results)
    assert [g["met"] for g in figures["goals"]] == met
    assert figures["loops"]["a_arm"]["miss_ratio"] == results["timing"]["a_arm"]["miss_ratio"]


@pytest.mark.slow
def test_a_short_soak_runs_and_prints_its_figures(tmp_path: Path) -> None:
    """15 s in processes: no fault, the table and the verdicts printed; the memory goal is
    'not measured' (shorter than the minute it settles for), so the exit code is 1."""
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, "-m", "youbot_hil.tools.cli.main", "soak", "--minutes", "0.25",
         "--quiet", "--json", str(out), "--max-misses", "12"],  # the cores are pytest's too
        check=False, capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == status.GOAL_NOT_REACHED, proc.stdout + proc.stderr
    assert "faults: none" in proc.stdout
    assert "a_arm" in proc.stdout and "coordinator" in proc.stdout
    assert "NOT MET  memory growth after 1 min <= 5 %: not measured" in proc.stdout
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert doc["faults"] == []
    assert {g["goal"]: g["met"] for g in doc["soak"]["goals"]}["no fault"] is True
    assert set(doc["memory"]) >= {"coordinator", "mocap", "a", "b"}
