"""A simulated Motive: streams rigid bodies over NatNet and answers its command channel.

:class:`SimMocapServer` is pure and steppable: ``step(now)`` returns the datagrams
due by ``now`` (so it runs in lockstep on a VirtualClock), and ``handle_command``
answers a client datagram with the datagrams Motive would send back. It samples
the ground truth of its bodies at each capture (every 1/rate s), adds noise,
drops frames, and holds each packet back by the configured latency; the hi-res
stamps in each frame tell the client that latency, as Motive's do.

:class:`SimMocapSocketServer` serves it on real UDP sockets (unicast to clients
that connected and keep alive, or multicast to a group), on the wall clock.
Positions are in the MoCap frame (y-up unless you stream otherwise), metres.
"""

from __future__ import annotations

import contextlib
import logging
import math
import random
import select
import socket
import threading
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping
from dataclasses import dataclass

from youbot_hil.common.clock import Clock, WallClock
from youbot_hil.common.errors import ConfigError, MocapError, NatNetDecodeError
from youbot_hil.mocap.natnet import (
    DEFAULT_VERSION,
    ConnectRequest,
    Empty,
    FrameOfData,
    MessageId,
    ModelDefinitions,
    Request,
    RigidBody,
    RigidBodyDescription,
    ServerInfo,
    Version,
    check_version,
    decode_packet,
    encode_empty,
    encode_frame_packet,
    encode_model_definitions_packet,
    encode_response_code,
    encode_server_info,
    encode_text,
)
from youbot_hil.mocap.transform import IDENTITY, Quat, Vec3, quat_from_axis_angle, quat_multiply

log = logging.getLogger(__name__)

#: A unicast client that sent nothing for this long is forgotten [s].
CLIENT_TIMEOUT = 10.0
TIMELINE_COMMANDS = ("TimelinePlay", "TimelineStop", "SetPlaybackCurrentFrame", "LiveMode")

#: The Motive version the simulated server claims to be.
MOTIVE_VERSION = Version(3, 1, 0, 0)

PoseSource = Callable[[float], Mapping[int, tuple[Vec3, Quat]]]


@dataclass
class SimBody:
    """A simulated rigid body: ground-truth pose in the MoCap frame [m], tracked or not."""

    id: int
    name: str
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: Quat = IDENTITY
    tracked: bool = True


@dataclass(frozen=True)
class SimMocapConfig:
    """How the simulated Motive behaves.

    Attributes:
        rate_hz: capture rate [Hz].
        latency: exposure-to-transmit delay [s]; packets leave this late.
        position_noise: std of Gaussian noise per axis [m].
        orientation_noise: std of the random rotation angle [rad].
        dropout_probability: chance that a captured frame is never sent.
        seed: noise and dropout seed (runs are repeatable).
        clock_frequency: hi-res stamp ticks per second [Hz].
    """

    rate_hz: float = 120.0
    latency: float = 0.005
    position_noise: float = 0.0
    orientation_noise: float = 0.0
    dropout_probability: float = 0.0
    seed: int = 0
    natnet_version: Version = DEFAULT_VERSION
    application_name: str = "Motive"
    server_version: Version = MOTIVE_VERSION
    clock_frequency: int = 10_000_000
    mean_error: float = 0.0002

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": self.rate_hz > 0,
            "latency": self.latency >= 0,
            "position_noise": self.position_noise >= 0,
            "orientation_noise": self.orientation_noise >= 0,
            "dropout_probability": 0 <= self.dropout_probability <= 1,
            "clock_frequency": self.clock_frequency > 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not ok or not math.isfinite(value):
                raise ConfigError(f"simulated mocap: {name}={value!r} is out of range")
        try:
            check_version(self.natnet_version)
        except NatNetDecodeError as exc:
            raise ConfigError(f"simulated mocap: {exc}") from None


class SimMocapServer:
    """Steppable simulated Motive (see the module docstring).

    Args:
        bodies: the rigid bodies it tracks (ids unique).
        clock: time base of captures and latency (a VirtualClock for lockstep).
        config: rate, noise, latency, dropouts, versions.
        pose_source: optional ground truth at a capture time [s] -> {id: (position, quat)};
            bodies it leaves out keep their last pose.
    """

    def __init__(
        self,
        bodies: Iterable[SimBody],
        clock: Clock,
        config: SimMocapConfig | None = None,
        pose_source: PoseSource | None = None,
    ) -> None:
        self.config = config or SimMocapConfig()
        self.clock = clock
        self.bodies: dict[int, SimBody] = {}
        for body in bodies:
            if body.id in self.bodies:
                raise ConfigError(f"simulated mocap: rigid body id {body.id} given twice")
            self.bodies[body.id] = body
        self.pose_source = pose_source
        self.version = self.config.natnet_version
        self.frames_captured = 0
        self.frames_dropped = 0
        self.bad_commands = 0
        self.clients: dict[Hashable, float] = {}
        self._rng = random.Random(self.config.seed)
        self._start = clock.now()
        self._next_capture = self._start
        self._queue: deque[tuple[float, FrameOfData]] = deque()
        self._dropouts: list[tuple[float, float]] = []
        self._last_frame: FrameOfData | None = None

    # --- ground truth and faults -----------------------------------------------------

    def set_pose(self, body_id: int, position: Vec3, orientation: Quat = IDENTITY) -> None:
        """Set a body's ground truth in the MoCap frame: position [m], quaternion (x, y, z, w)."""
        body = self._body(body_id)
        body.position, body.orientation = position, orientation

    def set_tracked(self, body_id: int, tracked: bool) -> None:
        """Mark a body tracked or lost (lost bodies stream with tracking-valid cleared)."""
        self._body(body_id).tracked = tracked

    def drop_between(self, start: float, end: float) -> None:
        """Send no frame captured in [start, end) [s]: a MoCap dropout."""
        self._dropouts.append((start, end))

    def _body(self, body_id: int) -> SimBody:
        if body_id not in self.bodies:
            raise MocapError(
                f"simulated mocap: no rigid body {body_id}; have {sorted(self.bodies)}"
            )
        return self.bodies[body_id]

    # --- streaming -------------------------------------------------------------------

    def step(self, now: float | None = None) -> list[bytes]:
        """Capture every frame due by ``now`` [s] and return the datagrams whose send
        time (capture + latency) has come, oldest first."""
        now = self.clock.now() if now is None else now
        period = 1.0 / self.config.rate_hz
        while self._next_capture <= now + 1e-12:
            self._capture(self._next_capture)
            self.frames_captured += 1
            self._next_capture = self._start + self.frames_captured * period
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-12:
            _, frame = self._queue.popleft()
            out.append(encode_frame_packet(frame, self.version))
        return out

    def _capture(self, t: float) -> None:
        truth = self.pose_source(t) if self.pose_source is not None else {}
        for body_id, (position, orientation) in truth.items():
            if body_id in self.bodies:
                self.set_pose(body_id, position, orientation)
        frame = self._frame(self.frames_captured + 1, t)
        self._last_frame = frame
        lost = self._rng.random() < self.config.dropout_probability
        if lost or any(a <= t < b for a, b in self._dropouts):
            self.frames_dropped += 1
            return
        self._queue.append((t + self.config.latency, frame))

    def _frame(self, number: int, t: float) -> FrameOfData:
        cfg = self.config
        bodies = tuple(self._measure(b) for b in self.bodies.values())
        elapsed = t - self._start
        ticks = round(t * cfg.clock_frequency) + cfg.clock_frequency
        latency_ticks = round(cfg.latency * cfg.clock_frequency)
        seconds = math.floor(elapsed)
        return FrameOfData(
            frame_number=number,
            rigid_bodies=bodies,
            timestamp=elapsed,
            stamp_camera_mid_exposure=ticks,
            stamp_data_received=ticks + latency_ticks // 2,
            stamp_transmit=ticks + latency_ticks,
            precision_timestamp_sec=seconds,
            precision_timestamp_frac=min(round((elapsed - seconds) * 2**32), 2**32 - 1),
        )

    def _measure(self, body: SimBody) -> RigidBody:
        if not body.tracked:
            return RigidBody(body.id, (0.0, 0.0, 0.0), IDENTITY, 0.0, tracking_valid=False)
        sigma = self.config.position_noise
        x, y, z = (c + self._rng.gauss(0.0, sigma) if sigma else c for c in body.position)
        q = body.orientation
        if self.config.orientation_noise:
            axis = _random_axis(self._rng)
            angle = self._rng.gauss(0.0, self.config.orientation_noise)
            q = quat_multiply(quat_from_axis_angle(axis, angle), q)
        return RigidBody(body.id, (x, y, z), q, self.config.mean_error, tracking_valid=True)

    # --- command channel -------------------------------------------------------------

    def server_info(self, data_port: int = 0, multicast_group: str | None = None) -> ServerInfo:
        """What this server says in NAT_SERVERINFO."""
        cfg = self.config
        return ServerInfo(cfg.application_name, cfg.server_version, self.version,
                          cfg.clock_frequency, data_port, multicast_group is not None,
                          multicast_group or "0.0.0.0")  # fmt: skip

    def model_definitions(self) -> ModelDefinitions:
        """The rigid body descriptions (names and ids)."""
        return ModelDefinitions(
            tuple(RigidBodyDescription(b.id, b.name) for b in self.bodies.values())
        )

    def handle_command(
        self,
        data: bytes,
        client: Hashable = None,
        data_port: int = 0,
        multicast_group: str | None = None,
    ) -> list[bytes]:
        """Answer one command datagram from ``client`` like Motive; malformed ones are
        counted and ignored. Connect and keep-alive (re)register ``client``."""
        try:
            message = decode_packet(data, self.version)
        except NatNetDecodeError as exc:
            self.bad_commands += 1
            log.warning("simulated mocap: bad command from %s: %s", client, exc)
            return []
        now = self.clock.now()
        if isinstance(message, ConnectRequest):
            self.clients[client] = now
            return [encode_server_info(self.server_info(data_port, multicast_group))]
        if isinstance(message, Request):
            return [self._answer(message.command)]
        if not isinstance(message, Empty):
            return [encode_empty(MessageId.UNRECOGNIZED_REQUEST, trailing_nul=False)]
        return self._answer_empty(message.message_id, client, now)

    def _answer_empty(self, message_id: MessageId, client: Hashable, now: float) -> list[bytes]:
        if message_id == MessageId.KEEPALIVE:
            self.clients[client] = now
            return []
        if message_id == MessageId.DISCONNECT:
            self.clients.pop(client, None)
            return []
        if message_id == MessageId.REQUEST_MODELDEF:
            return [encode_model_definitions_packet(self.model_definitions(), self.version)]
        if message_id == MessageId.REQUEST_FRAMEOFDATA and self._last_frame is not None:
            return [encode_frame_packet(self._last_frame, self.version)]
        return []

    def _answer(self, command: str) -> bytes:
        name, _, argument = command.partition(",")
        if name == "Bitstream" and not argument:
            return encode_text(
                MessageId.RESPONSE, f"Bitstream,{self.version.major}.{self.version.minor}"
            )
        if name == "Bitstream":
            return encode_response_code(self._set_bitstream(argument))
        if name in TIMELINE_COMMANDS:
            return encode_response_code(0)
        return encode_empty(MessageId.UNRECOGNIZED_REQUEST, trailing_nul=False)

    def _set_bitstream(self, argument: str) -> int:
        try:
            parts = [int(p) for p in argument.split(".")][:4]
            version = check_version(Version(*parts))
        except (ValueError, TypeError, NatNetDecodeError):
            return -1
        self.version = version
        return 0

    def live_clients(self, now: float | None = None) -> list[Hashable]:
        """Unicast clients heard from within CLIENT_TIMEOUT."""
        now = self.clock.now() if now is None else now
        for client, seen in list(self.clients.items()):
            if now - seen > CLIENT_TIMEOUT:
                del self.clients[client]
        return list(self.clients)


def _random_axis(rng: random.Random) -> Vec3:
    while True:
        v = (rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1))
        n = math.sqrt(sum(c * c for c in v))
        if n > 1e-9:
            return (v[0] / n, v[1] / n, v[2] / n)


class SimMocapSocketServer:
    """Serves a :class:`SimMocapServer` on UDP sockets (wall clock, its own thread).

    Unicast (``multicast_group=None``): frames go from the command socket to every
    client that connected and keeps alive. Multicast: frames go to
    ``(multicast_group, data_port)`` out of ``interface``.
    """

    def __init__(
        self,
        server: SimMocapServer,
        host: str = "127.0.0.1",
        command_port: int = 1510,
        data_port: int = 1511,
        multicast_group: str | None = None,
        interface: str | None = None,
    ) -> None:
        self.server = server
        self.multicast_group = multicast_group
        self.data_port = data_port
        self.datagrams_sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        try:
            self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            self._cmd.bind((host, command_port))
            self._cmd.setblocking(False)
            self._data: socket.socket | None = None
            if multicast_group is not None:
                self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
                iface = socket.inet_aton(interface or host)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        except OSError as exc:
            self.close()
            raise MocapError(f"simulated mocap: cannot open sockets on {host}: {exc}") from exc

    @property
    def command_address(self) -> tuple[str, int]:
        """(host, port) the command socket is bound to (useful with port 0)."""
        host, port = self._cmd.getsockname()[:2]
        return str(host), int(port)

    def serve_once(self, timeout: float) -> None:
        """Answer commands for up to ``timeout`` [s], then send the frames due."""
        ready, _, _ = select.select([self._cmd], [], [], max(timeout, 0.0))
        if ready:
            self._commands()
        for packet in self.server.step():
            self._send_frame(packet)

    def _commands(self) -> None:
        while True:
            try:
                data, addr = self._cmd.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("simulated mocap: command socket: %s", exc)
                return
            replies = self.server.handle_command(data, addr, self.data_port, self.multicast_group)
            for reply in replies:
                self._sendto(self._cmd, reply, addr)

    def _send_frame(self, packet: bytes) -> None:
        if self._data is not None:
            self._sendto(self._data, packet, (str(self.multicast_group), self.data_port))
            return
        for client in self.server.live_clients():
            self._sendto(self._cmd, packet, client)  # type: ignore[arg-type]

    def _sendto(self, sock: socket.socket, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(packet, addr)
            self.datagrams_sent += 1
        except OSError as exc:
            log.debug("simulated mocap: send to %s failed: %s", addr, exc)

    def run(self, duration: float | None = None) -> None:
        """Serve until :meth:`stop` (or for ``duration`` [s] of wall time)."""
        clock = WallClock()
        end = math.inf if duration is None else clock.now() + duration
        period = 1.0 / self.server.config.rate_hz
        while not self._stop.is_set() and clock.now() < end:
            self.serve_once(min(period / 2, 0.01))

    def start(self) -> SimMocapSocketServer:
        """Serve in a background thread."""
        self._thread = threading.Thread(target=self.run, name="sim-mocap", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (if any) and close the sockets; never raises."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self.close()

    def close(self) -> None:
        """Close the sockets."""
        for name in ("_cmd", "_data"):
            sock = getattr(self, name, None)
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()

    def __enter__(self) -> SimMocapSocketServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
