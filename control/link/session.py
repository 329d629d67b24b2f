"""One node's end of the signed link: its session, its peers' sessions, freshness, replay.

Each process start picks a random 64-bit session id and counts its packets from 1. Every
packet echoes the newest (session, counter) the sender accepted from its receiver. A receiver
keeps, per peer, the local time at which it sent each of its own recent packets; a packet
that echoes one of them cannot be older than ``now - sent_time``. That bounds every packet's
age on the receiver's own clock: no time is compared between computers (docs/link-protocol.md).

Per packet, in order (each refusal is a :class:`~youbot_hil.control.link.wire.DropReason`, counted
in
:class:`~youbot_hil.control.link.wire.WireStats`, and never acted on):

1. framing and tag under the key of the pair (claimed sender, this node)
   (youbot_hil.control.link.wire);
2. receiver id is this node (MISDIRECTED); the message kind is one its sender's role may
   send: only the coordinator commands, an agent registers and reports (FORBIDDEN);
3. freshness: it echoes this node's current session (else UNPROVEN, the handshake: its
   session and counter are remembered so that our next packet echoes them), a counter we
   sent to that peer (else FUTURE), no longer ago than ``freshness_s`` (else STALE; its
   counter is still echoed, so that both ends recover one round trip after an outage);
4. session: a peer session other than the accepted one is taken (the peer restarted) only
   if its echo is newer than every echo of the accepted session (else OLD_SESSION);
   within a session the counter must rise (REPLAYED / REORDERED, 64-packet window).

So a restarted peer is accepted one round trip after its first packet, and nothing of an
earlier session of it ever again. Per peer, :meth:`Session.sessions` records each session
seen (the local time of its first authentic packet and of its acceptance) and
:meth:`Session.retired_refusals` counts the refused packets of its replaced sessions.
"""

from __future__ import annotations

import secrets
from collections import deque
from dataclasses import dataclass, field

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import WireError
from youbot_hil.control.link.keys import Key, NodeKeys, Peer, Role
from youbot_hil.control.link.wire import (
    COUNTER_MAX,
    DropReason,
    Header,
    Message,
    MsgType,
    Packet,
    PacketError,
    WireStats,
    _drop,
    seal,
    unseal,
)

DEFAULT_FRESHNESS_S = 0.25
REPLAY_BITS = 64
MAX_SENT_RECORD = 4096  # own packets remembered per peer (bounds memory at high rates)
MAX_SESSION_LOG = 16  # sessions of a peer recorded (the newest)

ALLOWED: dict[Role, frozenset[MsgType]] = {
    Role.COORDINATOR: frozenset({MsgType.COMMAND, MsgType.HEARTBEAT}),
    Role.AGENT: frozenset({MsgType.REGISTER, MsgType.REPORT, MsgType.HEARTBEAT}),
}


def new_session_id() -> int:
    """A random, non-zero 64-bit session id (the OS CSPRNG)."""
    while True:
        value = secrets.randbits(64)
        if value:
            return value


@dataclass
class SessionRecord:
    """One session of a peer as this node saw it, on this node's clock.

    Attributes:
        session: the peer's session id.
        first_packet_s: when its first authentic packet (to this node) arrived [s].
        accepted_s: when its first packet was accepted (the handshake done) [s]; None: not
            (yet) accepted.
        first_counter / accepted_counter: the counters of those two packets (how many
            packets the peer sent until the handshake was done: none lost, one round trip).
    """

    session: int
    first_packet_s: float
    accepted_s: float | None = None
    first_counter: int = 0
    accepted_counter: int | None = None


@dataclass
class _PeerState:
    peer: Peer
    signing: Key
    verify: dict[int, Key]
    session: int = 0  # the peer session accepted (0: none yet)
    counter: int = 0  # its newest accepted counter
    heard: int = 0  # its newest authentic counter of that session, accepted or not
    seen: int = 0  # bit d set: counter - d was accepted
    proof_echo: int = 0  # newest of our counters it echoed in an accepted packet
    candidate: tuple[int, int] = (0, 0)  # (session, counter) of its newest unproven packet
    sent: deque[tuple[int, float]] = field(default_factory=deque)  # our (counter, time)
    log: deque[SessionRecord] = field(default_factory=lambda: deque(maxlen=MAX_SESSION_LOG))
    retired: set[int] = field(default_factory=set)  # its sessions replaced by a newer one
    retired_refused: dict[str, int] = field(default_factory=dict)  # their refusals by reason


class Session:
    """This node's session towards all its peers: seals outgoing, opens incoming packets.

    Args:
        keys: this node's key file (youbot_hil.control.link.keys.load_node_keys).
        clock: this node's own clock [s]; never compared with another node's.
        freshness_s: the largest accepted age of a packet, on this clock [s].
        key_id: the key id to sign with (None: each peer's first key).
        session_id: fixed id for reproducible tests (default: random).
    """

    def __init__(
        self,
        keys: NodeKeys,
        clock: Clock,
        freshness_s: float = DEFAULT_FRESHNESS_S,
        key_id: int | None = None,
        session_id: int | None = None,
    ) -> None:
        if not freshness_s > 0:
            raise WireError(f"freshness window must be > 0 s, got {freshness_s}")
        self.keys = keys
        self.node_id = keys.node_id
        self._clock = clock
        self.freshness_s = float(freshness_s)
        self.session_id = new_session_id() if session_id is None else session_id
        if not 0 < self.session_id <= COUNTER_MAX:
            raise WireError(f"session id {self.session_id} must be a non-zero u64")
        self._counter = 1
        self._peers = {
            pid: _PeerState(p, p.signing_key(key_id), p.by_id) for pid, p in keys.peers.items()
        }
        self._lookup = {pid: st.verify for pid, st in self._peers.items()}
        self.stats = WireStats()

    @property
    def peer_ids(self) -> list[int]:
        """The node ids this node has keys for."""
        return list(self._peers)

    def peer_session(self, peer_id: int) -> int:
        """The session of ``peer_id`` accepted last (0: none yet)."""
        return self._peers[peer_id].session

    def echo(self, peer_id: int) -> tuple[int, int]:
        """The (session, counter) of ``peer_id`` that our next packet to it echoes."""
        st = self._peers[peer_id]
        return (st.session, max(st.counter, st.heard)) if st.session else st.candidate

    def sessions(self, peer_id: int) -> list[SessionRecord]:
        """The sessions of ``peer_id`` seen, oldest first (at most MAX_SESSION_LOG)."""
        return list(self._peers[peer_id].log)

    def retired_refusals(self, peer_id: int) -> dict[str, int]:
        """Refused packets of replaced sessions of ``peer_id`` (replays), by reason."""
        return dict(self._peers[peer_id].retired_refused)

    @property
    def next_counter(self) -> int:
        """The counter our next packet carries."""
        return self._counter

    # --- send -----------------------------------------------------------------------------
    def seal(self, msg: Message, peer_id: int) -> bytes:
        """The signed bytes of ``msg`` for ``peer_id``; WireError if invalid or unknown."""
        st = self._peers.get(peer_id)
        if st is None:
            raise WireError(f"node {self.node_id}: no key for peer {peer_id}")
        if msg.TYPE not in ALLOWED[self.keys.role]:
            raise WireError(f"a {self.keys.role.value} does not send {msg.TYPE.name}")
        if self._counter > COUNTER_MAX:
            raise WireError("session counter exhausted: restart the node")
        echo = self.echo(peer_id)
        header = Header(
            msg.TYPE, st.signing.key_id, self.node_id, peer_id,
            self.session_id, self._counter, echo[0], echo[1],
        )  # fmt: skip
        data = seal(msg, st.signing, header)
        now = self._clock.now()
        st.sent.append((self._counter, now))
        while len(st.sent) > MAX_SENT_RECORD or now - st.sent[0][1] > self.freshness_s:
            st.sent.popleft()
        self._counter += 1
        return data

    # --- receive --------------------------------------------------------------------------
    def open(self, data: bytes) -> Packet:
        """The verified packet; PacketError (counted in ``stats``) when refused."""
        try:
            packet = unseal(bytes(data), self._lookup)
            self._admit(packet.header)
        except PacketError as exc:
            self.stats.add(exc.reason, exc.sender_id)
            raise
        self.stats.accepted += 1
        return packet

    def accept(self, data: bytes) -> Packet | None:
        """The verified packet, or None when refused (and counted)."""
        try:
            return self.open(data)
        except PacketError:
            return None

    def _admit(self, h: Header) -> None:
        st = self._peers[h.sender_id]
        sender = h.sender_id
        if h.receiver_id != self.node_id:
            raise _drop(DropReason.MISDIRECTED, f"for node {h.receiver_id}", sender)
        if h.msg_type not in ALLOWED[st.peer.role]:
            why = f"a {st.peer.role.value} may not send {h.msg_type.name}"
            raise _drop(DropReason.FORBIDDEN, why, sender)
        now = self._clock.now()
        if h.session != st.session and all(r.session != h.session for r in st.log):
            st.log.append(SessionRecord(h.session, now, first_counter=h.counter))  # seen
        try:
            self._admit_authentic(st, h, now)
        except PacketError as exc:
            if h.session in st.retired:
                key = exc.reason.value
                st.retired_refused[key] = st.retired_refused.get(key, 0) + 1
            raise

    def _admit_authentic(self, st: _PeerState, h: Header, now: float) -> None:
        sender = h.sender_id
        try:
            self._check_fresh(st, h)
        except PacketError:
            if h.session == st.session:  # authentic: echo it, so that the peer can prove
                st.heard = max(st.heard, h.counter)  # our next packet (outage recovery)
            raise
        if h.session != st.session:
            if st.session and h.echo_counter <= st.proof_echo:
                raise _drop(DropReason.OLD_SESSION, f"session {h.session:#x} is older", sender)
            if st.session:
                st.retired.add(st.session)
            st.session, st.counter, st.seen, st.heard = h.session, h.counter, 1, h.counter
            st.proof_echo = h.echo_counter
            self.stats.sessions += 1
            for record in st.log:
                if record.session == h.session and record.accepted_s is None:
                    record.accepted_s, record.accepted_counter = now, h.counter
            return
        self._check_counter(st, h)
        st.proof_echo = max(st.proof_echo, h.echo_counter)

    def _check_fresh(self, st: _PeerState, h: Header) -> None:
        sender = h.sender_id
        if h.echo_session != self.session_id:
            if h.session != st.session:
                st.candidate = (h.session, h.counter)
            raise _drop(DropReason.UNPROVEN, "echoes no packet of this session yet", sender)
        if h.echo_counter >= self._counter:
            raise _drop(DropReason.FUTURE, f"echoes counter {h.echo_counter}, never sent", sender)
        sent_at = _sent_time(st.sent, h.echo_counter)
        age = None if sent_at is None else self._clock.now() - sent_at
        if age is None or age > self.freshness_s:
            shown = "unknown" if age is None else f"{1e3 * age:.0f} ms"
            raise _drop(DropReason.STALE, f"echo older than the window ({shown})", sender)

    @staticmethod
    def _check_counter(st: _PeerState, h: Header) -> None:
        if h.counter > st.counter:
            shift = h.counter - st.counter
            st.seen = ((st.seen << shift) | 1) & ((1 << REPLAY_BITS) - 1) if shift < 64 else 1
            st.counter = h.counter
            return
        diff = st.counter - h.counter
        if diff >= REPLAY_BITS or (st.seen >> diff) & 1:
            raise _drop(DropReason.REPLAYED, f"counter {h.counter} seen", h.sender_id)
        raise _drop(DropReason.REORDERED, f"counter {h.counter} < {st.counter}", h.sender_id)


def _sent_time(sent: deque[tuple[int, float]], counter: int) -> float | None:
    """The send time of our packet ``counter`` in ``sent`` (ascending counters), or None."""
    lo, hi = 0, len(sent)
    while lo < hi:
        mid = (lo + hi) // 2
        if sent[mid][0] < counter:
            lo = mid + 1
        else:
            hi = mid
    if lo < len(sent) and sent[lo][0] == counter:
        return sent[lo][1]
    return None


def is_handshake(exc: PacketError) -> bool:
    """True for an authentic packet refused only because the handshake is not done."""
    return exc.reason is DropReason.UNPROVEN
