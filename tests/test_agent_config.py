"""Robot config, loop timing and real-time settings of the agent."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.agent.config import load_agent_config
from youbot_hil.control.agent.realtime import RealtimeError, RealtimeSettings, apply_realtime
from youbot_hil.control.agent.runtime import AgentParams, sharpen_admissible
from youbot_hil.control.agent.timing import LoopTimer

GOOD = """
[agent]
id = 2
name = "b"
coordinator = "127.0.0.1:47100"
key_file = "robot_a.key"
arm_rate_hz = 200.0
base_rate_hz = 50.0
[[agent.obstacle]]
center = [1.0, 0.5, 0.0]
radius = 0.2
[driver]
transport = "can"
bus = "virtual:robot-b"
[mocap]
unicast = true
[[mocap.bodies]]
robot = "b"
id = 2
[realtime]
gc = "freeze"
"""


def test_loads_a_robot_config(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(GOOD)
    cfg = load_agent_config(path)
    assert cfg.params.agent_id == 2 and cfg.params.ratio == 4
    assert cfg.params.obstacles[0].radius == 0.2
    assert cfg.coordinator == ("127.0.0.1", 47100)
    assert cfg.key_file == (tmp_path / "robot_a.key").resolve()
    assert cfg.driver.bus == "virtual:robot-b" and cfg.mocap.unicast


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("id = 2", "id = 0"), "1..65535"),
        (("arm_rate_hz = 200.0", "arm_rate_hz = 210.0"), "integer multiple"),
        (('name = "b"', 'name = "b"\ntypo = 1'), "unknown"),
        (('bus = "virtual:robot-b"', 'bus = "virtual:robot-b"\nfoo = 1'), "unknown"),
        (('gc = "freeze"', 'gc = "sometimes"'), "gc"),
    ],
)
def test_bad_configs_name_the_entry(tmp_path: Path, edit: tuple[str, str], message: str) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(GOOD.replace(*edit))
    with pytest.raises(ConfigError, match=message):
        load_agent_config(path)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_agent_config("/nonexistent/robot.toml")


def test_loop_timer_counts_misses_and_skips() -> None:
    t = LoopTimer("x", 0.01)
    t.begin(0.0, 0.0)
    assert t.end(0.005) is False
    t.begin(0.01, 0.012)
    assert t.end(0.025) is True  # finished after the next release
    t.skip(2)
    st = t.stats()
    assert (st.ticks, st.misses, st.skipped, st.max_consecutive_misses) == (2, 3, 2, 3)
    assert st.jitter_max_s == pytest.approx(0.002)


def test_realtime_refusal_is_reported_not_raised() -> None:
    report, gc_control = apply_realtime(RealtimeSettings(priority=0, cpus=(10_000,)))
    gc_control.restore()
    assert report.refused and "CPU affinity" in report.refused[0]
    with pytest.raises(ConfigError):
        RealtimeSettings(priority=150)


def test_gc_off_is_restored() -> None:
    _, gc_control = apply_realtime(RealtimeSettings(gc="off"))
    assert not gc.isenabled()
    gc_control.restore()
    assert gc.isenabled()


def test_sharpened_admissible_is_exact_at_the_ends() -> None:
    import numpy as np

    h = np.diag([0.999, 0.998, 0.997, 0.996, 0.0001, 0.5])
    out = sharpen_admissible(h)
    assert np.allclose(np.diag(out)[:4], 1.0) and abs(out[4, 4]) < 1e-12
    assert 0.0 < out[5, 5] < 1.0
    # every eigenvalue above the band: exactly I (the coordinator's C then holds no noise)
    assert np.array_equal(sharpen_admissible(np.eye(6) * 0.99 + 1e-4), np.eye(6))
    with pytest.raises(ConfigError):
        AgentParams(agent_id=1, name="a", admissible_band=(0.9, 0.1))


def test_sharpening_from_a_known_spectrum_is_sharpening_h() -> None:
    """H's eigendecomposition handed in (TPIK1's report forms H from it) gives the same
    sharpened H as decomposing H again, inside the band and above it."""
    import numpy as np

    rng = np.random.default_rng(3)
    u, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    for g in ([0.0001, 0.2, 0.5, 0.9, 0.97, 0.999], [0.96, 0.97, 0.98, 0.99, 0.99, 1.0]):
        w = np.array(g)
        h = (u * w) @ u.T
        np.testing.assert_allclose(sharpen_admissible(h, spectrum=(w, u)), sharpen_admissible(h),
                                   atol=1e-12)  # fmt: skip
    assert np.array_equal(sharpen_admissible(h, spectrum=(w, u)), np.eye(6))


def test_the_collector_is_frozen_by_default() -> None:
    """Without a [realtime] table the loop starts with the start-up objects frozen: a full
    collection over them holds every thread for 85-100 ms (realtime.py)."""
    import gc

    assert RealtimeSettings().gc == "freeze"
    before = gc.get_freeze_count()
    report, gc_control = apply_realtime(RealtimeSettings())
    try:
        assert "gc.freeze() after start-up" in report.applied
        assert gc.get_freeze_count() > before and gc.isenabled()
    finally:
        gc_control.restore()
    assert gc.get_freeze_count() == 0


@settings(max_examples=50, deadline=None)
@given(
    now=st.floats(-1e6, 1e6, allow_nan=False),
    state=st.sampled_from(["init", "ready", "active", "stopped", "fault"]),
    act=st.floats(0.0, 1.0),
    records=st.integers(0, 10_000),
)
def test_status_datagram_round_trip(now: float, state: str, act: float, records: int) -> None:
    """``agent --status-to``'s datagram and the rehearsal body's reading of it: one codec."""
    from youbot_hil.tools.cli.agent import decode_status, encode_status

    assert decode_status(encode_status(now, state, act, records)) == (now, True, state, act,
                                                                      records)  # fmt: skip


NOT_STATUS = [b"", b"\xff\xfe", b"[1, 2]", b'{"t": 1}',
              b'{"t": "x", "slow": 1, "state": "a", "act": 0, "records": 0}']  # fmt: skip


@pytest.mark.parametrize("junk", NOT_STATUS)
def test_anything_else_is_not_a_status_datagram(junk: bytes) -> None:
    from youbot_hil.tools.cli.agent import decode_status

    with pytest.raises(ValueError):
        decode_status(junk)


def _locked_kib() -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    return -1


def test_locked_memory_is_applied_and_undone_or_refused_with_the_fix() -> None:
    """``lock_memory``: mlockall where the memlock limit or the capability allows it (the
    process's pages then count as locked until restore), else refused with the setting
    that would allow it; never half applied."""
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("VmLck of /proc/self/status is Linux's")
    assert RealtimeSettings().lock_memory is False
    before = _locked_kib()  # a library may hold a few locked pages of its own
    report, gc_control = apply_realtime(RealtimeSettings(lock_memory=True, gc="default"))
    try:
        if report.refused:
            (why,) = report.refused
            assert why.startswith("locked memory:") and ("memlock" in why or "mlockall" in why)
            assert not gc_control.locked and _locked_kib() == before
        else:
            assert len(report.applied) == 1 and report.applied[0].startswith("locked memory")
            assert gc_control.locked and _locked_kib() > before + 10_000  # interpreter, numpy
    finally:
        gc_control.restore()
    assert not gc_control.locked and _locked_kib() == (before if report.refused else 0)
    with pytest.raises(ConfigError, match="lock_memory"):
        RealtimeSettings(lock_memory="yes")  # type: ignore[arg-type]


def test_locked_memory_is_refused_under_a_finite_memlock_limit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Without CAP_IPC_LOCK a finite limit would make later allocations fail once the heap
    grows past it: refused up front, with the unit setting that allows it."""
    import os
    import resource
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("mlockall and VmLck are Linux's")
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    monkeypatch.setattr(resource, "getrlimit", lambda _which: (65536, 65536))
    before = _locked_kib()
    report, gc_control = apply_realtime(RealtimeSettings(lock_memory=True, gc="default"))
    gc_control.restore()
    assert report.applied == []
    (why,) = report.refused
    assert "memlock limit is 64 KiB" in why and "LimitMEMLOCK=infinity" in why
    assert _locked_kib() == before
    with pytest.raises(RealtimeError, match="memlock"):
        apply_realtime(RealtimeSettings(lock_memory=True, gc="default", strict=True))


def test_memory_locked_early_is_reported_and_undone_by_the_loops_settings() -> None:
    """The agent locks before its transports start (``lock_memory``) and hands the result
    to ``apply_realtime``: reported once, not locked twice, undone by restore."""
    import sys

    from youbot_hil.control.agent.realtime import lock_memory

    if not sys.platform.startswith("linux"):
        pytest.skip("VmLck of /proc/self/status is Linux's")
    settings = RealtimeSettings(lock_memory=True, gc="default")
    before = _locked_kib()
    early = lock_memory(settings)
    report, gc_control = apply_realtime(settings, early)
    try:
        assert report.applied == early.applied and report.refused == early.refused
        assert len(early.applied) + len(early.refused) == 1
        assert gc_control.locked == bool(early.applied) == (_locked_kib() > before)
    finally:
        gc_control.restore()
    assert _locked_kib() == (0 if early.applied else before)
    assert lock_memory(RealtimeSettings()).lines() == []  # off: nothing tried
