"""Where telemetry goes: an .rrd file, a spawned viewer, a viewer at an address, a PNG.

Opens the Rerun recording stream with its sinks; errors come out as ConfigError with the
option that caused them.
"""

from __future__ import annotations

import os
import socket
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import rerun as rr
import rerun.blueprint as rrb

from youbot_hil.common.errors import ConfigError

DEFAULT_VIEWER_PORT = 9876


@dataclass(frozen=True)
class TelemetryOutputs:
    """The outputs of one telemetry sink.

    Attributes:
        save: write a Rerun recording (.rrd) to this path.
        spawn: spawn a Rerun viewer (needs a display) and stream to it.
        connect: stream to a running viewer: ``host:port``, a port, or a ``rerun+http://`` URL.
        plot: write the Fig. 7 panels as a PNG here at close.
        spawn_port: gRPC port of the spawned viewer.
    """

    save: Path | None = None
    spawn: bool = False
    connect: str | None = None
    plot: Path | None = None
    spawn_port: int = DEFAULT_VIEWER_PORT

    @property
    def uses_rerun(self) -> bool:
        """True if any Rerun output is requested."""
        return self.save is not None or self.spawn or self.connect is not None

    @property
    def enabled(self) -> bool:
        """True if any output at all is requested."""
        return self.uses_rerun or self.plot is not None


def grpc_url(addr: str) -> str:
    """``host:port``, ``port`` or a full ``rerun+http(s)://`` URL -> the viewer's gRPC URL."""
    addr = addr.strip()
    if addr.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        return addr
    host, sep, port = addr.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", addr
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(
            f"--rerun-connect {addr!r}: expected HOST:PORT, PORT or rerun+http://HOST:PORT/proxy"
        )
    shown = f"[{host}]" if ":" in host else host
    return f"rerun+http://{shown}:{int(port)}/proxy"


def check_display() -> None:
    """Raise ConfigError if a viewer window cannot open here (no display on Linux)."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise ConfigError(
            "--rerun-spawn: no display (DISPLAY and WAYLAND_DISPLAY are unset), a viewer window "
            "cannot open here; use --rerun-save PATH and open the file with `rerun PATH`, or "
            "--rerun-connect HOST:PORT to a viewer running elsewhere"
        )


def check_listening(url: str, timeout: float = 2.0) -> None:
    """Raise ConfigError unless something accepts TCP connections at the URL's host:port
    (the SDK itself would retry silently for seconds and then drop the data)."""
    parsed = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
    if parsed.hostname is None or parsed.port is None:
        return
    try:
        socket.create_connection((parsed.hostname, parsed.port), timeout=timeout).close()
    except OSError as exc:
        raise ConfigError(
            f"--rerun-connect: no Rerun viewer is listening at {parsed.hostname}:{parsed.port} "
            f"({exc}); start one with `rerun`, or use --rerun-save PATH"
        ) from exc


def open_stream(
    application_id: str,
    outputs: TelemetryOutputs,
    blueprint: rrb.Blueprint,
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A dedicated RecordingStream connected to every requested Rerun output.

    Log time and log tick timelines are off: every sample is on ``sim_time`` only, so
    lockstep runs give the same data each time.
    """
    rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()))
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    if outputs.save is not None:
        sinks.append(_file_sink(outputs.save))
    if outputs.spawn:
        check_display()
        try:
            rec.spawn(port=outputs.spawn_port, connect=False)
        except Exception as exc:  # the SDK raises RuntimeError / OSError variants
            raise ConfigError(f"--rerun-spawn: could not start the Rerun viewer: {exc}") from exc
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{outputs.spawn_port}/proxy"))
    if outputs.connect is not None:
        url = grpc_url(outputs.connect)
        check_listening(url)
        sinks.append(rr.GrpcSink(url))
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    except Exception as exc:
        raise ConfigError(f"telemetry: could not open the Rerun outputs {outputs}: {exc}") from exc
    return rec


def _file_sink(path: Path) -> rr.FileSink:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return rr.FileSink(str(path))
    except Exception as exc:
        raise ConfigError(f"--rerun-save {path}: cannot write there: {exc}") from exc
