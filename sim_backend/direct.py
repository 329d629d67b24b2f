"""The simulated firmware below the CAN framing: the process image straight into the model.

A :class:`DirectTransport` is a :class:`~youbot_hil.driver.transport.Transport` whose other
end is a :class:`~youbot_hil.sim_backend.youbot_sim.SimulatedYoubot`'s controllers
themselves, the way an EtherCAT exchange carries the youBot's process image: each cycle one
5-byte output image per node goes in (:meth:`MotorController.take`) and one 32-byte input
image per node comes out (:meth:`MotorController.status`, flags, targets and ramp included,
every cycle). No frame is built, no bus copies a message. The lockstep demo uses it for
speed; the CAN path (``CanTransport`` on a python-can bus) stays the one that tests the bus,
its framing, its faults and its load.

Timing is the lockstep's: commands posted by ``send_commands`` are applied at the
simulator's next :meth:`~SimulatedYoubot.step` (at that step's ``now``), and their statuses
are what the next ``receive`` returns, exactly as CAN frames queued on the bus are answered
by the next step. While the simulator runs its real-time threads (``start()``, e.g. frozen
while a host configures its devices), a ``receive`` applies what was posted at once, as the
threads answer CAN frames at once. The TMCL mailbox is answered synchronously.

What it does not carry: per-frame faults (drop, delay, duplicate, corrupt; a scenario with
those uses the CAN path) and traffic of other masters. A node made silent
(``FaultConfig.silent``) does not answer here either.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

from youbot_hil.common.errors import ConfigError, MailboxTimeout
from youbot_hil.driver.process_image import COMMAND_SIZE, STATUS_SIZE, JointCommand, JointStatus
from youbot_hil.driver.tmcl import MailboxReply, MailboxRequest
from youbot_hil.driver.transport import Transport, check_reply
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot

_BITS_OUT = 8 * COMMAND_SIZE
_BITS_IN = 8 * STATUS_SIZE


class DirectTransport(Transport):
    """The driver's transport straight into a simulated youBot's firmware (lockstep).

    Args:
        sim: the simulated youBot; the port attaches itself to it.
        nodes: the nodes this transport talks to (default: all of the simulator's).

    ``stats.frames_*`` count process images (one per node and cycle, in and out), ``bits_*``
    their payload bits (no bus overhead: there is no bus).
    """

    def __init__(self, sim: SimulatedYoubot, nodes: Collection[int] | None = None) -> None:
        super().__init__()
        known = set(sim.nodes)
        self.nodes = frozenset(known if nodes is None else nodes)
        if not self.nodes <= known:
            raise ConfigError(
                f"direct transport: nodes {sorted(self.nodes - known)} are not simulated "
                f"(the simulator has {sorted(known)})"
            )
        self._sim = sim
        self._posted: dict[int, JointCommand] = {}
        self._inbox: dict[int, JointStatus] = {}
        self._closed = False
        sim.attach(self)

    # --- the simulator's side ----------------------------------------------------------
    def serve(self, now: float) -> None:
        """Apply every posted command at ``now`` [s] and publish the nodes' statuses."""
        if not self._posted:
            return
        posted, self._posted = self._posted, {}
        for node, command in posted.items():
            ctrl = self._sim.answering(node)
            if ctrl is None:
                continue  # a silent node: the command is lost, nothing comes back
            ctrl.take(command, now)
            self._sim.stats.commands += 1
            self._inbox[node] = ctrl.status()
            self.stats.frames_received += 1
            self.stats.bits_received += _BITS_IN

    # --- the driver's side -------------------------------------------------------------
    def send_commands(self, commands: Mapping[int, JointCommand]) -> None:
        """Post one output image per node (applied at the simulator's next step)."""
        if not self._closed and self.nodes.issuperset(commands):  # the usual case: all ours
            self._posted.update(commands)
            self.stats.frames_sent += len(commands)
            self.stats.bits_sent += _BITS_OUT * len(commands)
            return
        for node, command in commands.items():
            if node in self.nodes and not self._closed:
                self._posted[node] = command
                self.stats.frames_sent += 1
                self.stats.bits_sent += _BITS_OUT
            else:
                self.stats.send_errors += 1

    def receive(
        self, expect: Collection[int] = (), timeout: float = 0.0, budget: int = 0
    ) -> dict[int, JointStatus]:
        """The statuses published since the last call (latest per node); never waits: in
        lockstep the next step publishes, in real time they are published on the spot."""
        report = self.report
        report.clear()
        if self._sim.running and self._posted:
            self.serve(self._sim.time)
        out, self._inbox = self._inbox, {}
        report.flags_fresh.update(out)  # the whole image every cycle, flags included
        report.parsed = len(out)
        return out

    def mailbox(self, node: int, request: MailboxRequest, timeout: float = 0.1) -> MailboxReply:
        """Answer a TMCL request at the simulator's time; a silent node times out."""
        ctrl = self._sim.answering(node) if node in self.nodes else None
        if ctrl is None:
            self.stats.mailbox_timeouts += 1
            raise MailboxTimeout(
                f"node {node}: no reply to TMCL command {request.command} type "
                f"{request.type} within {timeout * 1000:.0f} ms"
            )
        return check_reply(node, request, ctrl.tmcl(request, self._sim.time))

    def close(self) -> None:
        """Stop talking (what is posted later is counted as a send error); never raises."""
        self._closed = True
        self._posted.clear()
