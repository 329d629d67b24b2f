"""Telemetry sink: .rrd read back, bounded queue drops, close() never raises, PNG, NullTelemetry."""

from __future__ import annotations

import argparse
import socket
import struct
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rerun.chunk import RrdReader

from youbot_hil.common.errors import ConfigError
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.tools.telemetry import (
    NullTelemetry,
    Obstacle,
    Telemetry,
    TelemetryOutputs,
    add_rerun_arguments,
    paths,
    telemetry_from_args,
)
from youbot_hil.tools.telemetry.geometry import RobotDrawer, z_to
from youbot_hil.tools.telemetry.outputs import grpc_url
from youbot_hil.tools.telemetry.series import SeriesStore

READY = (2.95, 1.0, -2.0, 2.4, 2.92)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def temporal_rows(path: Path) -> dict[str, int]:
    """Rows per entity path of the non-static chunks of the (first) recording in ``path``."""
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def static_paths(path: Path) -> set[str]:
    return {c.entity_path for c in RrdReader(path).stream() if c.is_static}


def scalar_values(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim_time [s], scalars (n, k)) of one entity, sorted by time."""
    times, values = [], []
    for chunk in RrdReader(path).stream().filter(content=entity):
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        sim_time = batch.column(batch.schema.get_field_index("sim_time")).cast("int64")
        times += [ns / 1e9 for ns in sim_time.to_pylist()]
        values += batch.column(batch.schema.get_field_index("Scalars:scalars")).to_pylist()
    order = np.argsort(times, kind="stable")
    return np.array(times)[order], np.array(values, dtype=float)[order]


def log_scene(tel: Telemetry | NullTelemetry, n: int) -> None:
    """A short two-agent run: n samples 0.02 s apart of every Fig. 7 series."""
    tel.obstacles([Obstacle((1.5, 0.3, 0.0), 0.25)])
    tel.goal((3.0, -0.5, 0.4))
    for k in range(n):
        t = 0.02 * k
        xd = np.array([0.1, -0.05, 0.0, 0.0, 0.0, 0.01 * k])
        tel.desired_velocity(t, xd)
        tel.cooperative_velocity(t, 0.9 * xd)
        tel.noncooperative_velocity(t, "a", xd + 0.01)
        tel.noncooperative_velocity(t, "b", xd)
        tel.avoidance(t, "a", min(1.0, 0.05 * k), 0.02)
        tel.avoidance(t, "b", 0.0, 0.0)
        tel.weights(t, {"b": 1.0, "a": 3.0})  # logged in sorted agent order
        tel.loop_timing(t, "a_base", 1e-3, k // 10)
        tel.scalars(t, {"ts/misc/battery_v": 24.0, "ts/misc/can_frames": float(k)})
        tel.robot(t, "a", (0.1 * t, 0.5, 0.0), READY, 0.01)
        tel.robot(t, "b", (0.1 * t, -0.5, 0.1), READY, 0.01)
        tel.object_pose(t, (0.1 * t + 0.4, 0.0, 0.6), (0.0, 0.0, 0.0, 1.0))
    tel.text_event(0.5, "ERROR", "agent b: lost coordinator")


# --- .rrd --------------------------------------------------------------------------------
def test_rrd_has_every_entity_and_every_scalar_row(tmp_path: Path) -> None:
    rrd = tmp_path / "run.rrd"
    n = 60
    with Telemetry("test-rrd", TelemetryOutputs(save=rrd), agents=("a", "b")) as tel:
        log_scene(tel, n)
    stats = tel.stats
    assert stats.dropped == 0 and stats.errors == 0
    assert stats.written == stats.logged > 0
    assert rrd.is_file() and rrd.stat().st_size > 1000

    reader = RrdReader(rrd)
    assert [r.application_id for r in reader.recordings()] == ["test-rrd"]
    assert reader.blueprints(), "the blueprint is stored in the file"
    rows = temporal_rows(rrd)
    series = [
        "/ts/object/desired_velocity",
        "/ts/object/cooperative_velocity",
        "/ts/noncoop_velocity/a",
        "/ts/noncoop_velocity/b",
        "/ts/avoidance/activation/a",
        "/ts/avoidance/reference_rate/b",
        "/ts/coordinator/weights",
        "/ts/timing/step_time/a_base",
        "/ts/timing/deadline_misses/a_base",
        "/ts/misc/battery_v",
        "/ts/misc/can_frames",
        "/world/object",
    ]
    for entity in series:
        assert rows.get(entity) == n, (entity, rows.get(entity))
    # robot drawn at most every robot_period = 0.02 s: every sample here
    for agent in ("a", "b"):
        for part in ("base", "links", "joints", "gripper"):
            assert rows[f"/world/robots/{agent}/{part}"] == n
    assert rows["/events"] == 1
    assert {"/world", "/world/obstacles", "/world/goal"} <= static_paths(rrd)
    # sizes and colours of the robots are static, poses temporal
    assert {f"/world/robots/{a}/{p}" for a in "ab" for p in ("base", "links")} <= static_paths(rrd)

    times, values = scalar_values(rrd, "/ts/object/desired_velocity")
    assert values.shape == (n, 6)
    np.testing.assert_allclose(times, 0.02 * np.arange(n), atol=1e-9)
    np.testing.assert_allclose(values[:, 5], 0.01 * np.arange(n))
    _, w = scalar_values(rrd, "/ts/coordinator/weights")
    np.testing.assert_allclose(w, np.tile([0.75, 0.25], (n, 1)))


def test_two_sinks_in_one_process_keep_their_own_data(tmp_path: Path) -> None:
    one, two = tmp_path / "one.rrd", tmp_path / "two.rrd"
    t1 = Telemetry("sink-one", TelemetryOutputs(save=one))
    t2 = Telemetry("sink-two", TelemetryOutputs(save=two))
    for k in range(20):
        t1.scalars(0.1 * k, {"ts/misc/one": 1.0})
        t2.scalars(0.1 * k, {"ts/misc/two": 2.0})
    t1.close()
    t2.close()
    assert temporal_rows(one) == {"/ts/misc/one": 20}
    assert temporal_rows(two) == {"/ts/misc/two": 20}
    assert RrdReader(one).recordings()[0].application_id == "sink-one"


def test_same_samples_give_the_same_data(tmp_path: Path) -> None:
    files = [tmp_path / "r1.rrd", tmp_path / "r2.rrd"]
    for f in files:
        with Telemetry("det", TelemetryOutputs(save=f), batch_rows=7) as tel:
            log_scene(tel, 25)
    a = scalar_values(files[0], "/ts/noncoop_velocity/a")
    b = scalar_values(files[1], "/ts/noncoop_velocity/a")
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert temporal_rows(files[0]) == temporal_rows(files[1])


def test_robot_samples_are_decimated_by_sim_time(tmp_path: Path) -> None:
    rrd = tmp_path / "dec.rrd"
    with Telemetry("dec", TelemetryOutputs(save=rrd), robot_period=0.1) as tel:
        drawn = sum(tel.robot(0.004 * k, "a", (0.0, 0.0, 0.0), READY) for k in range(250))
    assert drawn == 10  # t = 0, 0.1, ..., 0.9 of 0 .. 0.996 s
    assert tel.stats.decimated == 240
    assert temporal_rows(rrd)["/world/robots/a/base"] == 10


def test_late_agent_gets_a_panel_and_its_rows(tmp_path: Path) -> None:
    rrd = tmp_path / "late.rrd"
    with Telemetry("late", TelemetryOutputs(save=rrd), agents=("a",)) as tel:
        for k in range(5):
            tel.noncooperative_velocity(0.02 * k, "c", np.zeros(6))
    assert temporal_rows(rrd)["/ts/noncoop_velocity/c"] == 5
    assert len(RrdReader(rrd).blueprints()) >= 1


# --- queue -------------------------------------------------------------------------------
def test_full_queue_drops_and_counts_instead_of_blocking() -> None:
    gate = threading.Event()
    tel = Telemetry("slow", TelemetryOutputs(), queue_size=10)
    original = tel._handle

    def slow(item: object) -> None:
        gate.wait(30.0)  # the consumer is stuck until the test opens the gate
        original(item)

    tel._handle = slow  # type: ignore[method-assign]
    accepted = [tel.scalars(0.01 * k, {"ts/misc/x": float(k)}) for k in range(200)]
    stats = tel.stats
    assert stats.logged + stats.dropped == 200
    assert stats.logged == sum(accepted)
    assert 10 <= stats.logged <= 11  # the queue, plus at most the one the consumer holds
    assert stats.dropped >= 189
    gate.set()
    assert tel.flush(timeout=30.0)
    assert tel.stats.written == stats.logged
    tel.close()
    assert not tel.scalars(9.0, {"ts/misc/x": 1.0})  # after close: dropped, counted
    assert tel.stats.dropped == stats.dropped + 1


# --- errors --------------------------------------------------------------------------------
def test_close_never_raises_after_bad_samples_and_a_failing_plot(tmp_path: Path) -> None:
    bad_plot = tmp_path / "a_directory.png"
    bad_plot.mkdir()
    tel = Telemetry("bad", TelemetryOutputs(save=tmp_path / "bad.rrd", plot=bad_plot))
    assert tel.vector(0.0, "ts/misc/v", [1.0, 2.0], labels=["only-one"])  # accepted, fails later
    assert tel.robot(0.0, "a", (0.0, 0.0, 0.0), (1.0, 2.0))  # 2 arm angles: model error
    assert tel.robot(1.0, "a", (0.0, float("nan"), 0.0), READY)  # NaN pose: model error
    assert tel.scalars(0.0, {"bad path/with space": 1.0})
    assert tel.text_event(0.0, "LOUD", "no such level")
    assert tel.scalars(0.0, {"ts/misc/ok": 1.0})
    tel.close()
    tel.close()  # idempotent
    stats = tel.stats
    assert stats.errors >= 6  # 5 records + the plot
    assert stats.written == stats.logged - 5
    assert stats.last_error is not None
    assert temporal_rows(tmp_path / "bad.rrd") == {"/ts/misc/ok": 1}


def test_close_never_raises_when_the_consumer_always_fails() -> None:
    tel = Telemetry("fail", TelemetryOutputs())

    def boom(item: object) -> None:
        raise RuntimeError("writer broke")

    tel._handle = boom  # type: ignore[method-assign]
    for k in range(20):
        tel.scalars(float(k), {"ts/misc/x": 1.0})
    assert tel.flush(timeout=30.0)
    tel.close()
    assert tel.stats.errors == 20
    assert tel.stats.written == 0


def test_static_scene_calls_validate() -> None:
    tel = NullTelemetry()
    with pytest.raises(ConfigError):
        tel.obstacles([Obstacle((0.0, 0.0, 0.0), -1.0)])
    with pytest.raises(ConfigError):
        tel.goal((1.0, float("nan"), 0.0))
    with pytest.raises(ConfigError):
        Telemetry("x", TelemetryOutputs(), agents=("a/b",))


# --- PNG ----------------------------------------------------------------------------------
def test_plot_is_a_png_of_the_panels(tmp_path: Path) -> None:
    png = tmp_path / "fig7.png"
    with Telemetry("plot", TelemetryOutputs(plot=png), max_samples=16) as tel:
        log_scene(tel, 100)
    data = png.read_bytes()
    assert data[:8] == PNG_MAGIC
    width, height = struct.unpack(">II", data[16:24])  # IHDR
    assert 1000 <= width <= 4000 and 600 <= height <= 4000
    assert len(data) > 20_000  # not a blank image
    assert tel.stats.errors == 0


def test_write_plot_on_request(tmp_path: Path) -> None:
    with Telemetry("plot2", TelemetryOutputs()) as tel:
        log_scene(tel, 10)
        assert tel.write_plot(tmp_path / "now.png")
    assert (tmp_path / "now.png").read_bytes()[:8] == PNG_MAGIC


# --- series store -----------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 3000), cap=st.integers(2, 64))
def test_series_store_is_bounded_and_evenly_decimated(n: int, cap: int) -> None:
    store = SeriesStore(cap)
    for k in range(n):
        store.add("ts/x", float(k), (float(k),), ("x",))
    if n == 0:
        assert store.paths() == []
        return
    s = store.series["ts/x"]
    assert len(s.times) < cap
    kept = np.array(s.times)
    assert kept[0] == 0.0
    assert np.all(kept % s.stride == 0)
    # every sample index that is a multiple of the stride is kept: even spread, no gaps
    np.testing.assert_array_equal(kept, np.arange(0, n, s.stride))


# --- geometry ------------------------------------------------------------------------------
unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(x=unit, y=unit, z=unit)
def test_z_to_turns_z_onto_the_direction(x: float, y: float, z: float) -> None:
    d = np.array([x, y, z])
    if np.linalg.norm(d) < 1e-3:
        return
    qx, qy, qz, qw = z_to(d)
    rot = pin.Quaternion(qw, qx, qy, qz).toRotationMatrix()
    np.testing.assert_allclose(rot @ [0.0, 0.0, 1.0], d / np.linalg.norm(d), atol=1e-9)


def test_capsules_join_the_model_joint_frames() -> None:
    drawer = RobotDrawer()
    shape = drawer.shape((1.0, 2.0, 0.7), READY, 0.02)
    ref = YoubotModel()
    ref.update(np.array([*READY, 1.0, 2.0, 0.7]))
    caps = shape.links
    ends = []
    for start, length, (qx, qy, qz, qw) in zip(
        caps.translations, caps.lengths, caps.quaternions, strict=True
    ):
        rot = pin.Quaternion(qw, qx, qy, qz).toRotationMatrix()
        ends.append(start + rot @ [0.0, 0.0, length])
    np.testing.assert_allclose(caps.translations[1:], ref.joint_positions(), atol=1e-9)
    np.testing.assert_allclose(ends[:-1], ref.joint_positions(), atol=1e-9)
    np.testing.assert_allclose(ends[-1], ref.frame_placement("tool_link").translation, atol=1e-9)
    np.testing.assert_allclose(shape.base.centers[0], [1.0, 2.0, 0.084], atol=1e-12)
    fingers = shape.gripper.centers[1:]
    assert np.linalg.norm(fingers[0] - fingers[1]) == pytest.approx(0.02 + 0.01)


# --- NullTelemetry and CLI helpers -----------------------------------------------------------
def test_null_telemetry_accepts_everything_and_does_nothing() -> None:
    tel = NullTelemetry()
    log_scene(tel, 3)
    assert not tel.vector(0.0, "ts/misc/v", [1.0])
    assert tel.flush()
    tel.close()
    tel.close()
    assert tel.stats.logged == tel.stats.dropped == tel.stats.written == 0


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_rerun_arguments(parser)
    return parser.parse_args(argv)


def test_telemetry_from_args(tmp_path: Path) -> None:
    assert isinstance(telemetry_from_args(parse([]), "app"), NullTelemetry)
    rrd, png = tmp_path / "sub" / "x.rrd", tmp_path / "x.png"
    tel = telemetry_from_args(parse(["--rerun-save", str(rrd), "--plot", str(png)]), "app")
    assert isinstance(tel, Telemetry)
    tel.desired_velocity(0.0, np.zeros(6))
    tel.close()
    assert rrd.is_file() and png.is_file()
    default = tmp_path / "default.rrd"
    tel = telemetry_from_args(parse([]), "app", default_save=default)
    assert isinstance(tel, Telemetry)
    tel.close()
    assert default.is_file()


def test_spawn_without_a_display_fails_clearly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="no display"):
        telemetry_from_args(parse(["--rerun-spawn"]), "app")


def test_connect_to_a_closed_port_fails_clearly() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # nothing listens on ``port`` any more
    with pytest.raises(ConfigError, match="no Rerun viewer is listening"):
        telemetry_from_args(parse(["--rerun-connect", f"127.0.0.1:{port}"]), "app")


def test_connect_addresses() -> None:
    assert grpc_url("127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert grpc_url("9000") == "rerun+http://127.0.0.1:9000/proxy"
    assert grpc_url("[::1]:9000") == "rerun+http://[::1]:9000/proxy"
    assert grpc_url("rerun+http://10.0.0.2:9876/proxy") == "rerun+http://10.0.0.2:9876/proxy"
    for bad in ("host:", "host:port", "127.0.0.1:70000", ""):
        with pytest.raises(ConfigError):
            grpc_url(bad)


def test_panels_cover_every_fig7_path() -> None:
    agents = ("a", "b")
    panel_list = paths.panels(agents)
    for path in (
        paths.DESIRED_VELOCITY,
        paths.COOPERATIVE_VELOCITY,
        paths.noncoop_path("b"),
        paths.activation_path("a"),
        paths.reference_rate_path("a"),
        paths.WEIGHTS,
        paths.step_time_path("a_arm"),
        paths.misses_path("a_arm"),
    ):
        assert sum(p.matches(path) for p in panel_list) == 1, path
