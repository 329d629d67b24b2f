"""``youbot-hil bench agent`` runs end to end and writes each phase (no timing limits)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from youbot_hil.common.errors import BusError
from youbot_hil.tools.bench import agent as agent_bench
from youbot_hil.tools.bench.agent import LOCKSTEP_BACKENDS, REHEARSED_BACKENDS, run_rehearsed
from youbot_hil.tools.bench.phases import ARM_PHASES, BASE_PHASES, Phases, summaries
from youbot_hil.tools.cli.main import main


@pytest.mark.parametrize("backend", LOCKSTEP_BACKENDS)
def test_bench_agent_writes_every_phase(tmp_path: Path, backend: str) -> None:
    out = tmp_path / "agent.json"
    argv = ["bench", "agent", "--duration", "1.5", "--skip", "0.5", "--backend", backend]
    assert main([*argv, "--json", str(out)]) == 0
    runs = json.loads(out.read_text())["backends"]
    assert set(runs) == {backend}
    _check(runs[backend], backend)
    assert runs[backend]["simulator_step"]["n"] >= runs[backend]["arm_tick"]["tick"]["n"]
    logged = runs[backend]["telemetry"]  # the world's logging, once per kept base tick
    assert logged["n"] == runs[backend]["base_tick"]["tick"]["n"]
    assert logged["logged"] > 0 and logged["dropped"] == 0
    assert 0.0 < logged["median_us"] <= logged["max_us"]


@pytest.mark.parametrize("backend", sorted(REHEARSED_BACKENDS))
def test_bench_agent_rehearsed_reports_the_robots_phases(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], backend: str
) -> None:
    """The rehearsed backends (CAN over udp_multicast, EtherCAT) read robot a's phases and
    real-time settings out of a rehearsal's results with that robot bus (the rehearsal
    itself, with --profile-phases, is test_rehearse's); here a rehearsal's results are built
    from timed calls."""
    import youbot_hil.tools.rehearse.run as rehearse_run

    monkeypatch.setitem(__import__("sys").modules, "pysoem", object())  # require() passes
    arm, base = Phases(ARM_PHASES), Phases(BASE_PHASES)
    arm_tick = arm.tick(arm.timed("tpik2", lambda: None), lambda: True)
    base_tick = base.tick(base.timed("tpik1", lambda: None), lambda: True)
    for k in range(10):
        arm_tick()
        if k % 5 == 0:
            base_tick()
    seen: dict[str, Any] = {}

    def rehearsal(scenario: Any, args: Any) -> dict[str, Any]:
        seen.update(vars(args))
        fault = {"source": "agent a", "code": "DEADLINE", "reason": "4 late"}
        return {"phases": {"a": summaries(arm, base)},
                "realtime": {"a": {"applied": ["SCHED_FIFO 80"], "refused": []}},
                "run": {"end": "stopped"}, "faults": [fault]}  # fmt: skip

    monkeypatch.setattr(rehearse_run, "run_rehearsal", rehearsal)
    res = run_rehearsed(3.0, backend)
    bus = {"can-udp": "can", "ethercat": "ethercat"}[backend]
    assert seen["profile_phases"] is True and seen["robot_bus"] == bus
    assert seen["duration"] == 3.0
    assert res["backend"] == backend and res["arm_tick"]["tick"]["n"] == 10
    _check(res, backend)
    agent_bench._print(res)
    out = capsys.readouterr().out
    assert (
        f"real-time settings: wall clock (rehearsal, robot host a, robot bus {bus}): "
        "SCHED_FIFO 80" in out
    )
    assert "3 s wall clock (ACTIVE ticks only)" in out
    assert "rehearsal: ended by stopped; faults: agent a: DEADLINE: 4 late" in out

    def no_tick(scenario: Any, args: Any) -> dict[str, Any]:
        return {"phases": {"a": None}}

    monkeypatch.setattr(rehearse_run, "run_rehearsal", no_tick)
    with pytest.raises(BusError, match="never became ACTIVE"):
        run_rehearsed(3.0, backend)


def test_a_failed_rehearsed_backend_is_reported_and_the_others_still_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``bench agent`` (every backend): a rehearsal that fails (a host exited) is listed
    under ``failed`` with its reason and the command exits 1; one that cannot run here is
    ``skipped``; the lockstep backends' figures are still written."""
    import youbot_hil.tools.rehearse.run as rehearse_run
    from youbot_hil.tools.demo.processes.run import ProcessDemoError
    from youbot_hil.tools.rehearse.netns import NotPermittedError

    tick = {"tick": {"median_us": 1.0, "p99_us": 1.0, "max_us": 1.0, "mean_us": 1.0, "n": 1}}
    lockstep = {"arm_tick": tick, "base_tick": tick}  # what a lockstep run reports, in short

    def fake_run(duration_s: float, skip_s: float, backend: str) -> dict[str, Any]:
        return {"scenario": "seed", "agent": "a", "backend": backend, "duration_s": 1.0,
                "skipped_s": 0.0, "wall_s": 0.1, "arm_rate_hz": 250.0, "base_rate_hz": 50.0,
                "simulator_step": {}, "realtime": {"mode": "lockstep", "gc_enabled": True},
                **lockstep}  # fmt: skip

    def rehearsal(scenario: Any, args: Any) -> dict[str, Any]:
        if args.robot_bus == "can":
            raise ProcessDemoError("body-a exited with code 2")
        raise NotPermittedError("needs root")

    monkeypatch.setattr(agent_bench, "run", fake_run)
    monkeypatch.setattr(rehearse_run, "run_rehearsal", rehearsal)
    monkeypatch.setitem(__import__("sys").modules, "pysoem", object())
    out = tmp_path / "all.json"
    assert main(["bench", "agent", "--json", str(out)]) == 1
    res = json.loads(out.read_text())
    assert set(res["backends"]) == set(LOCKSTEP_BACKENDS)
    assert res["failed"] == {"can-udp": "body-a exited with code 2"}
    assert res["skipped"] == {"ethercat": "needs root"}
    printed = capsys.readouterr().out
    assert "backend can-udp FAILED: body-a exited with code 2" in printed
    assert "backend ethercat skipped: needs root" in printed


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


def test_a_phase_called_between_the_halves_of_a_split_tick_is_not_that_ticks() -> None:
    """On the wall clock the base tick runs in two halves around the next arm tick, and the
    arm tick also asks the estimator: that call is the arm tick's. The phases of a tick
    then always add up to it (no clamped negative rest)."""
    import time

    base = Phases(BASE_PHASES)
    estimate = base.timed("estimator", lambda: time.sleep(0.002))
    begin, finish = base.split_tick(estimate, estimate, lambda: True)
    for _ in range(3):
        begin()
        estimate()  # the arm tick between the halves
        estimate()
        finish()
    tick, est = base.samples["tick"], base.samples["estimator"]
    assert len(tick) == len(est) == 3
    for t, e, r in zip(tick, est, base.samples["rest"], strict=True):
        assert e <= t and r == pytest.approx(t - e, abs=1e-12)  # two sleeps, not four
    estimate()  # outside any tick: nothing is recorded either
    assert base.current["estimator"] == est[-1]
