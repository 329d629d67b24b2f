"""The demo as processes: coordinator, MoCap server and agents over UDP loopback (127.0.0.1)."""

from __future__ import annotations

import dataclasses
import json
import struct
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from rerun.chunk import RrdReader

from youbot_hil.common.errors import MocapError
from youbot_hil.tools.demo import world
from youbot_hil.tools.demo.processes.mocap import TruthInbox
from youbot_hil.tools.demo.processes.run import ProcessDemo
from youbot_hil.tools.demo.processes.telemetry import PartSpec, TimeOrigin, part_path, write_origin
from youbot_hil.tools.demo.scenario import FaultSpec, Scenario, load_scenario
from youbot_hil.tools.demo.truth import (
    HeldObject,
    TruthSample,
    decode_held,
    decode_truth,
    encode_held,
    encode_truth,
)
from youbot_hil.tools.telemetry import TelemetryOutputs

RESULT_KEYS = {
    "goal_reached", "final_object_error_m", "min_clearance_m", "max_grasp_error_m",
    "max_grasp_error_rad", "peak_avoidance_activation", "mean_weight_toward_avoiding_agent",
    "deadline_miss_ratio", "faults", "timing", "can", "wire", "mocap", "stops", "run",
}  # fmt: skip


PROCESSES = {"demo", "coordinator", "a", "b"}


def run_processes(
    scenario: Scenario, telemetry: TelemetryOutputs | None = None
) -> tuple[dict[str, Any], ProcessDemo]:
    # Four processes share the CI machine's two cores with pytest: an OS scheduling stall
    # of ~50 ms would trip the default deadline budget (a correct DEADLINE fault, but not
    # what these tests are about). The budget logic itself is tested in test_timing.py.
    demo = ProcessDemo(scenario, seed=1, telemetry=telemetry, max_consecutive_misses=100)
    try:
        demo.start()
        demo.run()
        results = demo.results()
    finally:
        demo.close()
    return results, demo


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], ProcessDemo]:
    out = tmp_path_factory.mktemp("telemetry")
    telemetry = TelemetryOutputs(save=out / "demo.rrd", plot=out / "demo.png")
    return run_processes(dataclasses.replace(load_scenario(), duration_s=6.0), telemetry)


def entity_rows(path: Path) -> tuple[dict[str, int], set[str], list[float]]:
    """(rows per temporal entity, static entities, sim_time [s] of the desired velocity)."""
    rows: dict[str, int] = {}
    static: set[str] = set()
    times: list[float] = []
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/ts/object/desired_velocity":
            batch = chunk.to_record_batch()
            ns = batch.column(batch.schema.get_field_index("sim_time")).cast("int64")
            times += [t / 1e9 for t in ns.to_pylist()]
    return rows, static, times


def test_every_process_logs_its_part_of_one_recording(
    short_run: tuple[dict[str, Any], ProcessDemo],
) -> None:
    results, _ = short_run
    tel = results["telemetry"]
    rrd = Path(tel["rrd"])
    assert set(tel["merged"]) == PROCESSES
    assert not list(rrd.parent.glob("demo-*.rrd"))  # the parts were merged, then removed
    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1  # one shared recording id
    assert reader.recordings()[0].recording_id == tel["recording_id"]
    rows, static, times = entity_rows(rrd)
    logged_by = {
        "coordinator": ["/ts/object/desired_velocity", "/ts/object/cooperative_velocity",
                        "/ts/coordinator/weights"],
        "a": ["/world/robots/a/base", "/ts/noncoop_velocity/a", "/ts/avoidance/activation/a",
              "/ts/avoidance/reference_rate/a", "/ts/timing/step_time/a_arm", "/world/object"],
        "b": ["/world/robots/b/links", "/ts/noncoop_velocity/b", "/ts/timing/step_time/b_base"],
    }  # fmt: skip
    for entities in logged_by.values():
        assert all(rows.get(e, 0) > 10 for e in entities), (entities, rows)
    assert rows["/events"] > 0  # state changes and the stop records
    assert {"/world/obstacles", "/world/goal"} <= static  # the parent's scene
    assert min(times) >= 0.0 and max(times) < 6.0 + 2.0  # sim_time counts from t0
    assert set(tel["processes"]) == PROCESSES
    for name, stats in tel["processes"].items():
        assert stats["written"] == stats["logged"] and stats["errors"] == 0, name
        assert isinstance(stats["dropped"], int)
    assert tel["dropped"] == sum(s["dropped"] for s in tel["processes"].values())
    png = Path(tel["plot"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000


def test_process_run_moves_the_object_without_faults(
    short_run: tuple[dict[str, Any], ProcessDemo],
) -> None:
    results, _ = short_run
    assert set(results) >= RESULT_KEYS
    assert results["run"]["mode"] == "processes"
    assert results["run"]["end"] == "duration"
    assert results["faults"] == []
    assert results["final_object_error_m"] < 2.5 - 0.3  # started 2.5 m from the goal
    assert set(results["min_clearance_m"]) == {"a", "b"}
    assert all(c is not None and c > 0.0 for c in results["min_clearance_m"].values())
    assert results["max_grasp_error_m"] < 0.05
    for name in ("a", "b"):
        assert results["mocap"][name]["fixes"] > 0  # poses came over NatNet/UDP
        assert results["can"][name]["driver"]["frames_sent"] > 0
        assert results["can"][name]["driver"]["decode_errors"] == 0
        assert results["timing"][f"{name}_arm"]["ticks"] > 0
        assert results["run"]["warmup_s"][name] is not None
        assert results["stops"][name]["state"] == "stopped"  # the coordinator's stop at the end
    assert results["wire"]["coordinator"]["accepted"] > 0
    json.dumps(results)


def test_children_are_gone_after_the_run(short_run: tuple[dict[str, Any], ProcessDemo]) -> None:
    _, demo = short_run
    assert set(demo.children) == {"coordinator", "mocap", "a", "b"}
    assert all(c.proc.poll() is not None for c in demo.children.values())
    assert not demo.dir.exists()  # a successful run leaves no temporary files


def test_killing_an_agent_stops_the_others_with_a_reason(tmp_path: Path) -> None:
    scenario = dataclasses.replace(
        load_scenario(), duration_s=8.0, faults=(FaultSpec("kill_agent", 2.0, "b"),)
    )
    results, demo = run_processes(scenario, TelemetryOutputs(save=tmp_path / "kill.rrd"))
    assert [i["kind"] for i in results["injected"]] == ["kill_agent"]
    lost = [f for f in results["faults"] if f["source"] == "coordinator"]
    assert lost and lost[0]["code"] == "LOST_AGENT" and lost[0]["agent"] == "b"
    assert 2.0 <= lost[0]["time_s"] < 3.0
    a = results["stops"]["a"]
    assert a["state"] == "stopped"
    assert "coordinator stop" in a["records"][-1]["reason"]
    assert results["run"]["end"] == "stopped"  # ended by the coordinated stop, not the clock
    tel = results["telemetry"]
    assert tel["processes"]["b"] == {"missing": True}  # killed: no counters at exit
    assert set(tel["merged"]) == PROCESSES  # its part up to the kill is in the recording
    rows, _, _ = entity_rows(Path(tel["rrd"]))
    assert rows["/ts/noncoop_velocity/b"] > 0
    assert all(c.proc.poll() is not None for c in demo.children.values())


def test_truth_datagram_round_trip_and_refusals() -> None:
    s = TruthSample(2, 12.5, 1.0, -0.45, 0.1)
    data = encode_truth(s)
    assert len(data) == 38 and data[:4] == b"YBGT"
    assert decode_truth(data) == s
    with pytest.raises(MocapError, match="bytes"):
        decode_truth(data[:-1])
    with pytest.raises(MocapError, match="magic"):
        decode_truth(b"XXXX" + data[4:])
    with pytest.raises(MocapError, match="non-finite"):
        decode_truth(encode_truth(TruthSample(2, 0.0, float("nan"), 0.0, 0.0)))


def test_held_object_datagram_exact_bytes_and_refusals() -> None:
    h = HeldObject(100, 2, 1.5, (1.0, -0.5, 0.45), (0.0, 0.0, 0.0, 1.0))
    data = encode_held(h)
    expected = (b"YBGO" + struct.pack("<HH", 100, 2)
                + struct.pack("<8d", 1.5, 1.0, -0.5, 0.45, 0.0, 0.0, 0.0, 1.0))  # fmt: skip
    assert data == expected and len(data) == 72
    assert decode_held(data) == h
    with pytest.raises(MocapError, match="bytes"):
        decode_held(data[:-1])
    with pytest.raises(MocapError, match="magic"):
        decode_held(b"YBGT" + data[4:])
    with pytest.raises(MocapError, match="no rotation"):
        decode_held(encode_held(h._replace(quaternion=(0.0, 0.0, 0.0, 0.0))))


@given(
    st.integers(0, 65535), st.integers(0, 65535), st.floats(-1e6, 1e6),
    st.tuples(*[st.floats(-100.0, 100.0)] * 3),
    st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(v * v for v in q) >= 0.25),
)  # fmt: skip
def test_held_object_round_trip(body: int, robot: int, t: float,
                                p: tuple[float, float, float],
                                q: tuple[float, float, float, float]) -> None:  # fmt: skip
    h = HeldObject(body, robot, t, p, q)
    assert decode_held(encode_held(h)) == h


def test_motive_shows_the_object_between_the_grasps() -> None:
    inbox = TruthInbox("127.0.0.1", 0)
    try:
        a = HeldObject(100, 1, 0.0, (1.0, 0.0, 0.45), (0.0, 0.0, 0.0, 1.0))
        b = HeldObject(100, 2, 0.0, (1.02, 0.0, 0.45), (0.0, 0.0, 0.0, -1.0))  # same rotation
        for h in (a, b):
            inbox.sock.sendto(encode_held(h), inbox.sock.getsockname())
        deadline = time.monotonic() + 5.0
        while inbox.received < 2 and time.monotonic() < deadline:
            inbox.drain()
        p, q = world.MOCAP_TRANSFORM.apply(*inbox.latest[100])
        assert p == pytest.approx((1.01, 0.0, 0.45), abs=1e-9)
        assert abs(q[3]) == pytest.approx(1.0)
    finally:
        inbox.sock.close()


def test_children_log_nothing_until_t0_then_time_from_it(tmp_path: Path) -> None:
    origin = TimeOrigin(tmp_path / "t0.json", check_every=2)
    assert origin.relative(100.0) is None  # the parent has not written t0 yet
    write_origin(tmp_path / "t0.json", 99.5)
    assert origin.relative(100.1) is None  # looked only every 2nd call
    assert origin.relative(100.25) == pytest.approx(0.75)
    assert TimeOrigin(None).relative(7.0) == 0.0  # standalone: from the first sample
    spec = PartSpec("rid", ("a", "b"), tmp_path / "x.rrd", "127.0.0.1:9876", None, None, True)
    assert PartSpec.from_json(json.loads(json.dumps(spec.as_json()))) == spec
    assert part_path(Path("out/demo.rrd"), "coordinator") == Path("out/demo-coordinator.rrd")
