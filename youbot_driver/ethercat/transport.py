"""The youBot process image over EtherCAT (pysoem), exchanged cyclically in its own thread.

Opening: open the network interface, find the slaves, check their names (``chain``), map
the process data, check its sizes (5 B out / 32 B in per controller), bring every slave to
OP. A bus that is not the configured youBot is refused with the list of what was found.

Cycle (default 1 kHz, own thread, absolute deadlines): send the process data, receive it
with a short timeout (0.5 ms as KUKA's driver), check the working counter; a complete cycle
publishes one :class:`JointStatus` per node. Statistics in :attr:`cycle_stats`.

Lost link: after more than ``lost_after`` failed cycles in a row (100, ~100 ms, as KUKA's
driver) the link is declared lost. Unlike that driver, which closes EtherCAT for good, the
transport keeps exchanging and runs a state-check/recovery pass (``recovery``) every
``recovery_every`` cycles; the link is up again when a cycle is complete. On loss every
output is set to zero velocity and every node is *disarmed*: it accepts only stop commands
until its controller's latched timeout flag is cleared (TMCL SAP 158, through
:meth:`mailbox` or :meth:`reenable`), which is what the devices' ``reset_fault`` does.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Collection, Iterable, Mapping
from enum import Enum

from youbot_hil.common.errors import BusError, ConfigError, EtherCATError, FrameError, MailboxError
from youbot_hil.common.threads import prompt_lock_handoff, set_thread_fifo
from youbot_hil.driver.ethercat.chain import (
    ChainLayout,
    ChainMap,
    check_names,
    describe_chain,
    map_chain,
    read_slaves,
)
from youbot_hil.driver.ethercat.mailbox import (
    FirmwareVersion,
    MailboxLayout,
    ModuleAddress,
    decode_firmware,
    decode_reply,
    encode_request,
    exchange,
    firmware_request,
    infer_module,
    read_layout,
)
from youbot_hil.driver.ethercat.recovery import recover_pass
from youbot_hil.driver.ethercat.soem import (
    NO_FRAME,
    OP_STATE,
    SAFEOP_STATE,
    MasterLike,
    SlaveLike,
    pysoem_master,
)
from youbot_hil.driver.ethercat.stats import CycleStats
from youbot_hil.driver.process_image import STOP_COMMAND, ControllerMode, JointCommand, JointStatus
from youbot_hil.driver.specs import iround
from youbot_hil.driver.tmcl import (
    MailboxReply,
    MailboxRequest,
    TmclCommand,
    TmclParam,
    TmclStatus,
    clear_timeout_flag,
    get_param,
    set_param,
)
from youbot_hil.driver.transport import Transport, check_reply

log = logging.getLogger("youbot_hil.driver.ethercat")

_STOP_BYTES = STOP_COMMAND.pack()
LINK_FAILING_CYCLES = 10
"""Incomplete cycles in a row (10 ms at 1 kHz) from which :meth:`EthercatTransport.link_problem`
reports the link as failing, before it is declared lost."""
#: Ethernet overhead of one EtherCAT frame with one datagram [bytes]: preamble+SFD 8,
#: MAC header 14, EtherCAT header 2, datagram header 10, WKC 2, FCS 4, interframe gap 12.
_FRAME_OVERHEAD = 8 + 14 + 2 + 10 + 2 + 4 + 12
_MIN_PAYLOAD = 46 - 2 - 10 - 2  # Ethernet minimum payload, minus EtherCAT headers and WKC
OP_TRIES = 40  # exchanges while waiting for OP at start-up
CLOSE_STOP_CYCLES = 3


class LinkState(Enum):
    """State of the EtherCAT link as the transport sees it."""

    UP = "up"
    LOST = "lost"
    CLOSED = "closed"


def is_stop(command: JointCommand) -> bool:
    """True for commands that only stop a motor (allowed even on a disarmed node)."""
    return command.mode is ControllerMode.MOTOR_STOP or (
        command.mode is ControllerMode.VELOCITY and command.value == 0
    )


class EthercatTransport(Transport):
    """A :class:`Transport` over a youBot EtherCAT chain.

    Args:
        interface: network interface name (``eth0``, ``enp2s0``...).
        layout: which controllers the chain holds and their node numbers.
        master: a ``pysoem.Master`` or an object that behaves like one; a new
            ``pysoem.Master`` when None (needs the ``ethercat`` extra).
        cycle_period: cycle period of the exchange thread [s] (1 ms = 1 kHz).
        receive_timeout_us: how long one receive waits for its frame [us].
        lost_after: more than this many failed cycles in a row declare the link lost.
        recovery_every: while lost, run a recovery pass every this many cycles.
        state_timeout_us: how long start-up waits for SAFEOP and OP [us].
        start: start the exchange thread (False: call :meth:`cycle` yourself).
        rt_priority: SCHED_FIFO priority of the exchange thread (0: leave the scheduler).

    Raises:
        ConfigError: bad arguments, or pysoem missing.
        EtherCATError: the interface cannot be opened, no slaves, not a youBot, no OP.
    """

    def __init__(
        self,
        interface: str,
        layout: ChainLayout | None = None,
        *,
        master: MasterLike | None = None,
        cycle_period: float = 0.001,
        receive_timeout_us: int = 500,
        lost_after: int = 100,
        recovery_every: int = 100,
        state_timeout_us: int = 2_000_000,
        start: bool = True,
        rt_priority: int = 0,
    ) -> None:
        super().__init__()
        _check_args(interface, cycle_period, receive_timeout_us, lost_after, recovery_every)
        self.interface = interface
        self.layout = layout if layout is not None else ChainLayout()
        self.cycle_stats = CycleStats(nominal_period=cycle_period)
        self.firmware: dict[int, FirmwareVersion] = {}
        self._period = cycle_period
        self._rx_timeout = receive_timeout_us
        self._lost_after = lost_after
        self._recovery_every = recovery_every
        self._state_timeout = state_timeout_us
        self._rt_priority = rt_priority
        self._lock = threading.Lock()  # every access to the master / ESCs
        self._cond = threading.Condition()  # statuses
        # input images of the last complete cycle (latest) and of those not yet received
        # (fresh), per node: decoded when a device reads them, not on every 1 kHz cycle
        self._latest: dict[int, bytes] = {}
        self._fresh: dict[int, bytes] = {}
        self._armed: set[int] = set()
        self._mbx: dict[int, MailboxLayout] = {}
        self._events: collections.deque[str] = collections.deque(maxlen=100)
        self._link = LinkState.UP
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = master if master is not None else pysoem_master()
        try:
            self.chain = self._bring_up()
        except BaseException:
            with contextlib.suppress(Exception):
                self._master.close()
            raise
        self._slaves: dict[int, SlaveLike] = {
            n: self._master.slaves[self.chain.index(n)] for n in self.layout.nodes
        }
        self._expected = int(self._master.expected_wkc)
        self._armed = set(self.layout.nodes)
        self._frame_bits = 8 * (_FRAME_OVERHEAD + max(self._iomap_size, _MIN_PAYLOAD))
        self._event(f"up: {describe_chain(self.chain.slaves)}")
        if start:
            self.start()

    # --- start-up ---------------------------------------------------------------------
    def _bring_up(self) -> ChainMap:
        m, iface = self._master, self.interface
        try:
            m.open(iface)
        except Exception as exc:  # pysoem: ConnectionError; keep its text
            raise EtherCATError(
                f"cannot open EtherCAT on {iface!r}: {exc}. The interface must exist "
                "(ip link) and the process needs CAP_NET_RAW (docs/onboard-install.md)"
            ) from exc
        found = m.config_init()
        if found <= 0:
            raise EtherCATError(
                f"EtherCAT on {iface}: no slaves found (config_init returned {found}). Is the "
                "robot's EtherCAT cable in this port and are the motor controllers powered? "
                "(docs/bring-up.md, 'No slaves found')"
            )
        check_names(iface, self.layout, read_slaves(m.slaves))
        self._iomap_size = int(m.config_map())
        chain = map_chain(iface, self.layout, read_slaves(m.slaves))
        for node in self.layout.nodes:
            m.slaves[chain.index(node)].output = _STOP_BYTES
        if m.state_check(SAFEOP_STATE, self._state_timeout) != SAFEOP_STATE:
            self._refuse_state("SAFEOP")
        self._go_operational()
        return chain

    def _go_operational(self) -> None:
        m = self._master
        m.send_processdata()
        m.receive_processdata(self._rx_timeout)
        m.state = OP_STATE
        m.write_state()
        per_try = max(self._state_timeout // OP_TRIES, 1000)
        for _ in range(OP_TRIES):
            m.send_processdata()
            m.receive_processdata(self._rx_timeout)
            if m.state_check(OP_STATE, per_try) == OP_STATE:
                return
        self._refuse_state("OP")

    def _refuse_state(self, wanted: str) -> None:
        self._master.read_state()
        infos = read_slaves(self._master.slaves)
        codes = ", ".join(f"#{i + 1} AL 0x{s.al_status:04x}" for i, s in
                          enumerate(self._master.slaves))  # fmt: skip
        raise EtherCATError(
            f"EtherCAT on {self.interface}: not all slaves reached {wanted}: "
            f"{describe_chain(infos)} ({codes})"
        )

    # --- the cycle --------------------------------------------------------------------
    def cycle(self) -> int:
        """One process-data exchange; returns the working counter (-1: no frame).

        Called by the exchange thread; call it directly when started with ``start=False``.
        """
        with self._lock:
            self._master.send_processdata()
            wkc = int(self._master.receive_processdata(self._rx_timeout))
            ok = self.cycle_stats.record_wkc(wkc, self._expected, wkc == NO_FRAME)
            statuses = self._read_inputs() if ok else {}
        self.stats.frames_sent += 1
        self.stats.bits_sent += self._frame_bits
        if wkc != NO_FRAME:
            self.stats.frames_received += 1
            self.stats.bits_received += self._frame_bits
        if ok:
            self._on_complete(statuses)
        else:
            self._on_failed()
        return wkc

    def _read_inputs(self) -> dict[int, bytes]:
        return {node: slave.input for node, slave in self._slaves.items()}

    def _decode(self, images: dict[int, bytes]) -> dict[int, JointStatus]:
        """The statuses of ``images``; an image that does not parse is a decode error."""
        out: dict[int, JointStatus] = {}
        for node, image in images.items():
            try:
                out[node] = JointStatus.unpack(image)
            except FrameError:
                self.stats.decode_errors += 1
        return out

    def _on_complete(self, statuses: dict[int, bytes]) -> None:
        if self._link is LinkState.LOST:
            self._link = LinkState.UP
            self.cycle_stats.recoveries += 1
            self._event("link back: every slave OP; nodes stay disarmed until SAP 158")
            log.warning("EtherCAT on %s: link recovered; clear the timeout flags (reset_fault) "
                        "to move again", self.interface)  # fmt: skip
        with self._cond:
            self._latest.update(statuses)
            self._fresh.update(statuses)
            self._cond.notify_all()

    def _on_failed(self) -> None:
        failures = self.cycle_stats.consecutive_failures
        if self._link is LinkState.UP and failures > self._lost_after:
            self._declare_lost(failures)
        elif self._link is LinkState.LOST and failures % self._recovery_every == 0:
            self._try_recover()

    def _declare_lost(self, failures: int) -> None:
        self._link = LinkState.LOST
        self._armed.clear()
        self.cycle_stats.connection_losses += 1
        with self._lock:
            for slave in self._slaves.values():
                slave.output = _STOP_BYTES
        with self._cond:
            self._fresh.clear()
        st = self.cycle_stats
        self._event(f"lost after {failures} failed cycles (wkc {st.last_wkc}/{st.expected_wkc})")
        log.error("EtherCAT on %s: lost connection after %d failed cycles (wkc %d of %d); "
                  "outputs set to stop, recovering", self.interface, failures, st.last_wkc,
                  st.expected_wkc)  # fmt: skip

    def _try_recover(self) -> None:
        self.cycle_stats.recovery_attempts += 1
        positions = [i.position for i in self.chain.slaves]
        try:
            with self._lock:
                report = recover_pass(self._master, positions)
        except Exception as exc:  # the recovery must never kill the cycle thread
            self._event(f"recovery pass failed: {exc!r}")
            return
        finally:
            self.cycle_stats.restart_timing()
        if report.actions:
            self._event(f"recovery pass: {report}")

    # --- the exchange thread ----------------------------------------------------------
    def start(self) -> None:
        """Start the exchange thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        prompt_lock_handoff()  # the control loop in this process must not hold it for 5 ms
        self._thread = threading.Thread(
            target=self._run, name=f"ethercat-{self.interface}", daemon=True
        )
        self._thread.start()

    def stop_thread(self, timeout: float = 1.0) -> None:
        """Stop the exchange thread and wait for it [s]."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._thread = None

    @property
    def running(self) -> bool:
        """True while the exchange thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        set_thread_fifo(self._rt_priority, f"EtherCAT thread on {self.interface}")
        period = self._period
        deadline = time.monotonic()
        while not self._stop.is_set():
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.cycle_stats.record_start(time.monotonic())
            try:
                self.cycle()
            except Exception as exc:  # never let one bad cycle end the exchange
                self.stats.bus_errors += 1
                self._event(f"cycle error: {exc!r}")
            deadline += period
            if time.monotonic() - deadline > period:
                self.cycle_stats.overruns += 1
                deadline = time.monotonic()

    # --- Transport ----------------------------------------------------------------------
    def send_commands(self, commands: Mapping[int, JointCommand]) -> None:
        """Write one output image per node; they go out with the next cycle.

        Raises:
            BusError: closed, unknown node, or a motion command while the link is lost or
                to a node disarmed by a loss (stop commands are always accepted).
        """
        if self._link is LinkState.CLOSED:
            raise BusError(f"EtherCAT on {self.interface} is closed")
        packed: dict[int, bytes] = {}
        for node, command in commands.items():
            self._check_command(node, command)
            packed[node] = command.pack()
        with self._lock:
            for node, data in packed.items():
                self._slaves[node].output = data

    def _check_command(self, node: int, command: JointCommand) -> None:
        if node not in self._slaves:
            self.stats.send_errors += 1
            raise BusError(f"node {node} is not on this chain (nodes {list(self._slaves)})")
        if is_stop(command):
            return
        if self._link is LinkState.LOST:
            self.stats.send_errors += 1
            raise BusError(f"node {node}: EtherCAT link on {self.interface} is lost")
        if node not in self._armed:
            self.stats.send_errors += 1
            raise BusError(
                f"node {node}: disarmed since the EtherCAT link was lost; clear its timeout "
                "flag (TMCL SAP 158: the device's reset_fault) before commanding motion"
            )

    def receive(
        self, expect: Collection[int] = (), timeout: float = 0.0, budget: int = 0
    ) -> dict[int, JointStatus]:
        """Statuses of the complete cycles since the last call, latest per node.

        With ``expect`` given, only the statuses of those nodes are returned and consumed:
        one transport serves the arm and the base (one chain, one frame), each device reads
        at its own rate, and neither takes the other's statuses. Without ``expect``, every
        node's. ``timeout`` [s]: wait up to this long for every node in ``expect``.

        ``budget`` is accepted for the interface and not needed: the exchange thread copies
        one fixed-size input image per slave per cycle, so the work is bounded by the chain.
        Each slave answers in its own place of the frame (no second answer possible), and
        every image carries the flags (``report.flags_fresh`` = the nodes returned).
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while not all(n in self._fresh for n in expect):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.running:
                    break
                self._cond.wait(remaining)
            if expect:
                images = {n: self._fresh.pop(n) for n in expect if n in self._fresh}
            else:
                images, self._fresh = self._fresh, {}
        fresh = self._decode(images)
        self.report.clear()
        self.report.flags_fresh.update(fresh)
        self.report.parsed = len(fresh)
        return fresh

    def latest(self, node: int) -> JointStatus | None:
        """The last status of ``node`` from a complete cycle, or None."""
        with self._cond:
            image = self._latest.get(node)
        return None if image is None else self._decode({node: image}).get(node)

    def mailbox(
        self,
        node: int,
        request: MailboxRequest,
        timeout: float = 0.1,
        *,
        module: int | None = None,
    ) -> MailboxReply:
        """Send a TMCL request through the node's mailbox and wait for the reply.

        ``module`` is the TMCL module address: DRIVE for the axis, GRIPPER for the gripper
        on the joint-5 controller; None infers it (``mailbox.infer_module``: MVP, bank != 0
        and position parameters go to GRIPPER). A firmware-version request (136) answers
        with its version number in ``value`` (:attr:`firmware` keeps the whole reply). A
        successful SAP 158 (clear timeout flag) re-arms the node after a link loss.

        Raises:
            MailboxError: unknown node, no reply in time, or a refused request.
        """
        if module is None:
            module = infer_module(request)
        raw = self._raw_mailbox(node, encode_request(request, module), timeout)
        if request.command == TmclCommand.FIRMWARE_VERSION:
            with contextlib.suppress(FrameError):
                fw = decode_firmware(raw)
                self.firmware[node] = fw
                return MailboxReply(TmclStatus.OK, request.command, request.type, fw.version)
        try:
            reply = decode_reply(raw, request)
        except FrameError as exc:
            self.stats.decode_errors += 1
            raise MailboxError(f"node {node}: bad TMCL reply {raw[:8].hex()}: {exc}") from exc
        check_reply(node, request, reply)
        if _is_clear_timeout(request, module) and self._link is LinkState.UP:
            self._armed.add(node)
        return reply

    def _raw_mailbox(self, node: int, message: bytes, timeout: float) -> bytes:
        slave = self._slaves.get(node)
        if slave is None:
            raise MailboxError(f"node {node} is not on this chain (nodes {list(self._slaves)})")
        try:
            layout = self._mbx.get(node)
            if layout is None:
                with self._lock:
                    layout = self._mbx[node] = read_layout(slave)
            return exchange(slave, layout, message, timeout, self._lock)
        except MailboxError as exc:
            self.stats.mailbox_timeouts += 1
            raise MailboxError(f"node {node}: {exc}") from exc

    def close(self) -> None:
        """Stop the thread, send stop a few cycles, request SAFEOP, close. Never raises."""
        if self._link is LinkState.CLOSED:
            return
        with contextlib.suppress(Exception):
            self.stop_thread()
        with contextlib.suppress(Exception), self._lock:
            for slave in self._slaves.values():
                slave.output = _STOP_BYTES
            for _ in range(CLOSE_STOP_CYCLES):
                self._master.send_processdata()
                self._master.receive_processdata(self._rx_timeout)
            self._master.state = SAFEOP_STATE
            self._master.write_state()
        with contextlib.suppress(Exception):
            self._master.close()
        self._link = LinkState.CLOSED
        self._event("closed")

    # --- state and parameters -------------------------------------------------------
    @property
    def link(self) -> LinkState:
        """UP, LOST or CLOSED."""
        return self._link

    def link_problem(self) -> str | None:
        """ "EtherCAT link lost" while LOST, "EtherCAT link failing" while the last
        ``LINK_FAILING_CYCLES`` or more cycles in a row were incomplete, else None."""
        st = self.cycle_stats
        failures = st.consecutive_failures
        if self._link is LinkState.LOST:
            return (f"EtherCAT link lost on {self.interface} ({failures} failed cycles in a "
                    f"row, wkc {st.last_wkc}/{st.expected_wkc})")  # fmt: skip
        if failures >= LINK_FAILING_CYCLES:
            return (f"EtherCAT link failing on {self.interface} ({failures} failed cycles in "
                    f"a row, wkc {st.last_wkc}/{st.expected_wkc}; lost after "
                    f"{self._lost_after})")  # fmt: skip
        return None

    @property
    def nodes(self) -> tuple[int, ...]:
        """Node numbers on this chain, in chain order."""
        return self.layout.nodes

    @property
    def armed(self) -> frozenset[int]:
        """Nodes that accept motion commands."""
        return frozenset(self._armed)

    def events(self) -> list[str]:
        """The last link events (bring-up, losses, recovery passes), oldest first."""
        return list(self._events)

    def _event(self, text: str) -> None:
        self._events.append(f"{time.monotonic():.3f} {text}")

    def reenable(self, nodes: Iterable[int] | None = None, timeout: float = 0.1) -> list[int]:
        """Clear the timeout flag (SAP 158) of ``nodes`` (all when None) and re-arm them.

        Returns the nodes whose last status showed the timeout flag.

        Raises:
            EtherCATError: the link is not up.
            MailboxError: a node did not answer.
        """
        if self._link is not LinkState.UP:
            raise EtherCATError(f"EtherCAT on {self.interface}: cannot re-enable, link is "
                                f"{self._link.value}")  # fmt: skip
        flagged = []
        for node in self.nodes if nodes is None else nodes:
            status = self.latest(node)
            if status is not None and status.flags & 0x10000:
                flagged.append(node)
            self.mailbox(node, clear_timeout_flag(), timeout)
        return flagged

    def firmware_version(self, node: int, timeout: float = 0.1) -> FirmwareVersion:
        """The controller's firmware identification (TMCL 136)."""
        raw = self._raw_mailbox(node, encode_request(firmware_request()), timeout)
        try:
            fw = decode_firmware(raw)
        except FrameError as exc:
            raise MailboxError(f"node {node}: {exc}") from exc
        self.firmware[node] = fw
        return fw

    def max_current(self, node: int, timeout: float = 0.1) -> float:
        """The controller's max current (TMCL param 6) [A]."""
        return self.mailbox(node, get_param(TmclParam.MAX_CURRENT), timeout).value / 1000.0

    def set_max_current(self, node: int, current: float, timeout: float = 0.1) -> None:
        """Set the controller's max current (TMCL param 6) to ``current`` [A]."""
        if not 0.0 < current < 100.0:
            raise ConfigError(f"node {node}: max current {current!r} A outside (0, 100)")
        milliamps = iround(current * 1000.0)
        self.mailbox(node, set_param(TmclParam.MAX_CURRENT, milliamps), timeout)

    def controller_timeout(self, node: int, timeout: float = 0.1) -> float:
        """The controller's communication timeout (TMCL param 90) [s]."""
        param = TmclParam.MOTOR_CONTROLLER_TIMEOUT
        return self.mailbox(node, get_param(param), timeout).value / 1000.0

    def set_controller_timeout(self, node: int, seconds: float, timeout: float = 0.1) -> None:
        """Set the controller's communication timeout (TMCL param 90) to ``seconds`` [s]."""
        if not 0.001 <= seconds <= 60.0:
            raise ConfigError(f"node {node}: controller timeout {seconds!r} s outside 1 ms..60 s")
        param = TmclParam.MOTOR_CONTROLLER_TIMEOUT
        self.mailbox(node, set_param(param, iround(seconds * 1000.0)), timeout)


def _is_clear_timeout(request: MailboxRequest, module: int) -> bool:
    return (
        module == ModuleAddress.DRIVE
        and request.command == TmclCommand.SAP
        and request.type == TmclParam.CLEAR_TIMEOUT_FLAG
    )


def _check_args(interface: str, period: float, rx_us: int, lost: int, every: int) -> None:
    if not interface or not isinstance(interface, str):
        raise ConfigError(f"EtherCAT interface name {interface!r} is empty")
    if not 0.0001 <= period <= 0.1:
        raise ConfigError(f"EtherCAT cycle period {period!r} s outside 0.1..100 ms")
    if not 50 <= rx_us <= 100_000:
        raise ConfigError(f"EtherCAT receive timeout {rx_us!r} us outside 50..100000")
    if lost < 1 or every < 1:
        raise ConfigError(f"lost_after {lost} and recovery_every {every} must be >= 1")
