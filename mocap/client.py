"""NatNet client: talks to Motive (or the simulated Motive) and hands out robot poses.

Unicast: one socket; commands go to the server's command port and Motive sends
the frames back to that socket (kept alive by periodic NAT_KEEPALIVE). Multicast:
frames arrive on the data port, joined to the group on ``local_address``.

Every datagram goes through :meth:`NatNetClient.handle_datagram`, which is also
the in-process entry for lockstep runs (feed it the simulated server's packets,
no sockets needed). Malformed datagrams are counted and logged, never raised:
a bad packet must not stop the loop; the staleness check stops the robot.

Trust (docs/mocap-trust.md): datagrams from any address but the configured server are
dropped and counted (``wrong_source``); a SERVERINFO that changes the stream version is
taken only as the answer to our own NAT_CONNECT, else refused and a resync (a new
NAT_CONNECT to the configured server) is sent; frame numbers that jump further than
``MAX_FRAME_JUMP`` ahead (or restart) are adopted only after ``RESYNC_FRAMES`` frames
continue them while the current numbering has gone silent, so one forged frame cannot
make the real stream "old"; model definitions are decoded only when asked for; every
count of a packet is bounded before decoding (``natnet.wire.MAX_ITEMS``, ``MAX_NAME``);
decode time is counted; bad-input log lines are rate-limited to one summary a second.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import MocapError, MocapTimeout, NatNetDecodeError
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
from youbot_hil.mocap.natnet import (
    ConnectRequest,
    FrameOfData,
    MessageId,
    ModelDefinitions,
    ServerInfo,
    Version,
    decode_packet,
    encode_connect,
    encode_empty,
)
from youbot_hil.mocap.transform import Quat, Vec3, quat_norm, yaw_of

log = logging.getLogger(__name__)

RECV_BUFFER = 65536
#: A frame number this far behind the last one means Motive restarted, not a reorder.
RESTART_GAP = 1000
#: Largest step ahead of the frame number taken at once (2 s at 120 Hz: a dropout).
MAX_FRAME_JUMP = 240
#: Frames continuing a new numbering (and none of the old one meanwhile) before it is taken.
RESYNC_FRAMES = 3
#: ... and the old numbering must have been silent this long [s] (a Motive restart takes
#: seconds; a forger interleaving with the live stream never gets its numbering taken).
RESYNC_SILENCE = 0.05
#: Undecodable datagrams in a row from the server after which we resync (NAT_CONNECT).
RESYNC_AFTER_ERRORS = 10
#: Least time between two resync NAT_CONNECTs, and how long one is awaited [s].
RESYNC_PERIOD = 1.0
CONNECT_RETRY_S = 0.5  # NAT_CONNECT repeated this often while connect() waits [s]
#: Bad-input log lines: one summary per this period [s].
LOG_PERIOD = 1.0
#: Most time one :meth:`NatNetClient.poll` spends draining its sockets [s].
POLL_BUDGET = 0.002
#: Latency EWMA weight of each new frame.
LATENCY_ALPHA = 0.1


@dataclass(frozen=True)
class PlanarFix:
    """A planar base pose measurement: capture time on the local clock [s], x, y [m], yaw [rad]."""

    time: float
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class RigidBodyPose:
    """One robot's pose from one MoCap frame, in the world frame.

    Attributes:
        position: (x, y, z) [m]; orientation: (qx, qy, qz, qw).
        mean_error: Motive's mean marker error [m].
        capture_time: local-clock time the cameras exposed this frame [s]
            (received_at - latency).
        received_at: local-clock time the datagram was handled [s].
        latency: estimated exposure-to-arrival delay [s].
    """

    robot: str
    rigid_body_id: int
    frame_number: int
    position: Vec3
    orientation: Quat
    mean_error: float
    capture_time: float
    received_at: float
    latency: float

    @property
    def yaw(self) -> float:
        """Heading [rad] in the z-up world."""
        return yaw_of(self.orientation)

    def planar(self) -> PlanarFix:
        """The (time, x, y, yaw) measurement the estimator fuses."""
        return PlanarFix(self.capture_time, self.position[0], self.position[1], self.yaw)


@dataclass(frozen=True)
class MocapStatus:
    """Freshness of one robot's MoCap pose: age [s] since the last valid pose (None: never)."""

    robot: str
    age: float | None
    stale: bool


@dataclass
class ClientStats:
    """Counters since the client started."""

    datagrams: int = 0
    frames: int = 0
    decode_errors: int = 0
    dropped_before_server_info: int = 0
    untracked: int = 0
    invalid_poses: int = 0
    out_of_order: int = 0
    missed_frames: int = 0
    #: datagrams from an address other than the configured server (dropped)
    wrong_source: int = 0
    #: SERVERINFO changing the stream version without our NAT_CONNECT (refused)
    version_changes_refused: int = 0
    #: frames whose number jumped (held back; dropped unless a new numbering is taken)
    frame_jumps: int = 0
    #: new frame numberings taken (Motive restarted) and NAT_CONNECTs sent to resync
    renumbered: int = 0
    resyncs: int = 0
    #: model definitions nobody asked for (not decoded)
    unsolicited_modeldef: int = 0
    #: time spent decoding datagrams [s]: total and the largest single one
    decode_seconds: float = 0.0
    decode_seconds_max: float = 0.0
    #: polls cut short by POLL_BUDGET (datagrams left for the next poll)
    poll_budget_cuts: int = 0
    #: in-order frames not decoded because a newer one waited in the same poll
    superseded: int = 0
    last_error: str = ""
    per_robot: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready counters."""
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in vars(self).items()}


class BadInputLog:
    """One WARNING for the first bad input, then at most one summary per ``period`` [s]
    (counts per reason since the last line) on ``clock``; the counters stay exact."""

    def __init__(self, clock: Clock, period: float = LOG_PERIOD) -> None:
        self.clock = clock
        self.period = period
        self.lines = 0
        self._last_line = -math.inf
        self._pending: dict[str, int] = {}
        self._example = ""

    def bad(self, reason: str, detail: str) -> None:
        """Note one bad datagram (``reason``: a short key; ``detail``: the message)."""
        self._pending[reason] = self._pending.get(reason, 0) + 1
        self._example = detail
        self.flush()

    def flush(self) -> None:
        """Write the summary line if one is due."""
        now = self.clock.now()
        if not self._pending or now - self._last_line < self.period:
            return
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self._pending.items()))
        log.warning("mocap: dropped datagrams (%s) in the last %.1f s; last: %s",
                    counts, self.period, self._example)  # fmt: skip
        self.lines += 1
        self._last_line = now
        self._pending.clear()


class NatNetClient:
    """A NatNet client for one or more robots' rigid bodies.

    Args:
        config: where the server is and which body is which robot.
        clock: the time base for receive times, staleness and keep-alives.
    """

    def __init__(self, config: ClientConfig, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        self.stats = ClientStats()
        self.server_info: ServerInfo | None = None
        self.model_definitions: ModelDefinitions | None = None
        self.version: Version | None = config.natnet_version
        self.latency_estimate: float | None = None
        self._by_id: dict[int, str] = {}
        self._pending_names: dict[str, BodyMapping] = {}
        self._latest: dict[str, RigidBodyPose] = {}
        self._last_frame: int | None = None
        self._command_sock: socket.socket | None = None
        self._data_sock: socket.socket | None = None
        self._last_keepalive = -math.inf
        self.bad_input = BadInputLog(clock)
        self._last_frame_at = -math.inf  # when the last in-order frame arrived [s]
        self._candidate: int | None = None  # a new frame numbering, not yet taken
        self._candidate_run = 0
        self._errors_in_row = 0
        self._connect_sent = -math.inf  # when our last NAT_CONNECT left [s]
        self._modeldef_asked = False  # request_model_definitions() awaits an answer
        #: Called with (frame, received_at) for every in-order frame, mapped or not.
        self.frame_listeners: list[Callable[[FrameOfData, float], None]] = []
        #: Decode every waiting frame (True), or of the frames waiting in one poll only the
        #: newest (False, the default: a control loop needs the latest pose, and a backlog
        #: after a pause is cleared in one poll instead of POLL_BUDGET per poll).
        self.every_frame = False
        for body in config.bodies:
            if body.rigid_body_id is not None:
                self._by_id[body.rigid_body_id] = body.robot
            else:
                self._pending_names[str(body.name)] = body

    # --- sockets ---------------------------------------------------------------------

    def open(self) -> None:
        """Open the sockets (unicast command socket; multicast data socket too)."""
        if self._command_sock is not None:
            return
        try:
            cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            cmd.bind((self.config.local_address, 0))
            cmd.setblocking(False)
            self._command_sock = cmd
            if not self.config.unicast:
                self._data_sock = self._open_multicast()
        except OSError as exc:
            self.close()
            raise MocapError(f"mocap: cannot open NatNet sockets: {exc}") from exc

    def _open_multicast(self) -> socket.socket:
        group = str(self.config.multicast_group)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("", self.config.data_port))
        membership = socket.inet_aton(group) + socket.inet_aton(self.config.local_address)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        sock.setblocking(False)
        return sock

    def close(self) -> None:
        """Send NAT_DISCONNECT (unicast) and close the sockets; never raises."""
        if self._command_sock is not None and self.config.unicast:
            with contextlib.suppress(OSError):
                self._send(encode_empty(MessageId.DISCONNECT))
        for sock in (self._command_sock, self._data_sock):
            if sock is not None:
                sock.close()
        self._command_sock = self._data_sock = None

    def __enter__(self) -> NatNetClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send(self, packet: bytes) -> None:
        if self._command_sock is None:
            raise MocapError("mocap: client is not open")
        self._command_sock.sendto(packet, (self.config.server_address, self.config.command_port))

    def _send_connect(self) -> None:
        self._connect_sent = self.clock.now()
        self._send(encode_connect(ConnectRequest()))

    def resync(self) -> None:
        """Ask the configured server for its SERVERINFO again (at most once per
        RESYNC_PERIOD); its answer may change the stream version. Never raises."""
        now = self.clock.now()
        if now - self._connect_sent < RESYNC_PERIOD:
            return
        self.stats.resyncs += 1
        self._connect_sent = now
        if self._command_sock is not None:
            with contextlib.suppress(OSError):
                self._send(encode_connect(ConnectRequest()))

    def connect(self, timeout: float = 2.0) -> ServerInfo:
        """Open, send NAT_CONNECT and wait for server info (and model defs if names are
        mapped); raises MocapTimeout if the server does not answer within ``timeout`` [s].
        The request is repeated every CONNECT_RETRY_S while waiting (UDP: a request sent
        before Motive listens is lost)."""
        self.open()
        self._send_connect()
        self._wait(lambda: self.server_info is not None, timeout, "server info",
                   retry=self._send_connect)  # fmt: skip
        if self._pending_names:
            self.request_model_definitions(timeout)
        return self.server_info  # type: ignore[return-value]

    def request_model_definitions(self, timeout: float = 2.0) -> ModelDefinitions:
        """Ask for NAT_MODELDEF and wait for it; resolves rigid body names to ids."""
        self.model_definitions = None
        self._modeldef_asked = True
        self._send(encode_empty(MessageId.REQUEST_MODELDEF))
        self._wait(lambda: self.model_definitions is not None, timeout, "model definitions")
        defs = self._received_model_definitions()
        missing = sorted(self._pending_names)
        if missing:
            known = sorted(defs.rigid_body_ids())
            raise MocapError(f"mocap: rigid bodies {missing} not in the model; known: {known}")
        return defs

    def _received_model_definitions(self) -> ModelDefinitions:
        if self.model_definitions is None:
            raise MocapError("mocap: no model definitions received")
        return self.model_definitions

    def _wait(self, done: Callable[[], bool], timeout: float, what: str,
              retry: Callable[[], None] | None = None) -> None:  # fmt: skip
        start = time.monotonic()
        deadline, again = start + timeout, start + CONNECT_RETRY_S
        while not done():
            now = time.monotonic()
            left = deadline - now
            if left <= 0:
                raise MocapTimeout(
                    f"mocap: no {what} from {self.config.server_address}:"
                    f"{self.config.command_port} within {timeout} s"
                )
            if retry is not None and now >= again:
                with contextlib.suppress(OSError):  # nobody listening yet: try again later
                    retry()
                again = now + CONNECT_RETRY_S
            self.poll(min(left, 0.05))

    def poll(self, timeout: float = 0.0) -> list[RigidBodyPose]:
        """Handle every datagram waiting (block up to ``timeout`` [s] for the first one),
        send a keep-alive when due; returns the new valid poses."""
        socks = [s for s in (self._command_sock, self._data_sock) if s is not None]
        if not socks:
            raise MocapError("mocap: client is not open")
        self._keepalive()
        poses: list[RigidBodyPose] = []
        ready, _, _ = select.select(socks, [], [], max(timeout, 0.0))
        end = time.thread_time() + POLL_BUDGET  # CPU time: preemption is not spent
        while ready:
            for sock in ready:
                poses += self._drain(sock, end)
            if time.thread_time() >= end:
                self.stats.poll_budget_cuts += 1
                break
            ready, _, _ = select.select(socks, [], [], 0.0)
        self.bad_input.flush()
        return poses

    def _drain(self, sock: socket.socket, end: float) -> list[RigidBodyPose]:
        waiting: list[tuple[bytes, float, tuple[str, int]]] = []
        while time.thread_time() < end:
            try:
                data, source = sock.recvfrom(RECV_BUFFER)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable on unicast
                self._count_error(f"socket: {exc}")
                break
            waiting.append((data, self.clock.now(), (str(source[0]), source[1])))
        newest = -1 if self.every_frame else self._newest_frame(waiting)
        poses: list[RigidBodyPose] = []
        for i, (data, received_at, source) in enumerate(waiting):
            if i < newest and _is_frame(data) and self._from_server(source):
                self._supersede(data, received_at)
            else:
                poses += self.handle_datagram(data, received_at, source)
        return poses

    def _newest_frame(self, waiting: list[tuple[bytes, float, tuple[str, int]]]) -> int:
        """Index of the last frame of data from the server in ``waiting`` (-1: none)."""
        for i in range(len(waiting) - 1, -1, -1):
            data, _, source = waiting[i]
            if _is_frame(data) and self._from_server(source):
                return i
        return -1

    def _supersede(self, data: bytes, received_at: float) -> None:
        """A frame with a newer one behind it: only its number is read (the order and the
        gap checks stay exact); its poses are never decoded."""
        self.stats.datagrams += 1
        if self.version is None:
            self.stats.dropped_before_server_info += 1
        elif len(data) < _FRAME_NUMBER_END:
            self._count_error(f"frame of {len(data)} bytes has no frame number")
        elif self._frame_in_order(_FRAME_NUMBER.unpack_from(data, 4)[0], received_at):
            self._last_frame_at = received_at
            self.stats.superseded += 1

    def _keepalive(self) -> None:
        if not self.config.unicast or self.server_info is None:
            return
        now = self.clock.now()
        if now - self._last_keepalive >= self.config.keepalive_period:
            self._last_keepalive = now
            self._send(encode_empty(MessageId.KEEPALIVE))

    # --- datagrams -------------------------------------------------------------------

    def handle_datagram(
        self, data: bytes, received_at: float, source: tuple[str, int] | None = None
    ) -> list[RigidBodyPose]:
        """Decode one datagram received at ``received_at`` [s] from ``source`` (host, port;
        None: in-process, trusted); returns new valid poses."""
        self.stats.datagrams += 1
        if source is not None and not self._from_server(source):
            self.stats.wrong_source += 1
            self.bad_input.bad("wrong source", f"from {source[0]}:{source[1]}")
            return []
        if _is_frame(data) and self.version is None:
            self.stats.dropped_before_server_info += 1
            return []
        is_modeldef = len(data) >= 2 and data[0] == MessageId.MODELDEF and data[1] == 0
        if is_modeldef and not (self._modeldef_asked or self._pending_names):
            self.stats.unsolicited_modeldef += 1
            self.bad_input.bad("unsolicited model definitions", f"{len(data)} bytes")
            return []
        start = time.perf_counter()
        try:
            message = decode_packet(data, self.version or Version(4, 1))
        except NatNetDecodeError as exc:
            self._count_error(str(exc))
            return []
        finally:
            spent = time.perf_counter() - start
            self.stats.decode_seconds += spent
            self.stats.decode_seconds_max = max(self.stats.decode_seconds_max, spent)
        self._errors_in_row = 0
        if isinstance(message, FrameOfData):
            return self._handle_frame(message, received_at)
        if isinstance(message, ServerInfo):
            self._set_server_info(message)
        elif isinstance(message, ModelDefinitions):
            self._set_model_definitions(message)
        return []

    def _from_server(self, source: tuple[str, int]) -> bool:
        """True for the configured server's address (and, unicast, its command or data
        port; multicast frames leave Motive from an unspecified port)."""
        if source[0] != self.config.server_address:
            return False
        ports = (self.config.command_port, self.config.data_port)
        return not self.config.unicast or source[1] in ports

    def _count_error(self, message: str) -> None:
        self.stats.decode_errors += 1
        self.stats.last_error = message
        self.bad_input.bad("malformed", message)
        self._errors_in_row += 1
        if self._errors_in_row >= RESYNC_AFTER_ERRORS:
            self._errors_in_row = 0
            self.resync()  # e.g. a wrong stream version got in: ask the server again

    def _set_server_info(self, info: ServerInfo) -> None:
        current = self.server_info
        asked = self.clock.now() - self._connect_sent <= RESYNC_PERIOD
        if current is not None and info.natnet_version != self.version and not asked:
            self.stats.version_changes_refused += 1
            self.bad_input.bad(
                "version change refused",
                f"SERVERINFO NatNet {info.natnet_version} while streaming {self.version}",
            )
            self.resync()  # the real server answers with its real version
            return
        self.server_info = info
        self.version = info.natnet_version
        log.info("mocap: %s %s streams NatNet %s", info.application_name,
                 info.server_version, info.natnet_version)  # fmt: skip

    def _set_model_definitions(self, defs: ModelDefinitions) -> None:
        self.model_definitions = defs
        self._modeldef_asked = False
        for name, body_id in defs.rigid_body_ids().items():
            mapping = self._pending_names.pop(name, None)
            if mapping is not None:
                self._by_id[body_id] = mapping.robot

    def _handle_frame(self, frame: FrameOfData, received_at: float) -> list[RigidBodyPose]:
        if not self._frame_in_order(frame.frame_number, received_at):
            return []
        self._last_frame_at = received_at
        self.stats.frames += 1
        latency = self._latency(frame)
        for listener in self.frame_listeners:
            listener(frame, received_at)
        poses = []
        for body in frame.rigid_bodies:
            robot = self._by_id.get(body.id)
            if robot is None:
                continue
            if not body.tracking_valid:
                self.stats.untracked += 1
                continue
            pose = self._pose(robot, body.id, frame.frame_number, body.position,
                              body.orientation, body.mean_error, received_at, latency)  # fmt: skip
            if pose is not None:
                self._latest[robot] = pose
                self.stats.per_robot[robot] = self.stats.per_robot.get(robot, 0) + 1
                poses.append(pose)
        return poses

    def _frame_in_order(self, number: int, received_at: float) -> bool:
        last = self._last_frame
        if last is None or 0 < number - last <= MAX_FRAME_JUMP:
            if last is not None and number > last + 1:
                self.stats.missed_frames += number - last - 1
            self._last_frame = number
            self._candidate, self._candidate_run = None, 0
            return True
        if number <= last and last - number < RESTART_GAP:
            self.stats.out_of_order += 1
            return False
        return self._renumber(number, received_at)

    def _renumber(self, number: int, received_at: float) -> bool:
        """A frame number far ahead or far behind: a Motive restart, or a forged frame.
        Taken after RESYNC_FRAMES frames continue it with the old numbering silent."""
        self.stats.frame_jumps += 1
        candidate = self._candidate
        if candidate is not None and 0 < number - candidate <= RESYNC_FRAMES:
            self._candidate_run += 1
        else:
            self._candidate_run = 1
        self._candidate = number
        silent = received_at - self._last_frame_at >= RESYNC_SILENCE
        if self._candidate_run < RESYNC_FRAMES or not silent:
            self.bad_input.bad("frame number jump", f"frame {number} after {self._last_frame}")
            return False
        self.stats.renumbered += 1
        log.warning("mocap: frame numbers continue at %d (were at %s): Motive restarted",
                    number, self._last_frame)  # fmt: skip
        self._last_frame = number
        self._candidate, self._candidate_run = None, 0
        return True

    def _latency(self, frame: FrameOfData) -> float:
        frequency = self.server_info.high_res_clock_frequency if self.server_info else 0
        server = 0.0
        if frequency > 0 and frame.stamp_transmit >= frame.stamp_camera_mid_exposure > 0:
            server = min((frame.stamp_transmit - frame.stamp_camera_mid_exposure) / frequency, 1.0)
        latency = server + self.config.network_latency
        if self.latency_estimate is None:
            self.latency_estimate = latency
        else:
            self.latency_estimate += LATENCY_ALPHA * (latency - self.latency_estimate)
        return latency

    def _pose(
        self,
        robot: str,
        body_id: int,
        frame_number: int,
        position: Vec3,
        orientation: Quat,
        mean_error: float,
        received_at: float,
        latency: float,
    ) -> RigidBodyPose | None:
        values = (*position, *orientation, mean_error)
        if not all(math.isfinite(v) for v in values) or abs(quat_norm(orientation) - 1) > 0.01:
            self.stats.invalid_poses += 1
            return None
        world_p, world_q = self.config.transform.apply(position, orientation)
        return RigidBodyPose(robot, body_id, frame_number, world_p, world_q,
                             mean_error * self.config.transform.scale,
                             received_at - latency, received_at, latency)  # fmt: skip

    # --- queries ---------------------------------------------------------------------

    @property
    def robots(self) -> tuple[str, ...]:
        """The robots this client tracks."""
        return tuple(b.robot for b in self.config.bodies)

    def latest(self, robot: str) -> RigidBodyPose | None:
        """The last valid pose of ``robot``, however old."""
        self._check_robot(robot)
        return self._latest.get(robot)

    def status(self, robot: str, now: float | None = None) -> MocapStatus:
        """How fresh ``robot``'s pose is at ``now`` [s] (default: the clock's now)."""
        pose = self.latest(robot)
        if pose is None:
            return MocapStatus(robot, None, True)
        age = (self.clock.now() if now is None else now) - pose.received_at
        return MocapStatus(robot, age, age > self.config.stale_after)

    def fresh_pose(self, robot: str) -> RigidBodyPose:
        """The last pose of ``robot``; raises MocapTimeout if it is missing or stale."""
        state = self.status(robot)
        if state.stale:
            age = "never received" if state.age is None else f"{state.age:.3f} s old"
            raise MocapTimeout(
                f"mocap: pose of {robot} is stale ({age}, limit {self.config.stale_after} s)"
            )
        return self._latest[robot]

    def _check_robot(self, robot: str) -> None:
        if robot not in self.robots:
            raise MocapError(f"mocap: unknown robot {robot!r}; configured: {list(self.robots)}")


_FRAME_NUMBER = struct.Struct("<i")  # after the message id and size (u16 each), every version
_FRAME_NUMBER_END = 4 + _FRAME_NUMBER.size


def _is_frame(data: bytes) -> bool:
    """True for a frame-of-data datagram (message id 7, little endian)."""
    return len(data) >= 2 and data[0] == MessageId.FRAMEOFDATA and data[1] == 0
