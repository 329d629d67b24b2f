"""A simulated KUKA youBot on python-can buses: nine motor nodes, the gripper, the base pose.

The nodes are :class:`MotorController` firmware models; they talk only through CAN frames of
the ``can_layout`` mapping, exactly as the real controllers do. The base pose is integrated
from the true wheel angles with the youBot's mecanum kinematics (``youbot_hil.driver.mecanum``,
midpoint rule, at every step/tick; ``tests/test_youbot_sim.py`` checks the result against
its own copy of the YOUBOT_FACTS.md formulas).

Two ways to run it:

- lockstep: ``step(now)`` reads every frame already queued on the buses, runs the physics to
  ``now`` [s] and answers; the replies are on the bus when it returns (no blocking, no wall
  clock: a run with a given seed is bit-for-bit repeatable);
- real time: ``start()`` runs one thread per bus on a clock (default :class:`WallClock`),
  answering each COMMAND as it arrives and ticking the physics every ``tick`` seconds;
  ``stop()`` ends it.

The ground-truth accessors (joint angles, wheel angles, base pose, gripper spacing) are for
tests and the simulated MoCap server; the driver never sees them.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, fields
from types import TracebackType
from typing import Protocol

import can

from youbot_hil.common.clock import Clock, WallClock
from youbot_hil.common.errors import ConfigError, FrameError
from youbot_hil.driver.can_codec import CommandFrame, MailboxRequestFrame, decode_frame
from youbot_hil.driver.can_layout import MAX_NODE, MessageKind, split_id
from youbot_hil.driver.mecanum import (
    YOUBOT_BASE,
    MecanumGeometry,
    Pose2D,
    Twist2D,
    WheelVector,
    integrate_pose,
    wheels_to_twist,
)
from youbot_hil.driver.specs import ARM_JOINTS, BASE_WHEELS, GRIPPER, GripperSpec, JointSpec
from youbot_hil.sim_backend.faults import FaultConfig, FaultCounters, FaultInjector, WireFrame
from youbot_hil.sim_backend.motor_controller import (
    DEFAULT_CONFIG,
    ControllerConfig,
    MotorController,
)

INWARD = 0.05  # [rad] default arm pose: this far inside the limit nearest home


def _default_angle(spec: JointSpec) -> float:
    lo, hi = spec.lower or 0.0, spec.upper or 0.0
    return lo + INWARD if abs(lo) <= abs(hi) else hi - INWARD


DEFAULT_ARM_ANGLES: tuple[float, ...] = tuple(_default_angle(s) for s in ARM_JOINTS)
"""Folded pose near home: each joint 0.05 rad inside its limit nearest the stop [rad]."""

log = logging.getLogger(__name__)
_REQUEST_BASES = frozenset({int(MessageKind.COMMAND), int(MessageKind.MBX_REQ)})

BasePose = Pose2D
"""The base pose in the world frame: x, y [m], yaw [rad] in (-pi, pi]."""
BaseTwist = Twist2D
"""The base velocity in the base frame: vx, vy [m/s], wz [rad/s]."""


@dataclass
class SimStats:
    """Counters of the simulator since it was built."""

    frames_in: int = 0
    frames_out: int = 0
    commands: int = 0
    mailbox_requests: int = 0
    decode_errors: int = 0
    foreign_frames: int = 0
    ignored_frames: int = 0
    send_errors: int = 0
    steps: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


class _Link:
    """One bus, its nodes and its fault injectors (outgoing and incoming)."""

    def __init__(self, bus: can.BusABC, faults: FaultConfig, seed: int) -> None:
        self.bus = bus
        self.out = FaultInjector(faults, seed)
        self.inc = FaultInjector(faults, seed + 1_000_003)


class DirectServed(Protocol):
    """A port below the CAN framing that the simulator serves at each step."""

    def serve(self, now: float) -> None:
        """Apply what was posted and publish the statuses, at simulation time ``now`` [s]."""


class SimulatedYoubot:
    """The simulated youBot: motor nodes on one bus (or arm and base on two).

    Args:
        bus: the bus of the arm nodes (and of the base, unless ``base_bus`` is given).
        base_bus: a separate bus for the base wheels, or None.
        arm: simulate the arm (nodes of ``arm_specs``, default 5-9, gripper on joint 5).
        base: simulate the base (nodes of ``wheel_specs``, default 1-4).
        arm_angles: initial joint angles [rad], driver convention; default
            :data:`DEFAULT_ARM_ANGLES`.
        base_pose: initial base pose; default the origin.
        faults: fault injection; default none.
        seed: RNG seed of the fault injection.
        config: firmware constants of every node.
        now: start time [s].
        arm_specs, wheel_specs, gripper: the axes (e.g. an arm alone on nodes 1-5).
        geometry: the base geometry for the ground-truth pose.
        tick: physics period of the real-time mode [s].
        owns_bus: shut the buses down on :meth:`close`.
    """

    def __init__(self, bus: can.BusABC, *, base_bus: can.BusABC | None = None,
                 arm: bool = True, base: bool = True,
                 arm_angles: Sequence[float] | None = None, base_pose: BasePose | None = None,
                 faults: FaultConfig | None = None, seed: int = 0,
                 config: ControllerConfig = DEFAULT_CONFIG, now: float = 0.0,
                 arm_specs: Sequence[JointSpec] = ARM_JOINTS,
                 wheel_specs: Sequence[JointSpec] = BASE_WHEELS,
                 gripper: GripperSpec | None = GRIPPER,
                 geometry: MecanumGeometry = YOUBOT_BASE, tick: float = 0.001,
                 owns_bus: bool = False) -> None:  # fmt: skip
        if not (arm or base):
            raise ConfigError("simulated youBot: enable the arm, the base or both")
        if base and len(wheel_specs) != 4:
            raise ConfigError(f"simulated base: 4 wheels (LF, RF, LB, RB), got {len(wheel_specs)}")
        if not (math.isfinite(tick) and 0 < tick <= 0.1):
            raise ConfigError(f"simulated youBot: tick {tick!r} s outside (0, 0.1]")
        self._faults = faults if faults is not None else FaultConfig()
        self._links = [_Link(bus, self._faults, seed)]
        if base_bus is not None and base:
            self._links.append(_Link(base_bus, self._faults, seed + 7919))
        self._owns_bus = owns_bus
        self.stats = SimStats()
        self._t = now
        self._tick = tick
        self._arm = self._make_arm(arm_specs, arm_angles, gripper, config, now) if arm else []
        self._wheels = (
            [MotorController(s, config=config, now=now) for s in wheel_specs] if base else []
        )
        self._nodes: dict[int, MotorController] = {}
        self._link_of: dict[int, _Link] = {}
        self._register(self._arm, self._links[0])
        self._register(self._wheels, self._links[-1])
        self._pose = base_pose if base_pose is not None else Pose2D()
        self._geometry = geometry
        self._wheel_last = [w.angle for w in self._wheels]
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._clock: Clock = WallClock()
        self._next_tick = 0.0
        self._offset = 0.0
        self._frozen = False
        self._silent: frozenset[int] = frozenset()
        self._ports: list[DirectServed] = []
        self.error: Exception | None = None
        """The exception that ended the real-time threads, if one did."""
        self.set_faults(self._faults)

    @staticmethod
    def _make_arm(specs: Sequence[JointSpec], angles: Sequence[float] | None,
                  gripper: GripperSpec | None, config: ControllerConfig,
                  now: float) -> list[MotorController]:  # fmt: skip
        if angles is None:
            angles = [_default_angle(s) for s in specs]
        if len(angles) != len(specs):
            raise ConfigError(f"simulated arm: {len(angles)} angles for {len(specs)} joints")
        last = len(specs) - 1
        return [
            MotorController(
                s, angle=a, config=config, now=now, gripper=gripper if i == last else None
            )
            for i, (s, a) in enumerate(zip(specs, angles, strict=True))
        ]

    def _register(self, controllers: list[MotorController], link: _Link) -> None:
        for c in controllers:
            if c.node in self._nodes:
                raise ConfigError(f"simulated youBot: node {c.node} given twice")
            self._nodes[c.node] = c
            self._link_of[c.node] = link

    # --- configuration ------------------------------------------------------------------
    @property
    def nodes(self) -> tuple[int, ...]:
        """The simulated node numbers, ascending."""
        return tuple(sorted(self._nodes))

    @property
    def faults(self) -> FaultConfig:
        """The fault injection in force."""
        return self._faults

    def set_faults(self, faults: FaultConfig) -> None:
        """Change the fault injection (takes effect on the next frame)."""
        with self._lock:
            self._faults = faults
            self._silent = faults.silent_nodes
            for link in self._links:
                link.out.config = faults
                link.inc.config = faults
            for node, ctrl in self._nodes.items():
                ctrl.set_stuck_encoder(node in faults.stuck_encoders)

    def fault_counters(self) -> FaultCounters:
        """What the fault injection did so far, summed over buses and directions."""
        total = FaultCounters()
        for link in self._links:
            for inj in (link.out, link.inc):
                for f in fields(total):
                    setattr(total, f.name, getattr(total, f.name) + getattr(inj.counters, f.name))
        return total

    def controller(self, node: int) -> MotorController:
        """The firmware model of ``node`` (for tests; not thread-safe while running)."""
        try:
            return self._nodes[node]
        except KeyError:
            raise ConfigError(f"simulated youBot has no node {node} ({self.nodes})") from None

    def answering(self, node: int) -> MotorController | None:
        """The firmware of ``node`` if it answers (it exists and is not made silent)."""
        if node in self._silent:
            return None
        return self._nodes.get(node)

    def attach(self, port: DirectServed) -> None:
        """Serve ``port`` at every :meth:`step` (the direct backend, sim_backend.direct)."""
        self._ports.append(port)

    # --- lockstep -------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """Advance to ``now`` [s], then answer every frame already queued (and every command
        posted on an attached direct port); never blocks."""
        with self._lock:
            now = max(now, self._t)
            self._advance(now)
            for link in self._links:
                self._drain(link, now)
            for port in self._ports:
                port.serve(now)
            self._release(now)
            self.stats.steps += 1

    def _advance(self, now: float) -> None:
        for ctrl in self._nodes.values():
            ctrl.advance(now)
        self._t = now
        if self._wheels:
            self._integrate_pose()

    def _integrate_pose(self) -> None:
        angles = [w.angle for w in self._wheels]
        d = [a - b for a, b in zip(angles, self._wheel_last, strict=True)]
        self._wheel_last = angles
        if any(d):
            delta = wheels_to_twist(WheelVector(*d), self._geometry)
            self._pose = integrate_pose(self._pose, delta)

    def _drain(self, link: _Link, now: float) -> None:
        while True:
            msg = self._recv(link, 0.0)
            if msg is None:
                return
            self._receive(link, msg, now)

    def _recv(self, link: _Link, timeout: float) -> can.Message | None:
        try:
            msg: can.Message | None = link.bus.recv(timeout=timeout)
        except (can.CanError, OSError, ValueError):
            self.stats.foreign_frames += 1
            return None
        return msg

    def _release(self, now: float) -> None:
        for link in self._links:
            for frame in link.inc.due(now):
                self._dispatch(link, frame, now)
            for frame in link.out.due(now):
                self._put(link, frame)

    # --- frames ---------------------------------------------------------------------------
    def _receive(self, link: _Link, msg: can.Message, now: float) -> None:
        self.stats.frames_in += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.stats.foreign_frames += 1
            return
        frame = WireFrame(msg.arbitration_id, bytes(msg.data))
        if self._faults.incoming:
            for f in link.inc.apply(frame, now):
                self._dispatch(link, f, now)
        else:
            self._dispatch(link, frame, now)

    def _dispatch(self, link: _Link, frame: WireFrame, now: float) -> None:
        if frame.error:
            return
        arbitration_id = frame.arbitration_id
        node, base = arbitration_id & MAX_NODE, arbitration_id & ~MAX_NODE
        ctrl = self._nodes.get(node)
        if base not in _REQUEST_BASES:
            if split_id(arbitration_id) is None:
                self.stats.foreign_frames += 1
            else:
                self.stats.ignored_frames += 1  # statuses, other nodes' traffic
            return
        if ctrl is None or self._link_of[node] is not link or node in self._silent:
            self.stats.ignored_frames += 1
            return
        try:
            decoded = decode_frame(frame.arbitration_id, frame.data)
        except FrameError:
            self.stats.decode_errors += 1
            return
        if isinstance(decoded, CommandFrame):
            self.stats.commands += 1
            replies = ctrl.command(decoded.command, now)
        elif isinstance(decoded, MailboxRequestFrame):
            self.stats.mailbox_requests += 1
            replies = [ctrl.mailbox(decoded.request, now)]
        else:  # pragma: no cover - split_id guarantees a request kind
            return
        for arbitration_id, data in replies:
            for out in link.out.apply(WireFrame(arbitration_id, data), now):
                self._put(link, out)

    def _put(self, link: _Link, frame: WireFrame) -> None:
        if frame.error:
            msg = can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False)
        else:
            msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                              is_extended_id=False)  # fmt: skip
        try:
            link.bus.send(msg, timeout=0.01)
        except (can.CanError, OSError):
            self.stats.send_errors += 1
            return
        self.stats.frames_out += 1

    # --- real time ------------------------------------------------------------------------
    def start(self, clock: Clock | None = None, *, frozen: bool = False) -> None:
        """Run in real time on ``clock`` (default the wall clock) until :meth:`stop`.

        Simulation time goes on from where it is (``time`` + elapsed clock time), so lockstep
        ``step()`` calls may follow a real-time stretch. With ``frozen`` the physics stands
        still and frames are answered at the current simulation time: a lockstep host can
        run its blocking mailbox calls (configure, gripper) that way between steps.

        Raises:
            ConfigError: it is already running.
        """
        if self._threads:
            raise ConfigError("simulated youBot is already running")
        self._clock = clock if clock is not None else WallClock()
        self._stop.clear()
        self.error = None
        with self._lock:
            self._frozen = frozen
            self._offset = self._t - self._clock.now()
            self._next_tick = self._t
        for i, link in enumerate(self._links):
            t = threading.Thread(target=self._run, args=(link,), name=f"youbot-sim-{i}",
                                 daemon=True)  # fmt: skip
            self._threads.append(t)
            t.start()

    @property
    def running(self) -> bool:
        """True while the real-time threads run."""
        return bool(self._threads)

    def _sim_now(self) -> float:
        return self._t if self._frozen else max(self._clock.now() + self._offset, self._t)

    def _run(self, link: _Link) -> None:
        try:
            while not self._stop.is_set():
                self._serve_once(link)
        except Exception as exc:  # a bug must not leave a silently dead simulator behind
            log.exception("simulated youBot: real-time thread failed")
            self.error = exc
            self._stop.set()

    def _serve_once(self, link: _Link) -> None:
        wait = self._tick if self._frozen else self._next_tick - self._sim_now()
        msg = self._recv(link, max(0.0, min(self._tick, wait)))
        with self._lock:
            now = self._sim_now()
            if msg is not None:
                self._receive(link, msg, now)
            if not self._frozen and now >= self._next_tick:
                self._advance(now)
                self._release(now)
                self.stats.steps += 1
                self._next_tick = max(self._next_tick + self._tick, now)

    def stop(self) -> None:
        """Stop the real-time threads (if any); never raises."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []

    def close(self) -> None:
        """Stop, and shut the buses down when owned; never raises."""
        self.stop()
        if self._owns_bus:
            for link in self._links:
                with contextlib.suppress(Exception):
                    link.bus.shutdown()

    def __enter__(self) -> SimulatedYoubot:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()

    # --- ground truth ---------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Time the simulation has reached [s]."""
        return self._t

    def joint_angles(self) -> tuple[float, ...]:
        """True arm joint angles [rad], driver convention (joint 1 first)."""
        with self._lock:
            return tuple(c.angle for c in self._arm)

    def joint_velocities(self) -> tuple[float, ...]:
        """True arm joint velocities [rad/s]."""
        with self._lock:
            return tuple(c.velocity for c in self._arm)

    def wheel_angles(self) -> tuple[float, ...]:
        """True wheel angles [rad], order LF, RF, LB, RB."""
        with self._lock:
            return tuple(c.angle for c in self._wheels)

    def wheel_velocities(self) -> tuple[float, ...]:
        """True wheel velocities [rad/s], order LF, RF, LB, RB."""
        with self._lock:
            return tuple(c.velocity for c in self._wheels)

    def base_pose(self) -> Pose2D:
        """True base pose in the world frame (integrated from the wheels)."""
        with self._lock:
            return self._pose

    def base_twist(self) -> Twist2D:
        """True base velocity in the base frame, from the wheel velocities."""
        with self._lock:
            if not self._wheels:
                return Twist2D()
            velocities = WheelVector(*(c.velocity for c in self._wheels))
            return wheels_to_twist(velocities, self._geometry)

    def gripper_spacing(self) -> float:
        """True finger spacing [m] (0 when there is no gripper)."""
        with self._lock:
            bars = self._arm[-1].gripper if self._arm else None
            return bars.spacing() if bars is not None else 0.0
