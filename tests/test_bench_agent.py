"""``youbot-hil bench agent`` runs end to end and writes each phase (no timing limits)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from youbot_hil.tools.bench.agent import ARM_PHASES, BASE_PHASES
from youbot_hil.tools.cli.main import main


def test_bench_agent_writes_every_phase(tmp_path: Path) -> None:
    out = tmp_path / "agent.json"
    assert main(["bench", "agent", "--duration", "1.5", "--skip", "0.5", "--json", str(out)]) == 0
    runs = json.loads(out.read_text())["backends"]
    assert set(runs) == {"direct", "can-virtual"}
    for backend, res in runs.items():
        _check(res, backend)


def _check(res: dict[str, Any], backend: str) -> None:
    for key, phases in (("arm_tick", ARM_PHASES), ("base_tick", BASE_PHASES)):
        figures = res[key]
        n = figures["tick"]["n"]
        assert n > 0
        for name in (*phases, "rest", "tick"):
            f = figures[name]
            assert f["n"] == n  # one sample per kept tick, for every phase
            assert math.isfinite(f["median_us"]) and 0.0 <= f["median_us"] <= f["max_us"]
        # the parts of a tick never exceed it: rest = tick - phases >= 0 on every tick
        parts = sum(figures[p]["mean_us"] for p in (*phases, "rest"))
        assert parts == pytest.approx(figures["tick"]["mean_us"], rel=1e-6)
    assert res["arm_tick"]["tick"]["n"] > 4 * res["base_tick"]["tick"]["n"]  # 250 Hz vs 50 Hz
    assert res["backend"] == backend
    assert res["simulator_step"]["n"] >= res["arm_tick"]["tick"]["n"]
