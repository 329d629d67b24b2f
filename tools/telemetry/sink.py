"""The telemetry sink: control loops never block, one consumer thread writes.

A producer call builds a record and appends it to a bounded deque under a lock held for
a few hundred nanoseconds; when the deque is full the record is dropped and counted. The
consumer thread drains the deque, keeps the decimated series for the PNG plot and writes
to Rerun. :meth:`Telemetry.close` flushes, writes the plot, joins, and never raises.

The consumer gives the GIL away (``time.sleep(0)``) after at most 0.2 ms of work, so a
control thread waiting for the interpreter waits about that long, not a whole switch
interval (5 ms by default: measured, an unyielding Python consumer delays a 250 Hz loop's
wake-ups by ~5 ms). Shapes and series are sent to Rerun in column batches.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path

import rerun as rr

from youbot_hil.common.errors import ConfigError
from youbot_hil.tools.telemetry import paths
from youbot_hil.tools.telemetry.api import LEVELS, TelemetryStats, _Api
from youbot_hil.tools.telemetry.blueprint import build_blueprint
from youbot_hil.tools.telemetry.outputs import TelemetryOutputs, open_stream
from youbot_hil.tools.telemetry.plot import write_plot
from youbot_hil.tools.telemetry.records import (
    Goal,
    ObjectPose,
    ObstacleSet,
    Record,
    RobotState,
    ScalarRows,
    TextEvent,
    VectorRow,
)
from youbot_hil.tools.telemetry.series import SeriesStore
from youbot_hil.tools.telemetry.writer import RerunWriter

log = logging.getLogger(__name__)

_STOP = object()
_SEND_PERIOD = 0.25  # [s] wall time: buffered series go out at least this often when idle
_YIELD_EVERY = 2e-4  # [s] the longest the consumer runs before giving the GIL away
_LOGGED_ERRORS = 5  # log the first few consumer errors in full, then only count them


class _Call:
    """A control item: run ``fn`` on the consumer thread, then set ``done``."""

    __slots__ = ("done", "fn", "ok")

    def __init__(self, fn: Callable[[], None]) -> None:
        self.fn = fn
        self.done = threading.Event()
        self.ok = False


class Telemetry(_Api):
    """Non-blocking telemetry to Rerun and a PNG plot (see the package docstring).

    Args:
        application_id: Rerun application id (e.g. ``youbot-hil-demo``).
        outputs: where to write; with no Rerun output only the plot series are kept.
        agents: agent names known up front (one non-cooperative panel each); agents seen
            later get their panel when they first appear.
        queue_size: the most records waiting; beyond it records are dropped and counted.
        max_samples: the most samples kept in memory per series for the plot.
        batch_rows: series samples per Rerun ``send_columns`` call.
        robot_period: minimum simulated time between two drawings of one robot [s].
        recording_id: Rerun recording id (default: a fresh UUID).
        close_timeout: how long :meth:`close` waits for the consumer [s].
        poll_interval: consumer sleep when the queue is empty [s].
    """

    def __init__(
        self,
        application_id: str,
        outputs: TelemetryOutputs,
        *,
        agents: Sequence[str] = (),
        queue_size: int = 65536,
        max_samples: int = 4000,
        batch_rows: int = 512,
        robot_period: float = 0.02,
        recording_id: str | None = None,
        close_timeout: float = 10.0,
        poll_interval: float = 0.005,
    ) -> None:
        if queue_size < 1:
            raise ConfigError(f"telemetry queue_size must be >= 1, got {queue_size}")
        self.outputs = outputs
        self.application_id = application_id
        self._agents: list[str] = [paths.check_name(a, "agent") for a in agents]
        self._capacity = queue_size
        self._robot_period = float(robot_period)
        self._close_timeout = close_timeout
        self._poll = poll_interval
        self._queue: deque[object] = deque()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closed = False
        self._logged = self._dropped = self._written = self._errors = self._decimated = 0
        self._last_error: str | None = None
        self._robot_last: dict[str, float] = {}
        self._known_paths: set[str] = set()
        self._store = SeriesStore(max_samples)
        self._rec: rr.RecordingStream | None = None
        self._writer: RerunWriter | None = None
        if outputs.uses_rerun:
            self._rec = open_stream(
                application_id, outputs, build_blueprint(tuple(self._agents)), recording_id
            )
            self._writer = RerunWriter(self._rec, batch_rows)
        self._thread = threading.Thread(
            target=self._run, name=f"telemetry-{application_id}", daemon=True
        )
        self._thread.start()

    @property
    def consumer_thread_id(self) -> int | None:
        """The consumer thread's OS id (``threading.Thread.native_id``), e.g. to give it a
        real-time priority (``youbot_hil.common.threads.follow_fifo``)."""
        return self._thread.native_id

    # --- producer side -------------------------------------------------------------------
    def _put(self, item: Record) -> bool:
        with self._lock:
            if self._closed or len(self._queue) >= self._capacity:
                self._dropped += 1
                return False
            self._queue.append(item)
            self._logged += 1
        return True

    def _robot_due(self, agent: str, t: float) -> bool:
        with self._lock:
            last = self._robot_last.get(agent)
            if last is not None and 0.0 <= t - last < self._robot_period - 1e-9:
                self._decimated += 1
                return False
            self._robot_last[agent] = t
        return True

    @property
    def stats(self) -> TelemetryStats:
        """The counters now (a snapshot)."""
        with self._lock:
            return TelemetryStats(
                logged=self._logged,
                dropped=self._dropped,
                written=self._written,
                errors=self._errors,
                decimated=self._decimated,
                queued=len(self._queue),
                last_error=self._last_error,
            )

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has been called."""
        return self._closed

    def flush(self, timeout: float | None = 10.0) -> bool:
        """Wait until every record queued so far is written and the Rerun outputs are
        flushed. Not for a control tick: lockstep runs may call it between ticks for a
        complete recording. Returns False on timeout, on an error, or when closed."""
        return self._call(self._flush_outputs, timeout)

    def write_plot(self, path: Path, timeout: float | None = 30.0) -> bool:
        """Write the PNG of the series kept so far (after everything queued before it)."""
        return self._call(lambda: self._plot(path), timeout)

    def _call(self, fn: Callable[[], None], timeout: float | None) -> bool:
        call = _Call(fn)
        with self._lock:
            if self._closed:
                return False
            self._queue.append(call)
        self._wake.set()
        return call.done.wait(timeout) and call.ok

    def close(self) -> None:
        """Flush, write the plot (if asked), close the Rerun outputs, join. Never raises;
        idempotent. Records logged after close are dropped and counted."""
        try:
            with self._lock:
                if self._closed:
                    return
                self._closed = True
                self._queue.append(_STOP)
            self._wake.set()
            self._thread.join(self._close_timeout)
            if self._thread.is_alive():
                log.warning(
                    "telemetry %s: consumer still busy after %.1f s; %d records left unwritten",
                    self.application_id,
                    self._close_timeout,
                    len(self._queue),
                )
        except BaseException as exc:  # close() is called from finally blocks: never raise
            log.warning("telemetry %s: close failed: %r", self.application_id, exc)

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- consumer side ---------------------------------------------------------------------
    def _pop(self) -> object | None:
        with self._lock:
            return self._queue.popleft() if self._queue else None

    def _run(self) -> None:
        last_send = time.monotonic()
        last_yield = time.perf_counter()
        try:
            while True:
                item = self._pop()
                if item is None:
                    if self._writer is not None and time.monotonic() - last_send > _SEND_PERIOD:
                        self._guard(self._writer.flush, "send")
                        last_send = time.monotonic()
                    self._wake.wait(self._poll)
                    self._wake.clear()
                    continue
                if item is _STOP:
                    break
                if isinstance(item, _Call):
                    item.ok = self._guard(item.fn, "request")
                    item.done.set()
                    continue
                if self._guard(lambda it=item: self._handle(it), "record"):  # type: ignore[misc]
                    with self._lock:
                        self._written += 1
                if time.perf_counter() - last_yield > _YIELD_EVERY:
                    time.sleep(0)  # hand the GIL to a waiting control thread
                    last_yield = time.perf_counter()
        finally:
            self._finish()

    def _guard(self, fn: Callable[[], None], what: str) -> bool:
        try:
            fn()
        except Exception as exc:
            with self._lock:
                self._errors += 1
                self._last_error = f"{what}: {exc!r}"
                count = self._errors
            if count <= _LOGGED_ERRORS:
                log.warning("telemetry %s: %s failed: %r", self.application_id, what, exc)
            return False
        return True

    def _finish(self) -> None:
        if self.outputs.plot is not None:
            self._guard(lambda: self._plot(self.outputs.plot), "plot")  # type: ignore[arg-type]
        self._guard(self._flush_outputs, "flush")
        if self._rec is not None:
            self._guard(self._rec.disconnect, "disconnect")
        with self._lock:  # anything queued behind the stop is never written
            for item in self._queue:
                if isinstance(item, _Call):
                    item.done.set()
            self._queue.clear()

    def _flush_outputs(self) -> None:
        if self._writer is not None:
            self._writer.flush()
        if self._rec is not None:
            self._rec.flush(timeout_sec=self._close_timeout)

    def _plot(self, path: Path) -> None:
        write_plot(self._store, Path(path), title=self.application_id)

    def _handle(self, item: object) -> None:
        if isinstance(item, ScalarRows):
            for path, value in item.rows:
                self._series(path, item.t, (float(value),), (path.rsplit("/", 1)[-1],))
        elif isinstance(item, VectorRow):
            labels = item.labels or _default_labels(item.path, len(item.values))
            if len(labels) != len(item.values):
                raise ConfigError(f"{item.path}: {len(item.values)} values, labels {labels}")
            self._series(item.path, item.t, tuple(float(v) for v in item.values), labels)
        elif isinstance(item, RobotState):
            self._agent(item.agent)
            if self._writer is not None:
                self._writer.robot(item)
        else:
            self._scene(item)

    def _scene(self, item: object) -> None:
        if isinstance(item, TextEvent) and item.level not in LEVELS:
            raise ConfigError(f"text event level {item.level!r}; valid: {LEVELS}")
        w = self._writer
        if w is None:
            return
        if isinstance(item, ObjectPose):
            w.object_pose(item)
        elif isinstance(item, ObstacleSet):
            w.obstacles(item)
        elif isinstance(item, Goal):
            w.goal(item)
        elif isinstance(item, TextEvent):
            w.text(item)
        else:
            raise ConfigError(f"telemetry: unknown record {item!r}")

    def _series(
        self, path: str, t: float, values: tuple[float, ...], labels: tuple[str, ...]
    ) -> None:
        if path not in self._known_paths:
            paths.check_path(path)
            self._known_paths.add(path)
            prefix = paths.NONCOOP_VELOCITY + "/"
            if path.startswith(prefix):
                self._agent(path[len(prefix) :])
        self._store.add(path, float(t), values, labels)
        if self._writer is not None:
            self._writer.series(path, float(t), values, labels)

    def _agent(self, name: str) -> None:
        if name in self._agents:
            return
        self._agents.append(paths.check_name(name, "agent"))
        if self._rec is not None:
            self._rec.send_blueprint(build_blueprint(tuple(self._agents)))


def _default_labels(path: str, n: int) -> tuple[str, ...]:
    return (path.rsplit("/", 1)[-1],) if n == 1 else tuple(str(i) for i in range(n))
