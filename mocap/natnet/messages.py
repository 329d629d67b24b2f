"""The NatNet packet header and the command-channel messages (port 1510).

Every packet: message id (uint16), payload size (uint16), payload. Clients often
append one NUL after an empty or string payload without counting it (OptiTrack's
own sample does), so a decoder accepts exactly one uncounted trailing NUL.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from enum import IntEnum

from youbot_hil.mocap.natnet.version import Version
from youbot_hil.mocap.natnet.wire import BYTES4, U16, U64, Reader, Writer

HEADER_SIZE = 4
#: Largest payload the uint16 size field can describe [bytes].
MAX_PAYLOAD = 0xFFFF
#: Largest UDP datagram over IPv4 [bytes]; nothing longer can be sent.
MAX_DATAGRAM = 65507
NAME_SIZE = 256
CONNECT_VERSION_OFFSET = 265
CONNECT_PAYLOAD_SIZE = 270


class MessageId(IntEnum):
    """NatNet message ids."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    UNRECOGNIZED_REQUEST = 100


def split_packet(data: bytes | memoryview) -> tuple[int, memoryview]:
    """Return (message id, payload) of one datagram, checking the declared size."""
    view = memoryview(data)
    if len(view) < HEADER_SIZE:
        raise Reader(view, "NatNet packet").fail(
            f"truncated: {len(view)} bytes, header needs {HEADER_SIZE}"
        )
    message_id = U16.unpack_from(view, 0)[0]
    size = U16.unpack_from(view, 2)[0]
    payload = view[HEADER_SIZE:]
    what = f"NatNet message {message_id}"
    if len(payload) < size:
        raise Reader(view, what).fail(
            f"truncated: header says {size} payload bytes, {len(payload)} arrived"
        )
    if len(payload) > size and not (len(payload) == size + 1 and payload[size] == 0):
        raise Reader(view, what).fail(
            f"oversized: header says {size} payload bytes, {len(payload)} arrived"
        )
    return message_id, payload[:size]


def join_packet(message_id: int, payload: bytes, trailing_nul: bool = False) -> bytes:
    """Header + payload (+ one uncounted NUL, as OptiTrack's clients send requests)."""
    w = Writer(f"NatNet message {message_id}")
    if len(payload) > MAX_PAYLOAD or len(payload) + HEADER_SIZE > MAX_DATAGRAM:
        raise w.fail(f"payload of {len(payload)} bytes does not fit one datagram")
    w.u16(message_id, "message id")
    w.u16(len(payload), "payload size")
    w.raw(payload)
    if trailing_nul:
        w.raw(b"\0")
    return bytes(w.buf)


@dataclass(frozen=True)
class ConnectRequest:
    """NAT_CONNECT: "Ping", optionally asking for a stream version (OptiTrack's 270-byte form)."""

    name: str = "Ping"
    requested_version: Version | None = None


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO: who the server is and which stream version it speaks.

    Attributes:
        high_res_clock_frequency: ticks per second of the frame hi-res stamps [Hz] (0: unknown).
        data_port: the server's data port; is_multicast / multicast_group: its data mode.
    """

    application_name: str
    server_version: Version
    natnet_version: Version
    high_res_clock_frequency: int = 0
    data_port: int = 0
    is_multicast: bool = False
    multicast_group: str = "0.0.0.0"


@dataclass(frozen=True)
class Request:
    """NAT_REQUEST: a text command ("Bitstream,4.1", "TimelinePlay", ...)."""

    command: str


@dataclass(frozen=True)
class Response:
    """NAT_RESPONSE: an int32 result code, or a text answer."""

    code: int | None = None
    text: str | None = None


@dataclass(frozen=True)
class MessageString:
    """NAT_MESSAGESTRING: a text message from the server."""

    text: str


@dataclass(frozen=True)
class Empty:
    """A message without payload: keep-alive, disconnect, model or frame request, unrecognized."""

    message_id: MessageId


def encode_connect(request: ConnectRequest) -> bytes:
    """A NAT_CONNECT packet; with a requested version, in OptiTrack's 270-byte layout."""
    w = Writer("NAT_CONNECT")
    if request.requested_version is None:
        w.cstring(request.name, "name")
        return join_packet(MessageId.CONNECT, bytes(w.buf))
    w.fixed_string(request.name, CONNECT_VERSION_OFFSET, "name")
    w.pack(BYTES4, "requested version", *request.requested_version)
    w.raw(b"\0" * (CONNECT_PAYLOAD_SIZE - len(w.buf)))
    return join_packet(MessageId.CONNECT, bytes(w.buf), trailing_nul=True)


def decode_connect(payload: bytes | memoryview) -> ConnectRequest:
    """Decode a NAT_CONNECT payload (either layout)."""
    r = Reader(payload, "NAT_CONNECT")
    if r.remaining >= CONNECT_VERSION_OFFSET + 4:
        name = r.fixed_string(CONNECT_VERSION_OFFSET, "name")
        major, minor, build, rev = r.unpack(BYTES4, "requested version")
        version = None if major == 0 else Version(major, minor, build, rev)
        return ConnectRequest(name, version)
    if r.remaining == 0:
        return ConnectRequest("")
    return ConnectRequest(r.fixed_string(r.remaining, "name"))


def encode_server_info(info: ServerInfo) -> bytes:
    """A NAT_SERVERINFO packet (sender block plus clock frequency and data-port block)."""
    w = Writer("NAT_SERVERINFO")
    w.fixed_string(info.application_name, NAME_SIZE, "application name")
    w.pack(BYTES4, "server version", *info.server_version)
    w.pack(BYTES4, "NatNet version", *info.natnet_version)
    w.pack(U64, "clock frequency", info.high_res_clock_frequency)
    w.pack(U16, "data port", info.data_port)
    w.raw(bytes([int(info.is_multicast)]))
    try:
        group = socket.inet_aton(info.multicast_group)
    except OSError:
        raise w.fail(f"multicast group {info.multicast_group!r} is not an IPv4 address") from None
    w.raw(group)
    return join_packet(MessageId.SERVERINFO, bytes(w.buf))


def decode_server_info(payload: bytes | memoryview) -> ServerInfo:
    """Decode NAT_SERVERINFO; the block after the two versions is optional."""
    r = Reader(payload, "NAT_SERVERINFO")
    name = r.fixed_string(NAME_SIZE, "application name")
    server = Version(*r.unpack(BYTES4, "server version"))
    natnet = Version(*r.unpack(BYTES4, "NatNet version"))
    if r.remaining < 8 + 2 + 1 + 4:
        return ServerInfo(name, server, natnet)
    frequency = r.u64("clock frequency")
    data_port = r.u16("data port")
    is_multicast = r.raw(1, "multicast flag")[0] != 0
    group = socket.inet_ntoa(r.raw(4, "multicast group"))
    return ServerInfo(name, server, natnet, frequency, data_port, is_multicast, group)


def encode_text(message_id: MessageId, text: str) -> bytes:
    """A request, response or message-string packet carrying NUL-terminated text."""
    w = Writer(message_id.name)
    w.cstring(text, "text")
    return join_packet(message_id, bytes(w.buf))


def encode_response_code(code: int) -> bytes:
    """A NAT_RESPONSE carrying an int32 result code (0: success)."""
    w = Writer("NAT_RESPONSE")
    w.i32(code, "result code")
    return join_packet(MessageId.RESPONSE, bytes(w.buf))


def decode_response(payload: bytes | memoryview) -> Response:
    """A 4-byte payload is a result code (as OptiTrack's clients read it); else text."""
    r = Reader(payload, "NAT_RESPONSE")
    if r.remaining == 4:
        return Response(code=r.i32("result code"))
    return Response(text=r.cstring("text"))


def decode_text(payload: bytes | memoryview, what: str) -> str:
    """NUL-terminated text (a missing NUL at the very end is tolerated)."""
    raw = bytes(payload)
    if not raw.endswith(b"\0"):
        raw += b"\0"
    return Reader(raw, what).cstring("text")


def encode_empty(message_id: MessageId, trailing_nul: bool = True) -> bytes:
    """A payload-less message (keep-alive, model request, ...)."""
    return join_packet(message_id, b"", trailing_nul=trailing_nul)
