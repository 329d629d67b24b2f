"""`youbot-hil bench control` runs end to end and writes the promised JSON (no timing limits)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from youbot_hil.tools.bench.control import configure
from youbot_hil.tools.cli.main import main


def test_bench_control_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    assert (
        main(["bench", "control", "--iterations", "20", "--warmup", "2", "--json", str(out)]) == 0
    )
    res = json.loads(out.read_text())
    expected = {"tpik1_icat", "tpik2_icat", "tpik1_qp", "tpik2_qp", "tpik2_icat_stacked", "pink"}
    pinks = {f"pink_{s}" for s in res["pink_baseline"]["timed"]}
    assert set(res["steps"]) == expected | pinks
    assert {"daqp", "quadprog", "piqp"} <= set(res["pink_baseline"]["timed"])  # the dev extra
    fastest = min(res["steps"][k]["median_us"] for k in pinks)
    assert res["steps"]["pink"]["median_us"] == fastest
    assert res["steps"][f"pink_{res['pink_baseline']['solver']}"] == res["steps"]["pink"]
    for figures in res["steps"].values():
        for key in ("median_us", "p99_us"):
            assert math.isfinite(figures[key]) and figures[key] > 0.0
        assert figures["p99_us"] >= figures["median_us"]
    ratios = res["ratios"]
    for key in ("tpik2_vs_pink", "tpik1_vs_pink", "tpik2_qp_vs_pink", "tpik1_qp_vs_pink"):
        assert math.isfinite(ratios[key]) and ratios[key] > 0.0
    assert ratios["tpik2_vs_pink"] == ratios["tpik2_icat_vs_pink"]
    assert len(res["atom_d510"]["share_of_250hz_period"]) == 2
    split = res["tpik2_icat_breakdown"]
    # two medians timed apart: on a loaded machine the fill alone can time longer than the
    # step, so only their sum is checked, not their order
    assert split["model_and_tasks_us"] > 0.0 and split["step_us"] > 0.0
    assert math.isclose(
        split["model_and_tasks_us"] + split["solve_and_rest_us"], split["step_us"], rel_tol=1e-9
    )
    assert isinstance(res["jit"]["enabled"], bool) and res["jit"]["warmup_s"] >= 0.0


def test_configure_adds_the_control_options() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args(["--iterations", "5"])
    assert args.iterations == 5 and callable(args.func)
