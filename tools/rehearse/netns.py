"""A private LAN of network namespaces on this machine, for ``youbot-hil rehearse``.

One namespace ``<prefix>-lan`` holds a bridge ``br0`` (multicast snooping off, so NatNet
multicast floods like on a dumb switch) with the address ``10.77.0.254/24`` (where the
rehearsal's own status socket listens). Each host is a namespace ``<prefix>-<host>`` whose
``eth0`` is one end of a veth pair; the other end is a port of the bridge. Every interface
is created inside a namespace made here: nothing touches the root namespace's interfaces or
routes, so no packet (multicast included) can reach a real network.

``<prefix>`` is ``yhr<pid>`` of the process that made it: parallel runs never collide, and
:func:`remove_stale` deletes namespaces (and their processes) of processes that died.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import socket
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from youbot_hil.common.errors import YoubotHilError

PREFIX = "yhr"
SUBNET = "10.77.0"  # /24: hosts .1 .. .253, the bridge .254
BRIDGE_ADDRESS = f"{SUBNET}.254"
NETNS_DIR = Path("/run/netns")
CLONE_NEWNET = 0x40000000
CMD_TIMEOUT_S = 10.0  # one `ip` command must finish within this [s]
_STALE = re.compile(rf"^{PREFIX}(\d+)-")


class NamespaceError(YoubotHilError):
    """A namespace could not be made, used or removed."""


class NotPermittedError(NamespaceError):
    """This machine does not let us make network and time namespaces."""


def _ip(*args: str) -> str:
    try:
        done = subprocess.run(
            ["ip", *args], capture_output=True, text=True, timeout=CMD_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NamespaceError(f"ip {' '.join(args)}: {exc}") from exc
    if done.returncode != 0:
        raise NamespaceError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done.stdout


def check_permitted() -> None:
    """Raise NotPermittedError (with the reason) unless we can make network and time
    namespaces: root (CAP_SYS_ADMIN) with ``ip`` and ``unshare`` (util-linux >= 2.36)."""
    missing = [tool for tool in ("ip", "unshare") if shutil.which(tool) is None]
    if missing:
        raise NotPermittedError(f"rehearse needs {' and '.join(missing)} on PATH")
    if os.geteuid() != 0:
        raise NotPermittedError(
            "rehearse needs root: `ip netns` and `unshare --time --monotonic` need "
            "CAP_SYS_ADMIN in the initial user namespace (run with sudo)"
        )
    if not Path("/proc/self/ns/time").exists():
        raise NotPermittedError("this kernel has no time namespaces (Linux >= 5.6 needed)")
    probe = f"{PREFIX}{os.getpid()}-probe"
    try:
        _ip("netns", "add", probe)
    except NamespaceError as exc:
        raise NotPermittedError(f"cannot make a network namespace: {exc}") from None
    try:
        done = subprocess.run(
            ["ip", "netns", "exec", probe, "unshare", "--time", "--monotonic=1", "true"],
            capture_output=True, text=True, timeout=CMD_TIMEOUT_S, check=False,
        )  # fmt: skip
        if done.returncode != 0:
            raise NotPermittedError(f"cannot make a time namespace: {done.stderr.strip()}")
    finally:
        _delete(probe)


@dataclass(frozen=True)
class Host:
    """One simulated computer: its namespace, its LAN address, its clock offset [s] and the
    CPUs its processes run on (empty: any)."""

    name: str
    netns: str
    address: str
    clock_offset_s: float
    cpus: tuple[int, ...] = ()


@dataclass
class Lan:
    """The bridge namespace and the hosts joined to it (see the module docstring).

    Args:
        prefix: the namespaces' name prefix (default ``yhr<pid>``).
    """

    prefix: str = field(default_factory=lambda: f"{PREFIX}{os.getpid()}")
    hosts: list[Host] = field(default_factory=list)
    made: list[str] = field(default_factory=list)

    @property
    def lan(self) -> str:
        """The bridge's namespace."""
        return f"{self.prefix}-lan"

    def open(self) -> None:
        """Make the bridge namespace."""
        self._add(self.lan)
        _ip("-n", self.lan, "link", "set", "lo", "up")
        _ip("-n", self.lan, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        _ip("-n", self.lan, "addr", "add", f"{BRIDGE_ADDRESS}/24", "dev", "br0")
        _ip("-n", self.lan, "link", "set", "br0", "up")

    def add_host(self, name: str, clock_offset_s: float, cpus: tuple[int, ...] = ()) -> Host:
        """A new host on the LAN: namespace, veth to the bridge, address, multicast route;
        its processes run on ``cpus`` (empty: on any CPU)."""
        index = len(self.hosts) + 1
        ns = f"{self.prefix}-{name}"
        self._add(ns)
        port = f"p{index}"
        _ip("-n", self.lan, "link", "add", port, "type", "veth", "peer", "name", "eth0",
            "netns", ns)  # fmt: skip
        _ip("-n", self.lan, "link", "set", port, "master", "br0")
        _ip("-n", self.lan, "link", "set", port, "up")
        address = f"{SUBNET}.{index}"
        _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
        _ip("-n", ns, "link", "set", "eth0", "up")
        _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
        host = Host(name, ns, address, clock_offset_s, cpus)
        self.hosts.append(host)
        return host

    def add_veth(self, host: Host, a: str, b: str) -> None:
        """A veth pair ``a``/``b`` (up, no address) inside ``host``'s namespace: a private
        wire within one host (its robot's EtherCAT chain); it goes with the namespace."""
        _ip("-n", host.netns, "link", "add", a, "type", "veth", "peer", "name", b)
        for ifname in (a, b):
            _ip("-n", host.netns, "link", "set", ifname, "up")

    def add_loopback_route(self, host: Host, group: str) -> None:
        """Multicast to ``group`` (one IPv4 address) stays on ``host``'s loopback: a bus
        private to the host (its robot's CAN bus over udp_multicast), more specific than
        the LAN's 224.0.0.0/4 route, so none of its datagrams reaches the bridge."""
        _ip("-n", host.netns, "route", "add", f"{group}/32", "dev", "lo")

    def command(self, host: Host, argv: list[str]) -> list[str]:
        """``argv`` run in ``host``'s network namespace on its own monotonic clock (and on
        its CPUs, when it has some)."""
        off = str(round(host.clock_offset_s))  # whole seconds
        pin = ["taskset", "-c", ",".join(map(str, host.cpus))] if host.cpus else []
        return ["ip", "netns", "exec", host.netns, *pin, "unshare", "--time",
                f"--monotonic={off}", f"--boottime={off}", *argv]  # fmt: skip

    def udp_socket(self, port: int = 0) -> socket.socket:
        """A UDP socket bound to the bridge's address, inside the LAN namespace."""
        return socket_in(self.lan, (BRIDGE_ADDRESS, port))

    def close(self) -> None:
        """Kill every process left in our namespaces and delete them; never raises."""
        for ns in reversed(self.made):
            _delete(ns)
        self.made.clear()

    def _add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.made.append(ns)


def socket_in(netns: str, address: tuple[str, int]) -> socket.socket:
    """A non-blocking UDP socket made (and bound) inside ``netns``; the caller's thread
    returns to its own namespace before this returns."""
    libc = ctypes.CDLL(None, use_errno=True)
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        target = os.open(str(NETNS_DIR / netns), os.O_RDONLY)
        try:
            if libc.setns(target, CLONE_NEWNET) != 0:
                raise NamespaceError(f"setns {netns}: {os.strerror(ctypes.get_errno())}")
            try:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind(address)
            finally:
                if libc.setns(own, CLONE_NEWNET) != 0:  # pragma: no cover - cannot fail
                    raise NamespaceError(f"setns back: {os.strerror(ctypes.get_errno())}")
        finally:
            os.close(target)
    finally:
        os.close(own)
    sock.setblocking(False)
    return sock


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _delete(ns: str) -> None:
    """Kill the processes in ``ns`` (SIGKILL) and delete it; never raises."""
    try:
        pids = _ip("netns", "pids", ns).split()
    except NamespaceError:
        pids = []
    for pid in pids:
        with contextlib.suppress(OSError, ValueError):
            os.kill(int(pid), signal.SIGKILL)
    with contextlib.suppress(NamespaceError):
        _ip("netns", "del", ns)


def remove_stale() -> list[str]:
    """Delete the rehearsal namespaces whose creating process is gone; their names."""
    try:
        listing = _ip("netns", "list")
    except NamespaceError:
        return []
    removed = []
    for line in listing.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _STALE.match(name)
        if m and not _pid_alive(int(m.group(1))):
            _delete(name)
            removed.append(name)
    return removed
