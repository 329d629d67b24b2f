"""A UDP relay between one agent and the coordinator that can replay a captured datagram.

``python -m youbot_hil.tools.demo.processes.relay --host 127.0.0.1 --upstream HOST:PORT``

prints ``relay agent HOST:PORT control HOST:PORT`` and then forwards every datagram the agent
sends to its ``agent`` port on to ``--upstream`` (the coordinator) from its own upstream
socket, and every datagram that socket receives back to the agent's last address. It
keeps the last datagram the agent sent (the bytes only: it holds no key and cannot build
one). Control datagrams (ASCII, on the control port; each is answered with one JSON line):

- ``freeze``: stop replacing the kept datagram (the parent sends it when it kills the
  agent: the kept one is then a packet of the agent's killed session);
- ``replay``: send the kept datagram upstream once more, as the agent's packets go.
  The answer: ``{"replayed": bytes, "session": "0x..."}`` (the sender session in its
  header, bytes 12-19) or ``{"replayed": 0}`` when nothing was kept.

Used by ``youbot-hil demo --processes`` for ``restart_agent`` faults (docs/link-protocol.md,
"Restart of either side"): the replayed packet of the old session must be refused.
Exit: SIGTERM (or the parent's death, PR_SET_PDEATHSIG set by the parent).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import select
import socket

from youbot_hil.control.link.udp import Address, parse_address

MAX_DATAGRAM = 65_535  # bytes
SESSION_FIELD = slice(12, 20)  # the sender session in a v2 header (docs/link-protocol.md)


class Relay:
    """The relay's three sockets and its kept datagram.

    Args:
        host: the address to bind all three sockets to (the agent's side).
        upstream: where to forward the agent's datagrams (the coordinator).
    """

    def __init__(self, host: str, upstream: Address) -> None:
        self.upstream = upstream
        self.down = _bound(host)
        self.up = _bound(host)
        self.ctl = _bound(host)
        self.agent: Address | None = None
        self.kept: bytes | None = None
        self.frozen = False
        self.forwarded = 0

    def serve_once(self, timeout_s: float = 1.0) -> None:
        """Wait up to ``timeout_s`` [s] and handle what arrived."""
        ready, _, _ = select.select([self.down, self.up, self.ctl], [], [], timeout_s)
        for sock in ready:
            data, addr = sock.recvfrom(MAX_DATAGRAM)
            if sock is self.down:
                self.agent = (str(addr[0]), int(addr[1]))
                if not self.frozen:
                    self.kept = data
                self._send(self.up, data, self.upstream)
            elif sock is self.up and self.agent is not None:
                self._send(self.down, data, self.agent)
            elif sock is self.ctl:
                self._control(data.decode("ascii", errors="replace").strip(), addr)

    def _control(self, word: str, addr: Address) -> None:
        answer: dict[str, object]
        if word == "freeze":
            self.frozen = True
            answer = {"frozen": len(self.kept or b"")}
        elif word == "replay" and self.kept is not None:
            self._send(self.up, self.kept, self.upstream)
            session = int.from_bytes(self.kept[SESSION_FIELD], "little")
            answer = {"replayed": len(self.kept), "session": f"{session:#018x}"}
        elif word == "replay":
            answer = {"replayed": 0}
        else:
            answer = {"error": f"unknown command {word!r}"}
        self._send(self.ctl, json.dumps(answer).encode(), addr)

    def _send(self, sock: socket.socket, data: bytes, addr: Address) -> None:
        # the receiver may be gone (a killed agent): the link's watchdogs decide what it means
        with contextlib.suppress(OSError):
            sock.sendto(data, addr)
            self.forwarded += 1

    def banner(self) -> str:
        """The line the parent waits for."""
        a, c = self.down.getsockname(), self.ctl.getsockname()
        return f"relay agent {a[0]}:{a[1]} control {c[0]}:{c[1]}"


def _bound(host: str) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, 0))
    return sock


def main(argv: list[str] | None = None) -> int:
    """Entry point: serve until killed."""
    ap = argparse.ArgumentParser(description="UDP relay with replay (demo --processes)")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (the agent's side)")
    ap.add_argument("--upstream", required=True, help="HOST:PORT of the coordinator")
    args = ap.parse_args(argv)
    relay = Relay(args.host, parse_address(args.upstream))
    print(relay.banner(), flush=True)
    while True:
        relay.serve_once()


if __name__ == "__main__":
    raise SystemExit(main())
