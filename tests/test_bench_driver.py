"""``youbot-hil bench driver`` runs end to end and writes complete, finite figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from youbot_hil.tools.cli.main import main


def test_bench_driver_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "driver", "--seconds", "0.2", "--frames", "600", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["codec"]["frames"] == 600
    assert data["codec"]["ratio_struct_vs_cantools"] > 0
    assert [c["rate_hz"] for c in data["cycles"]] == [250.0, 500.0, 1000.0]
    for c in data["cycles"]:
        assert c["cycles"] == round(0.2 * c["rate_hz"])
        assert math.isfinite(c["step_s"]["p99"]) and c["step_s"]["p99"] > 0
        assert 0.0 <= c["deadline_miss_ratio"] <= 1.0
        assert c["frames_sent"] > 0 and c["frames_received"] > 0
    e = data["ethercat"]
    if "skipped" not in e:  # real SOEM against the emulator (root, pysoem: here, and in CI)
        assert [c["rate_hz"] for c in e["cycles"]] == [250.0, 1000.0]
        for c in e["cycles"]:
            assert c["cycles"] == round(0.2 * c["rate_hz"])
            assert c["exchange"]["cycles"] > 0
            assert c["exchange"]["wkc"][1] == 27 and 0.0 <= c["deadline_miss_ratio"] <= 1.0
    else:
        assert e["skipped"]  # the reason is printed, never silence
    load = data["bus_load"]
    assert load["computed_total"] < 0.5
    assert load["measured_total_at_defaults"] > 0
    printed = capsys.readouterr().out
    assert "ratio struct / cantools" in printed
    assert "bus load at the defaults" in printed


def test_bench_driver_refuses_bad_duration() -> None:
    with pytest.raises(SystemExit):
        main(["bench", "driver", "--seconds", "0"])
