"""``youbot-hil mocap-sim`` (a simulated Motive streaming fixed bodies) and
``youbot-hil mocap-echo`` (print what any NatNet server streams, with rates)."""

from __future__ import annotations

import argparse
import time
from collections import Counter

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import ConfigError
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.client_config import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    ClientConfig,
)
from youbot_hil.mocap.natnet import FrameOfData
from youbot_hil.mocap.transform import MocapTransform
from youbot_hil.sim_backend.mocap_server import (
    SimBody,
    SimMocapConfig,
    SimMocapServer,
    SimMocapSocketServer,
)
from youbot_hil.tools.cli import args as cli_args


def configure_sim(sim: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil mocap-sim``."""
    _connection_options(sim)
    sim.add_argument(
        "--rate",
        type=cli_args.real(1.0, 1000.0, unit="Hz"),
        default=120.0,
        metavar="HZ",
        help="frame rate [Hz]",
    )
    sim.add_argument(
        "--body",
        action="append",
        default=[],
        type=parse_body,
        metavar="ID:X,Y,Z[,QX,QY,QZ,QW]",
        help="a rigid body in MoCap coordinates [m], as on the wire (repeatable)",
    )
    sim.add_argument(
        "--duration", type=cli_args.DURATION, default=None, help="stop after this long [s]"
    )
    sim.set_defaults(func=run_sim)


def configure_echo(echo: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil mocap-echo``."""
    _connection_options(echo)
    echo.add_argument("--server", default="127.0.0.1", help="server address (default %(default)s)")
    echo.add_argument(
        "--duration", type=cli_args.DURATION, default=None, help="stop after this long [s]"
    )
    echo.add_argument(
        "--count", type=cli_args.integer(1, 10**9), default=None, help="stop after this many frames"
    )
    echo.set_defaults(func=run_echo)


def _connection_options(parser: argparse.ArgumentParser) -> None:
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument(
        "--multicast",
        metavar="GROUP",
        default=None,
        help=f"multicast data to GROUP (default {DEFAULT_MULTICAST_GROUP})",
    )
    mode.add_argument("--unicast", metavar="HOST", default=None, help="unicast via HOST")
    parser.add_argument(
        "--command-port", type=cli_args.PORT, default=DEFAULT_COMMAND_PORT, metavar="P"
    )
    parser.add_argument("--data-port", type=cli_args.PORT, default=DEFAULT_DATA_PORT, metavar="P")
    parser.add_argument(
        "--interface", default="127.0.0.1", help="local interface for multicast (%(default)s)"
    )


def parse_body(text: str) -> SimBody:
    """``ID:X,Y,Z[,QX,QY,QZ,QW]`` -> a SimBody named ``body<ID>``."""
    body_id, sep, rest = text.partition(":")
    try:
        values = [float(v) for v in rest.split(",")]
        number = int(body_id)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"bad body {text!r}: want ID:X,Y,Z[,QX,QY,QZ,QW]"
        ) from None
    if not sep or len(values) not in (3, 7):
        raise argparse.ArgumentTypeError(f"bad body {text!r}: want 3 or 7 numbers after ID:")
    orientation = tuple(values[3:]) if len(values) == 7 else (0.0, 0.0, 0.0, 1.0)
    return SimBody(number, f"body{number}", (values[0], values[1], values[2]), orientation)  # type: ignore[arg-type]


def run_sim(args: argparse.Namespace) -> int:
    """Serve until interrupted (or ``--duration``)."""
    host = args.unicast or args.interface
    group = None if args.unicast else (args.multicast or DEFAULT_MULTICAST_GROUP)
    bodies = args.body or [SimBody(1, "body1")]
    server = SimMocapServer(bodies, WallClock(), SimMocapConfig(rate_hz=args.rate))
    sockets = SimMocapSocketServer(server, host, args.command_port, args.data_port, group,
                                   args.interface)  # fmt: skip
    mode = f"multicast {group}:{args.data_port}" if group else "unicast"
    print(f"mocap-sim: {len(bodies)} bodies at {args.rate} Hz, commands on "
          f"{host}:{args.command_port}, {mode}", flush=True)  # fmt: skip
    try:
        sockets.run(args.duration)
    finally:
        sockets.stop()
    return 0


def run_echo(args: argparse.Namespace) -> int:
    """Connect, then print each body's pose and rate about once a second."""
    if (args.count is not None and args.count < 1) or (
        args.duration is not None and args.duration <= 0
    ):
        raise ConfigError("mocap-echo: --count and --duration must be positive")
    group = None if args.unicast else (args.multicast or DEFAULT_MULTICAST_GROUP)
    local = args.unicast or args.interface
    config = ClientConfig(server_address=args.server, local_address=local, multicast_group=group,
                          command_port=args.command_port, data_port=args.data_port,
                          transform=MocapTransform())  # fmt: skip
    client = NatNetClient(config, WallClock())
    echo = _Echo()
    client.frame_listeners.append(echo.frame)
    client.every_frame = True  # the echo shows every frame, not the newest per poll
    info = client.connect(timeout=3.0)
    print(f"mocap-echo: {info.application_name} {info.server_version}, NatNet "
          f"{info.natnet_version}", flush=True)  # fmt: skip
    try:
        _echo_loop(client, echo, args.duration, args.count)
    finally:
        client.close()
    return 0


class _Echo:
    """Counts frames per body and remembers each body's last line."""

    def __init__(self) -> None:
        self.frames = 0
        self.seen: Counter[int] = Counter()
        self.lines: dict[int, str] = {}

    def frame(self, frame: FrameOfData, received_at: float) -> None:
        self.frames += 1
        for b in frame.rigid_bodies:
            self.seen[b.id] += 1
            state = "tracked" if b.tracking_valid else "LOST"
            self.lines[b.id] = (
                f"id {b.id} pos {_fmt(b.position)} quat {_fmt(b.orientation)} {state} "
                f"frame {frame.frame_number}"
            )

    def report(self, window: float) -> None:
        for body_id in sorted(self.lines):
            rate = self.seen[body_id] / window if window > 0 else 0.0
            print(f"{self.lines[body_id]}  {rate:6.1f} Hz", flush=True)
        self.seen.clear()


def _echo_loop(
    client: NatNetClient, echo: _Echo, duration: float | None, count: int | None
) -> None:
    start = last = time.monotonic()
    while duration is None or time.monotonic() - start < duration:
        client.poll(0.05)
        now = time.monotonic()
        done = count is not None and echo.frames >= count
        if now - last >= 1.0 or done:
            echo.report(now - last)
            last = now
        if done:
            return


def _fmt(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:+.4f}" for v in values) + ")"
