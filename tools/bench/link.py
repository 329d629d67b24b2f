"""``youbot-hil bench link``: the receive cost of one datagram, pairwise HMAC vs Ed25519.

Per datagram (a full agent report, the largest packet of the base rate): verifying its
HMAC-SHA256 tag (what the link does), the whole ``Session.open`` (tag, parse, session
checks), and, for comparison, verifying an Ed25519 signature over the same bytes when the
``cryptography`` package is installed (it is not a dependency). Figures only, never
pass/fail; median and p99 of ``--repeat`` batches, per datagram [us].
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import hmac
import importlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.common.clock import VirtualClock
from youbot_hil.control.link.keys import generate_group
from youbot_hil.control.link.session import Session
from youbot_hil.control.link.udp import UdpTransport
from youbot_hil.control.link.wire import (
    Action,
    AgentReport,
    AgentStatus,
    CoordinatorCommand,
    PacketError,
)
from youbot_hil.tools.bench.stats import write_json
from youbot_hil.tools.cli import args as cli_args


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil bench link``."""
    p.add_argument("--json", type=Path, help="also write the figures as JSON")
    p.add_argument("--n", type=cli_args.integer(1, 10**7), default=2000,
                   help="datagrams per batch")  # fmt: skip
    p.add_argument("--repeat", type=cli_args.integer(1, 10**5), default=15, help="batches")
    p.set_defaults(func=run)


def _per_item_us(fn: Callable[[], None], n: int, repeat: int) -> dict[str, float]:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append(1e6 * (time.perf_counter() - t0) / n)
    arr = np.asarray(samples)
    return {"median_us": float(np.median(arr)), "p99_us": float(np.percentile(arr, 99))}


def link_costs(n: int = 2000, repeat: int = 15) -> dict[str, Any]:
    """Verify costs per datagram [us] and the datagram size [bytes]."""
    group = generate_group([("a", 1), ("b", 2)])
    clock = VirtualClock(0.0)
    coord, agent = Session(group["coordinator"], clock), Session(group["robot_a"], clock)
    report = AgentReport.from_arrays(
        1, 0.0, np.zeros(6), np.eye(6), np.zeros(3), (0, 0, 0, 1), AgentStatus.ACTIVE
    )
    coord.accept(agent.seal(report, 0))  # handshake
    agent.accept(
        coord.seal(CoordinatorCommand(1, 0.0, Action.IDLE, False, (0.0,) * 6, (0.0,) * 6), 1)
    )
    packets = [agent.seal(report, 0) for _ in range(n * repeat + 1)]
    data = packets[0]
    secret = group["robot_a"].coordinator.keys[0].secret
    body, tag = data[:-16], data[-16:]

    def verify_hmac() -> None:
        hmac.compare_digest(hmac.new(secret, body, hashlib.sha256).digest()[:16], tag)

    it = iter(packets[1:])

    def session_open() -> None:
        coord.open(next(it))

    out: dict[str, Any] = {
        "datagram_bytes": len(data),
        "hmac_sha256_verify": _per_item_us(verify_hmac, n, repeat),
        "session_open": _per_item_us(session_open, n, repeat),
    }
    out["ed25519_verify"] = _ed25519(body, n, repeat)
    out.update(_junk_costs(coord, body, n, repeat))
    return out


def _junk_costs(coord: Session, body: bytes, n: int, repeat: int) -> dict[str, Any]:
    """Cost of refusing junk per datagram [us]: random bytes (refused at the header), a
    forged report (valid header, bad tag: refused after HMAC), and the whole UDP path
    (sendto + drain + refusal) on 127.0.0.1."""
    rng = np.random.default_rng(0)
    garbage = [bytes(rng.integers(0, 256, 472, dtype=np.uint8)) for _ in range(64)]
    forged = body + bytes(16)
    junk = iter(garbage * (n * repeat // 64 + 2))

    def refuse(data: bytes) -> None:
        with contextlib.suppress(PacketError):
            coord.open(data)

    rx, tx = UdpTransport(("127.0.0.1", 0)), UdpTransport(("127.0.0.1", 0))
    burst = garbage * 7  # 448 datagrams: 0.75 base tick of a 30,000/s flood

    def udp_path() -> None:
        for data in burst:
            tx.send(data, rx.address)
        for data, _addr in rx.recv():
            refuse(data)

    try:
        path = _per_item_us(udp_path, max(n // len(burst), 1), repeat)
    finally:
        rx.close()
        tx.close()
    scale = 1.0 / len(burst)
    return {
        "junk_reject_random": _per_item_us(lambda: refuse(next(junk)), n, repeat),
        "junk_reject_bad_tag": _per_item_us(lambda: refuse(forged), n, repeat),
        "junk_udp_send_drain_reject": {k: v * scale for k, v in path.items()},
    }


def _ed25519(body: bytes, n: int, repeat: int) -> dict[str, float] | str:
    try:
        ed = importlib.import_module("cryptography.hazmat.primitives.asymmetric.ed25519")
    except ImportError:
        return "not measured: pip install cryptography"
    private = ed.Ed25519PrivateKey.generate()
    public = private.public_key()
    signature = private.sign(body)

    def verify() -> None:
        public.verify(signature, body)

    return _per_item_us(verify, max(1, n // 4), repeat)


def run(args: argparse.Namespace) -> int:
    """Print the figures (and write JSON)."""
    figures = link_costs(args.n, args.repeat)
    print(f"datagram (agent report): {figures['datagram_bytes']} bytes")
    names = ("hmac_sha256_verify", "session_open", "ed25519_verify", "junk_reject_random",
             "junk_reject_bad_tag", "junk_udp_send_drain_reject")  # fmt: skip
    for name in names:
        v = figures[name]
        shown = v if isinstance(v, str) else f"{v['median_us']:.2f} us (p99 {v['p99_us']:.2f})"
        print(f"{name:26s} {shown}")
    if args.json is not None:
        write_json(args.json, figures)
    return 0
