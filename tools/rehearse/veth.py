"""A private network namespace with a veth pair, for code that puts real frames on a wire
(the EtherCAT tests, ``youbot-hil bench driver``'s EtherCAT figures).

Everything happens inside a namespace the caller creates (``ip netns add``): the veth pair
``veth0``/``veth1`` is created in it and removed with it; no real interface is touched.
:meth:`NetNamespace.entered` moves the calling thread into the namespace for the time of a
``with`` block, so that sockets it opens there (SOEM's, the emulator's) live on the veth;
sockets keep their namespace when the thread leaves. :meth:`NetNamespace.popen` starts a
process inside it (``ip netns exec``).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator, Sequence
from typing import Any

CLONE_NEWNET = 0x40000000
MASTER_IF = "veth0"
EMULATOR_IF = "veth1"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def _setns(fd: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def _remove_stale(prefix: str) -> None:
    """Delete ``prefix-PID-*`` namespaces whose creating process is gone (a killed run)."""
    with contextlib.suppress(OSError):
        for entry in os.listdir("/run/netns"):
            parts = entry.split("-")
            ours = len(parts) == 3 and parts[0] == prefix and parts[1].isdigit()
            if ours and not os.path.exists(f"/proc/{parts[1]}"):
                with contextlib.suppress(subprocess.SubprocessError, OSError):
                    _ip("netns", "del", entry)


def unavailable_reason() -> str | None:
    """Why namespaces with veth pairs cannot be used here, or None when they can."""
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces and raw sockets needs root (CAP_SYS_ADMIN, CAP_NET_RAW)"
    try:
        with NetNamespace() as ns, ns.entered():
            pass
    except (OSError, subprocess.SubprocessError) as exc:
        detail = getattr(exc, "stderr", "") or exc
        return f"network namespaces are not permitted here: {str(detail).strip()}"
    return None


class NetNamespace:
    """``ip netns add`` a fresh namespace holding a veth pair that is up."""

    def __init__(self, prefix: str = "ybecat") -> None:
        self.name = f"{prefix}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._made = False

    def __enter__(self) -> NetNamespace:
        _remove_stale(self.name.split("-", 1)[0])
        _ip("netns", "add", self.name)
        self._made = True
        try:
            _ip("-n", self.name, "link", "set", "lo", "up")
            _ip("-n", self.name, "link", "add", MASTER_IF, "type", "veth", "peer", "name",
                EMULATOR_IF)  # fmt: skip
            for ifname in (MASTER_IF, EMULATOR_IF):
                _ip("-n", self.name, "link", "set", ifname, "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._made:
            with contextlib.suppress(subprocess.SubprocessError, OSError):
                _ip("netns", "del", self.name)
            self._made = False

    @contextlib.contextmanager
    def entered(self) -> Iterator[None]:
        """Run the calling thread inside the namespace for the ``with`` block."""
        with (
            open("/proc/thread-self/ns/net", "rb") as home,
            open(f"/run/netns/{self.name}", "rb") as target,
        ):
            _setns(target.fileno())
            try:
                yield
            finally:
                _setns(home.fileno())

    def popen(self, args: Sequence[str], **kwargs: Any) -> subprocess.Popen[str]:
        """Start ``args`` inside the namespace (text mode pipes by default)."""
        kwargs.setdefault("text", True)
        return subprocess.Popen(["ip", "netns", "exec", self.name, *args], **kwargs)
