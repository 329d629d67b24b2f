"""Per-node signing keys: each node (the coordinator, each agent) holds only its own pairs.

The link uses pairwise HMAC-SHA256 keys: one secret per (coordinator, agent i) pair. The
coordinator's file holds one secret per agent; agent i's file holds only its secret with the
coordinator. So a packet that verifies under agent i's secret came from agent i or from the
coordinator, and its header names which (the receiver checks both, and the message kind:
docs/link-protocol.md). A robot that is taken over holds nothing that lets it speak as the
coordinator towards another robot, or as another robot towards the coordinator.

A key file is TOML, one per node, written by ``youbot-hil keygen --group a,b --out DIR``::

    # youbot-hil key file of node "robot_a" (agent, id 1): keep it secret (mode 0600)
    format = "youbot-hil-keys/2"
    node = "robot_a"               # this node's name
    id = 1                         # this node's sender id (the coordinator is 0)
    role = "agent"                 # "agent" or "coordinator"

    [[peer]]                       # one table per (peer, key id); an agent has one peer
    node = "coordinator"
    id = 0
    role = "coordinator"
    key_id = 1                     # 0..65535, sent in every packet header
    secret = "3f9a...64 hex"       # 16..64 bytes as hex, 32 from keygen

A peer may be listed more than once with different key ids (key rotation): the first entry
signs (or the configured ``key_id``), every entry verifies. The file must be a regular file
owned by the running user or root, not group- or world-writable, not world-readable, and not
in a world-writable directory (:func:`check_permissions`); a group-readable file is logged as
a warning. Keys are never printed: :class:`Key`'s repr hides the secret.
"""

from __future__ import annotations

import enum
import logging
import os
import secrets
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from youbot_hil.common.errors import ConfigError
from youbot_hil.common.toml import parse_toml

log = logging.getLogger(__name__)

FORMAT_TAG = "youbot-hil-keys/2"
OLD_FORMAT_TAG = "youbot-hil-keys/1"
MIN_SECRET_BYTES = 16
MAX_SECRET_BYTES = 64
DEFAULT_SECRET_BYTES = 32
MAX_KEY_ID = 0xFFFF
MAX_NODE_ID = 0xFFFF
COORDINATOR_ID = 0
COORDINATOR_NAME = "coordinator"


class Role(enum.Enum):
    """What a node is; it decides which message kinds it may send."""

    COORDINATOR = "coordinator"
    AGENT = "agent"


@dataclass(frozen=True)
class Key:
    """One signing key.

    Attributes:
        key_id: the id carried in packet headers, 0..65535.
        secret: the pairwise secret, 16..64 bytes (hidden from repr).
    """

    key_id: int
    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.key_id, bool) or not isinstance(self.key_id, int):
            raise ConfigError(f"key id must be an integer, got {self.key_id!r}")
        if not 0 <= self.key_id <= MAX_KEY_ID:
            raise ConfigError(f"key id {self.key_id} out of range 0..{MAX_KEY_ID}")
        if not MIN_SECRET_BYTES <= len(self.secret) <= MAX_SECRET_BYTES:
            raise ConfigError(
                f"key {self.key_id}: secret is {len(self.secret)} bytes, "
                f"need {MIN_SECRET_BYTES}..{MAX_SECRET_BYTES}"
            )


def _node_id(value: object, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_NODE_ID:
        raise ConfigError(f"{where}: node id must be an integer 0..{MAX_NODE_ID}, got {value!r}")
    return value


@dataclass(frozen=True)
class Peer:
    """A node this node talks to, and the keys of the pair (first signs, all verify).

    Attributes:
        node_id: the peer's sender id; name: its name; role: what it may send.
    """

    node_id: int
    name: str
    role: Role
    keys: tuple[Key, ...]

    def __post_init__(self) -> None:
        _node_id(self.node_id, f"peer {self.name!r}")
        if not self.keys:
            raise ConfigError(f"peer {self.name!r}: no keys")
        ids = [k.key_id for k in self.keys]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"peer {self.name!r}: duplicate key id in {ids}")

    @property
    def by_id(self) -> dict[int, Key]:
        """The pair's keys by key id."""
        return {k.key_id: k for k in self.keys}

    def signing_key(self, key_id: int | None = None) -> Key:
        """The key with ``key_id`` (the first one when None); ConfigError when absent."""
        if key_id is None:
            return self.keys[0]
        key = self.by_id.get(key_id)
        if key is None:
            have = sorted(self.by_id)
            raise ConfigError(f"peer {self.name!r}: no key id {key_id} (have {have})")
        return key


@dataclass(frozen=True)
class NodeKeys:
    """One node's key file: who it is, and its peers by node id.

    Attributes:
        node_id: this node's sender id; name; role; peers; source: where it was read.
    """

    node_id: int
    name: str
    role: Role
    peers: Mapping[int, Peer]
    source: str = "<keys>"

    def __post_init__(self) -> None:
        where = f"{self.source}: node {self.name!r}"
        _node_id(self.node_id, where)
        if not self.peers:
            raise ConfigError(f"{where}: no peers")
        for pid, peer in self.peers.items():
            if pid != peer.node_id or pid == self.node_id:
                raise ConfigError(f"{where}: bad peer id {pid} ({peer.name!r})")
        roles = {p.role for p in self.peers.values()}
        if self.role is Role.AGENT and (roles != {Role.COORDINATOR} or len(self.peers) != 1):
            raise ConfigError(f"{where}: an agent's file holds exactly one coordinator peer")
        if self.role is Role.COORDINATOR and roles != {Role.AGENT}:
            raise ConfigError(f"{where}: a coordinator's file holds agent peers only")

    def peer(self, node_id: int) -> Peer:
        """The peer with ``node_id``; ConfigError naming the file when absent."""
        peer = self.peers.get(node_id)
        if peer is None:
            raise ConfigError(
                f"{self.source}: node {self.name!r} has no key for node id {node_id} "
                f"(peers: {sorted(self.peers)})"
            )
        return peer

    @property
    def coordinator(self) -> Peer:
        """An agent's one peer, the coordinator; ConfigError for a coordinator's file."""
        if self.role is not Role.AGENT:
            raise ConfigError(f"{self.source}: node {self.name!r} is not an agent")
        return next(iter(self.peers.values()))


def generate_key(key_id: int = 1, n_bytes: int = DEFAULT_SECRET_BYTES) -> Key:
    """A fresh random key from the operating system's CSPRNG."""
    return Key(key_id, secrets.token_bytes(n_bytes))


def agent_node_name(name: str) -> str:
    """The key file node name of robot ``name`` (``a`` -> ``robot_a``)."""
    return f"robot_{name}"


def generate_group(
    agents: Sequence[tuple[str, int]], key_id: int = 1, coordinator_id: int = COORDINATOR_ID
) -> dict[str, NodeKeys]:
    """Fresh pairwise keys for a group: node name -> its keys (coordinator first).

    Args:
        agents: (robot name, agent id) pairs, e.g. ``[("a", 1), ("b", 2)]``.
    """
    ids = [i for _, i in agents]
    names = [n for n, _ in agents]
    if not agents or len(set(ids)) != len(ids) or coordinator_id in ids:
        raise ConfigError(f"agent ids {ids} must be unique and differ from {coordinator_id}")
    if len(set(names)) != len(names) or not all(n and n.isidentifier() for n in names):
        raise ConfigError(f"robot names {names} must be unique identifiers (letters, _, digits)")
    pair = {aid: generate_key(key_id) for aid in ids}
    group: dict[str, NodeKeys] = {
        COORDINATOR_NAME: NodeKeys(
            coordinator_id,
            COORDINATOR_NAME,
            Role.COORDINATOR,
            {aid: Peer(aid, agent_node_name(n), Role.AGENT, (pair[aid],)) for n, aid in agents},
        )
    }
    for n, aid in agents:
        me = agent_node_name(n)
        peer = Peer(coordinator_id, COORDINATOR_NAME, Role.COORDINATOR, (pair[aid],))
        group[me] = NodeKeys(aid, me, Role.AGENT, {coordinator_id: peer})
    return group


def format_node_keys(keys: NodeKeys) -> str:
    """The key file text of ``keys`` (the inverse of :func:`parse_node_keys`)."""
    lines = [
        f'# youbot-hil key file of node "{keys.name}" ({keys.role.value}, id {keys.node_id}): '
        "keep it secret (mode 0600)",
        f'format = "{FORMAT_TAG}"',
        f'node = "{keys.name}"',
        f"id = {keys.node_id}",
        f'role = "{keys.role.value}"',
    ]
    for peer in keys.peers.values():
        for key in peer.keys:
            lines += [
                "",
                "[[peer]]",
                f'node = "{peer.name}"',
                f"id = {peer.node_id}",
                f'role = "{peer.role.value}"',
                f"key_id = {key.key_id}",
                f'secret = "{key.secret.hex()}"',
            ]
    return "\n".join(lines) + "\n"


_TOP = {"format", "node", "id", "role", "peer"}
_PEER = {"node", "id", "role", "key_id", "secret"}


def _role(value: object, where: str) -> Role:
    try:
        return Role(value)
    except ValueError as exc:
        raise ConfigError(f"{where}: role must be 'agent' or 'coordinator', got {value!r}") from exc


def parse_node_keys(text: str, source: str = "<string>") -> NodeKeys:
    """Parse key file text; ConfigError naming ``source`` (and the entry) when malformed."""
    doc = parse_toml(text, source)
    fmt = doc.get("format")
    if fmt == OLD_FORMAT_TAG:
        raise ConfigError(
            f"{source}: a shared group key ({OLD_FORMAT_TAG}) does not bind the sender; make "
            "per-node keys: youbot-hil keygen --group a,b --out DIR (docs/link-protocol.md)"
        )
    if fmt != FORMAT_TAG:
        raise ConfigError(f"{source}: format must be {FORMAT_TAG!r}, got {fmt!r}")
    unknown = set(doc) - _TOP
    if unknown:
        raise ConfigError(f"{source}: unknown top-level entries {sorted(unknown)}")
    name = doc.get("node")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: node (this node's name) is required")
    node_id = _node_id(doc.get("id"), f"{source}: id")
    role = _role(doc.get("role"), f"{source}: role")
    entries = doc.get("peer")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{source}: no [[peer]] tables")
    grouped: dict[int, tuple[str, Role, list[Key]]] = {}
    for i, entry in enumerate(entries):
        pid, pname, prole, key = _parse_peer(entry, f"{source}: peer #{i + 1}")
        if pid in grouped and grouped[pid][:2] != (pname, prole):
            raise ConfigError(f"{source}: peer #{i + 1}: id {pid} listed with another name/role")
        grouped.setdefault(pid, (pname, prole, []))[2].append(key)
    try:
        peers = {pid: Peer(pid, n, r, tuple(ks)) for pid, (n, r, ks) in grouped.items()}
        return NodeKeys(node_id, name, role, peers, source)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(source) else f"{source}: {msg}") from exc


def _parse_peer(entry: Any, where: str) -> tuple[int, str, Role, Key]:
    if not isinstance(entry, dict) or set(entry) != _PEER:
        raise ConfigError(f"{where}: needs exactly {sorted(_PEER)}")
    pname, secret = entry["node"], entry["secret"]
    if not isinstance(pname, str) or not pname:
        raise ConfigError(f"{where}: node must be a name")
    if not isinstance(secret, str):
        raise ConfigError(f"{where}: secret must be a hex string")
    try:
        raw = bytes.fromhex(secret)
    except ValueError as exc:
        raise ConfigError(f"{where}: secret is not hex") from exc
    try:
        key = Key(entry["key_id"], raw)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return _node_id(entry["id"], f"{where}: id"), pname, _role(entry["role"], where), key


def check_permissions(path: Path) -> None:
    """Refuse a key file that others could read or change; warn when the group may read it.

    Refused (ConfigError naming the file and the fix): not a regular file; owned by anyone
    but the running user or root; group- or world-writable; world-readable; in a
    world-writable directory; below a world-writable directory without the sticky bit.
    """
    try:
        st = path.stat()
    except OSError as exc:
        raise ConfigError(f"key file {path}: cannot stat: {exc.strerror}") from exc
    mode = st.st_mode
    if not stat.S_ISREG(mode):
        raise ConfigError(f"key file {path} is not a regular file (a directory or special file)")
    uid = os.geteuid()
    if st.st_uid not in (uid, 0):
        raise ConfigError(
            f"key file {path} is owned by uid {st.st_uid}, not by the running user "
            f"(uid {uid}) or root; run: chown {uid} {path}"
        )
    if mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ConfigError(
            f"key file {path} is group- or world-writable (mode {stat.filemode(mode)}); "
            f"run: chmod 600 {path}"
        )
    if mode & stat.S_IROTH:
        raise ConfigError(
            f"key file {path} is readable by other users (mode {stat.filemode(mode)}); "
            f"run: chmod 600 {path}"
        )
    _check_directories(path)
    if mode & stat.S_IRGRP:
        log.warning("key file %s is group-readable (mode %s)", path, stat.filemode(mode))


def _check_directories(path: Path) -> None:
    parent = path.absolute().parent
    for i, d in enumerate([parent, *parent.parents]):
        try:
            dmode = d.stat().st_mode
        except OSError as exc:
            raise ConfigError(f"key file {path}: cannot stat {d}: {exc.strerror}") from exc
        if not dmode & stat.S_IWOTH:
            continue
        if i == 0 or not dmode & stat.S_ISVTX:
            raise ConfigError(
                f"key file {path} lies in world-writable directory {d} "
                f"(mode {stat.filemode(dmode)}): anyone could replace it; move it to a "
                "private directory (e.g. /etc/youbot-hil, mode 0700)"
            )


def load_node_keys(path: str | os.PathLike[str]) -> NodeKeys:
    """Load one node's key file; ConfigError when missing, unreadable, insecure or malformed."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(
            f"key file {p} does not exist (create the group's files: "
            "youbot-hil keygen --group a,b --out DIR)"
        )
    check_permissions(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"key file {p}: cannot read: {exc}") from exc
    return parse_node_keys(text, str(p))


def write_private(path: str | os.PathLike[str], text: str, force: bool = False) -> None:
    """Write ``text`` to ``path`` with mode 0600 (atomic); refuse to overwrite unless ``force``."""
    p = Path(path)
    if p.exists() and not force:
        raise ConfigError(f"{p} exists; pass --force to overwrite it")
    tmp = p.with_name(f".{p.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(text.encode())
        os.replace(tmp, p)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write key file {p}: {exc.strerror}") from exc


def write_node_keys(path: str | os.PathLike[str], keys: NodeKeys, force: bool = False) -> None:
    """Write one node's key file with mode 0600."""
    write_private(path, format_node_keys(keys), force)


def write_group(
    out_dir: str | os.PathLike[str], group: Mapping[str, NodeKeys], force: bool = False
) -> dict[str, Path]:
    """Write ``<node>.key`` per node into ``out_dir`` (created 0700); node name -> path."""
    d = Path(out_dir)
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create {d}: {exc.strerror}") from exc
    paths = {name: d / f"{name}.key" for name in group}
    if not force:
        existing = [str(p) for p in paths.values() if p.exists()]
        if existing:
            raise ConfigError(f"{', '.join(existing)} exist; pass --force to overwrite")
    for name, keys in group.items():
        write_node_keys(paths[name], keys, force=True)
    return paths
