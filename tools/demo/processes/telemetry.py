"""Telemetry of ``youbot-hil demo --processes``: one Rerun recording written by many processes.

The parent picks one recording id. Every process (the parent, the coordinator, each agent)
logs its own part through :class:`youbot_hil.tools.telemetry.Telemetry` under that id, so a viewer
at ``--rerun-connect`` merges the streams into one recording, and with ``--rerun-save PATH``
each process writes ``PATH`` with its name as a suffix (``demo-coordinator.rrd``,
``demo-a.rrd``, ...) which the parent merges into ``PATH`` with ``rerun rrd merge`` after
the run (the parts are removed once merged; kept, with the command to open them together,
if the merge fails).

Time: ``sim_time`` [s] is the wall (monotonic) clock minus the run's t0 (every agent
running), which the parent writes to a small file once it knows it; a child logs nothing
until it has read t0 (:class:`TimeOrigin`, a stat every few ticks, never a wait). At exit a
child dumps its counters and, for ``--plot``, its in-memory series as JSON; the parent draws
the PNG from all of them with tools/telemetry/plot.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from youbot_hil.tools.telemetry import Telemetry, TelemetryOutputs
from youbot_hil.tools.telemetry.outputs import DEFAULT_VIEWER_PORT
from youbot_hil.tools.telemetry.plot import write_plot
from youbot_hil.tools.telemetry.series import Series, SeriesStore

APPLICATION_ID = "youbot-hil-demo"  # the lockstep demo's, so both open the same way
ORIGIN_CHECK_EVERY = 10  # calls between two looks for the t0 file
MERGE_TIMEOUT_S = 120.0
ROBOT_PERIOD_S = 0.015  # [s] draw every base tick (50 Hz) despite wall-clock jitter


@dataclass(frozen=True)
class PartSpec:
    """What one process logs and where (JSON-ready through :meth:`as_json`).

    Attributes:
        recording_id: the shared Rerun recording id.
        agents: every agent name (the blueprint gets a panel for each).
        save: this process's part (.rrd), or None.
        connect: a viewer address to stream to, or None.
        origin_file: the parent's t0 file (None: t0 = this process's first sample).
        dump: where to write counters and series at exit, or None.
        series: include the in-memory series in the dump (for the parent's PNG).
    """

    recording_id: str | None
    agents: tuple[str, ...] = ()
    save: Path | None = None
    connect: str | None = None
    origin_file: Path | None = None
    dump: Path | None = None
    series: bool = False

    def as_json(self) -> dict[str, Any]:
        """The spec as a JSON object."""
        doc = asdict(self)
        for key in ("save", "origin_file", "dump"):
            doc[key] = None if doc[key] is None else str(doc[key])
        doc["agents"] = list(self.agents)
        return doc

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> PartSpec:
        """The inverse of :meth:`as_json`."""

        def path(key: str) -> Path | None:
            value = doc.get(key)
            return None if value is None else Path(str(value))

        return cls(
            recording_id=doc.get("recording_id"),
            agents=tuple(str(a) for a in doc.get("agents", ())),
            save=path("save"),
            connect=doc.get("connect"),
            origin_file=path("origin_file"),
            dump=path("dump"),
            series=bool(doc.get("series", False)),
        )


class TimeOrigin:
    """The run's t0 [s, monotonic], read from ``path`` once the parent has written it.

    Without a path, t0 is the first time asked about. :meth:`relative` never waits: until t0
    is known it returns None (looking at the file only every ``check_every`` calls).
    """

    def __init__(self, path: Path | None, check_every: int = ORIGIN_CHECK_EVERY) -> None:
        self.path = path
        self.check_every = max(1, check_every)
        self.t0: float | None = None
        self._calls = 0

    def relative(self, t: float) -> float | None:
        """``t - t0`` [s], or None while t0 is unknown."""
        if self.t0 is None:
            if self.path is None:
                self.t0 = t
            else:
                self._calls += 1
                if (self._calls - 1) % self.check_every:
                    return None
                self.t0 = read_origin(self.path)
                if self.t0 is None:
                    return None
        return t - self.t0


def read_origin(path: Path) -> float | None:
    """t0 [s] from the parent's file, or None if not there (yet)."""
    try:
        return float(json.loads(path.read_text(encoding="utf-8"))["t0"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_origin(path: Path, t0: float) -> None:
    """Write t0 [s, monotonic] atomically (children poll for it)."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"t0": t0}), encoding="utf-8")
    tmp.replace(path)


class PartTelemetry:
    """One process's sink, its time origin and its dump at exit.

    Args:
        spec: outputs and ids (see :class:`PartSpec`).
        plot: a PNG this process writes itself at close (standalone use), or None.
        spawn: spawn a viewer (standalone use).
    """

    def __init__(self, spec: PartSpec, plot: Path | None = None, spawn: bool = False) -> None:
        self.spec = spec
        outputs = TelemetryOutputs(save=spec.save, spawn=spawn, connect=spec.connect, plot=plot)
        self.tel = Telemetry(
            APPLICATION_ID,
            outputs,
            agents=spec.agents,
            recording_id=spec.recording_id,
            robot_period=ROBOT_PERIOD_S,
        )
        self.origin = TimeOrigin(spec.origin_file)

    def time(self, t: float) -> float | None:
        """``sim_time`` [s] of a clock time ``t`` [s], or None while t0 is unknown."""
        return self.origin.relative(t)

    def close(self) -> None:
        """Close the sink (flush, write), then write the dump. Never raises."""
        self.tel.close()
        if self.spec.dump is None:
            return
        doc: dict[str, Any] = {"stats": asdict(self.tel.stats), "t0": self.origin.t0}
        if self.spec.series:
            # the sink keeps the decimated series for its own PNG; the parent draws them
            store: SeriesStore = self.tel._store
            doc["series"] = {
                p: {"labels": list(s.labels), "times": s.times, "values": s.values}
                for p, s in store.series.items()
            }
        try:
            tmp = self.spec.dump.with_suffix(".tmp")
            tmp.write_text(json.dumps(doc), encoding="utf-8")
            tmp.replace(self.spec.dump)
        except OSError as exc:
            print(f"telemetry dump {self.spec.dump}: {exc}", file=sys.stderr)


# --- the parent's side -----------------------------------------------------------------------
def part_path(save: Path, name: str) -> Path:
    """``demo.rrd`` -> ``demo-{name}.rrd`` next to it."""
    return save.with_name(f"{save.stem}-{name}{save.suffix or '.rrd'}")


def viewer_address(outputs: TelemetryOutputs) -> str | None:
    """Where the children stream: ``--rerun-connect``, or the viewer the parent spawned."""
    if outputs.connect is not None:
        return outputs.connect
    return f"127.0.0.1:{outputs.spawn_port or DEFAULT_VIEWER_PORT}" if outputs.spawn else None


def read_dump(path: Path) -> dict[str, Any] | None:
    """A child's dump, or None (a killed process wrote none)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def process_stats(dump: Mapping[str, Any] | None) -> dict[str, Any]:
    """One process's counters for the results (``missing`` when it wrote no dump)."""
    if dump is None:
        return {"missing": True}
    stats = dump.get("stats", {})
    keys = ("logged", "dropped", "written", "errors", "decimated")
    return {k: int(stats.get(k, 0)) for k in keys} | {"last_error": stats.get("last_error")}


def plot_dumps(dumps: Sequence[Mapping[str, Any] | None], path: Path) -> Path:
    """Write the Fig. 7 PNG from every child's series (tools/telemetry/plot.py)."""
    store = SeriesStore()
    for dump in dumps:
        for name, s in ((dump or {}).get("series") or {}).items():
            values = [tuple(float(x) for x in v) for v in s["values"]]
            store.series[name] = Series(tuple(s["labels"]), list(s["times"]), values)
    return write_plot(store, path, title=APPLICATION_ID)


def merge_parts(parts: Sequence[Path], out: Path) -> str | None:
    """Merge the .rrd parts into ``out`` with ``rerun rrd merge``; None on success, else why.

    The parts are removed after a successful merge."""
    present = [p for p in parts if p.exists()]
    if not present:
        return "no part was written"
    argv = [sys.executable, "-m", "rerun", "rrd", "merge", "--continue-on-error", "-o", str(out)]
    try:
        done = subprocess.run(
            [*argv, *map(str, present)], capture_output=True, timeout=MERGE_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"rerun rrd merge: {exc}"
    if done.returncode != 0 or not out.exists():
        tail = done.stderr.decode(errors="replace")[-400:]
        return f"rerun rrd merge exited with {done.returncode}: {tail}"
    for p in present:
        p.unlink(missing_ok=True)
    return None


class RunTelemetry:
    """The parent's side: the shared id, every process's spec, its own part, the end.

    The parent's own part ("demo") holds the scene (obstacles, goal, static) and the faults
    it injects as text events.

    Args:
        outputs: what the user asked for (``--rerun-save`` with the JSON default, ...).
        workdir: where the t0 file and the children's dumps go.
        agents: the agent names, in scenario order.
    """

    def __init__(self, outputs: TelemetryOutputs, workdir: Path, agents: Sequence[str]) -> None:
        self.outputs = outputs
        self.dir = workdir
        self.agents = tuple(agents)
        self.recording_id = str(uuid.uuid4())
        self.origin_file = workdir / "t0.json"
        self.tel: Telemetry | None = None
        self.info: dict[str, Any] | None = None

    @property
    def processes(self) -> tuple[str, ...]:
        """Every process that logs a part: the parent, the coordinator, each agent."""
        return ("demo", "coordinator", *self.agents)

    def part(self, name: str) -> Path | None:
        """Where process ``name`` writes its .rrd part (None without ``--rerun-save``)."""
        return None if self.outputs.save is None else part_path(self.outputs.save, name)

    def spec(self, name: str) -> PartSpec:
        """The spec of a child process."""
        return PartSpec(
            recording_id=self.recording_id,
            agents=self.agents,
            save=self.part(name),
            connect=viewer_address(self.outputs),
            origin_file=self.origin_file,
            dump=self.dir / f"telemetry-{name}.json",
            series=self.outputs.plot is not None,
        )

    def coordinator_args(self, ids: Mapping[int, str]) -> list[str]:
        """The coordinator command's telemetry options."""
        s = self.spec("coordinator")
        argv = ["--recording-id", self.recording_id, "--time-origin-file", str(self.origin_file)]
        argv += ["--telemetry-dump", str(s.dump)]
        argv += [f"--agent-name={i}={n}" for i, n in ids.items()]
        if s.save is not None:
            argv += ["--rerun-save", str(s.save)]
        if s.connect is not None:
            argv += ["--rerun-connect", s.connect]
        return argv

    def open(self, scene: Callable[[Telemetry], None]) -> None:
        """Open the parent's part (spawning the viewer if asked) and log the scene once.

        Raises ConfigError when an output cannot be opened (before any child starts)."""
        outputs = TelemetryOutputs(
            save=self.part("demo"), spawn=self.outputs.spawn, connect=self.outputs.connect
        )
        self.tel = Telemetry(
            APPLICATION_ID, outputs, agents=self.agents, recording_id=self.recording_id
        )
        scene(self.tel)

    def start(self, t0: float) -> None:
        """The run's t0 [s, monotonic] is known: tell the children."""
        write_origin(self.origin_file, t0)

    def event(self, t: float, level: str, message: str) -> None:
        """A text event of the parent at ``t`` [s since t0]."""
        if self.tel is not None:
            self.tel.text_event(t, level, message)

    def close(self) -> None:
        """Close the parent's part (never raises; idempotent)."""
        if self.tel is not None:
            self.tel.close()

    def finish(self) -> dict[str, Any]:
        """After the children exited: counters, merged recording, PNG (the results' key)."""
        if self.info is not None:
            return self.info
        self.close()
        dumps = {n: read_dump(self.dir / f"telemetry-{n}.json") for n in self.processes[1:]}
        stats = {"demo": _stats_dict(self.tel)} | {n: process_stats(d) for n, d in dumps.items()}
        info: dict[str, Any] = {
            "recording_id": self.recording_id,
            "logged": sum(int(s.get("logged", 0)) for s in stats.values()),
            "dropped": sum(int(s.get("dropped", 0)) for s in stats.values()),
            "errors": sum(int(s.get("errors", 0)) for s in stats.values()),
            "processes": stats,
        }
        if viewer_address(self.outputs) is not None:
            info["connect"] = viewer_address(self.outputs)
        if self.outputs.save is not None:
            info |= self._merge(self.outputs.save)
        if self.outputs.plot is not None:
            try:
                info["plot"] = str(plot_dumps(list(dumps.values()), self.outputs.plot))
            except Exception as exc:  # matplotlib raises many kinds; the run's results stand
                info["plot_error"] = repr(exc)
        self.info = info
        return info

    def _merge(self, save: Path) -> dict[str, Any]:
        parts = [p for p in (self.part(n) for n in self.processes) if p is not None]
        written = [n for n in self.processes if (p := self.part(n)) is not None and p.exists()]
        why = merge_parts(parts, save)
        if why is None:
            return {"rrd": str(save), "merged": written}
        present = [str(p) for p in parts if p.exists()]
        return {"rrd": None, "parts": present, "merge_error": why,
                "open_with": "rerun " + " ".join(present)}  # fmt: skip


def _stats_dict(tel: Telemetry | None) -> dict[str, Any]:
    return process_stats(None if tel is None else {"stats": asdict(tel.stats)})
