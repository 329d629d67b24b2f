"""The one NatNet codec (OptiTrack Motive streaming), both directions, NatNet 3.x and 4.x.

Pure functions from typed messages to bytes and back; no sockets here. The client
(:mod:`youbot_hil.mocap.client`) and the simulated Motive
(:mod:`youbot_hil.sim_backend.mocap_server`) both use it. Every malformed input raises
:class:`~youbot_hil.common.errors.NatNetDecodeError` with context.
"""

from __future__ import annotations

from youbot_hil.common.errors import NatNetDecodeError
from youbot_hil.mocap.natnet.frame import (
    AnalogDevice,
    Asset,
    AssetMarker,
    AssetRigidBody,
    FrameOfData,
    LabeledMarker,
    MarkerSet,
    RigidBody,
    Skeleton,
    decode_frame,
    encode_frame,
)
from youbot_hil.mocap.natnet.messages import (
    MAX_DATAGRAM,
    ConnectRequest,
    Empty,
    MessageId,
    MessageString,
    Request,
    Response,
    ServerInfo,
    decode_connect,
    decode_response,
    decode_server_info,
    decode_text,
    encode_connect,
    encode_empty,
    encode_response_code,
    encode_server_info,
    encode_text,
    join_packet,
    split_packet,
)
from youbot_hil.mocap.natnet.modeldef import (
    MarkerSetDescription,
    ModelDefinitions,
    OtherDescription,
    RigidBodyDescription,
    RigidBodyMarker,
    decode_model_definitions,
    encode_model_definitions,
)
from youbot_hil.mocap.natnet.version import DEFAULT_VERSION, Version, check_version
from youbot_hil.mocap.natnet.wire import NatNetEncodeError

Message = (
    FrameOfData
    | ModelDefinitions
    | ServerInfo
    | ConnectRequest
    | Request
    | Response
    | MessageString
    | Empty
)

_EMPTY_IDS = (
    MessageId.KEEPALIVE,
    MessageId.DISCONNECT,
    MessageId.REQUEST_MODELDEF,
    MessageId.REQUEST_FRAMEOFDATA,
    MessageId.UNRECOGNIZED_REQUEST,
)


def decode_packet(data: bytes | memoryview, version: Version = DEFAULT_VERSION) -> Message:
    """Decode one datagram; frames and model definitions are read at stream ``version``.

    Raises NatNetDecodeError for truncated, oversized, malformed or unknown packets.
    """
    message_id, payload = split_packet(data)
    if message_id == MessageId.FRAMEOFDATA:
        return decode_frame(payload, version)
    if message_id == MessageId.MODELDEF:
        return decode_model_definitions(payload, version)
    if message_id == MessageId.SERVERINFO:
        return decode_server_info(payload)
    if message_id == MessageId.CONNECT:
        return decode_connect(payload)
    if message_id == MessageId.REQUEST:
        return Request(decode_text(payload, "NAT_REQUEST"))
    if message_id == MessageId.RESPONSE:
        return decode_response(payload)
    if message_id == MessageId.MESSAGESTRING:
        return MessageString(decode_text(payload, "NAT_MESSAGESTRING"))
    if message_id in _EMPTY_IDS:
        return Empty(MessageId(message_id))
    raise NatNetDecodeError(f"NatNet packet: unknown message id {message_id}")


def encode_frame_packet(frame: FrameOfData, version: Version = DEFAULT_VERSION) -> bytes:
    """A complete NAT_FRAMEOFDATA datagram."""
    return join_packet(MessageId.FRAMEOFDATA, encode_frame(frame, version))


def encode_model_definitions_packet(
    defs: ModelDefinitions, version: Version = DEFAULT_VERSION
) -> bytes:
    """A complete NAT_MODELDEF datagram."""
    return join_packet(MessageId.MODELDEF, encode_model_definitions(defs, version))


__all__ = [
    "DEFAULT_VERSION",
    "MAX_DATAGRAM",
    "AnalogDevice",
    "Asset",
    "AssetMarker",
    "AssetRigidBody",
    "ConnectRequest",
    "Empty",
    "FrameOfData",
    "LabeledMarker",
    "MarkerSet",
    "MarkerSetDescription",
    "Message",
    "MessageId",
    "MessageString",
    "ModelDefinitions",
    "NatNetDecodeError",
    "NatNetEncodeError",
    "OtherDescription",
    "Request",
    "Response",
    "RigidBody",
    "RigidBodyDescription",
    "RigidBodyMarker",
    "ServerInfo",
    "Skeleton",
    "Version",
    "check_version",
    "decode_connect",
    "decode_frame",
    "decode_model_definitions",
    "decode_packet",
    "decode_response",
    "decode_server_info",
    "decode_text",
    "encode_connect",
    "encode_empty",
    "encode_frame",
    "encode_frame_packet",
    "encode_model_definitions",
    "encode_model_definitions_packet",
    "encode_response_code",
    "encode_server_info",
    "encode_text",
    "join_packet",
    "split_packet",
]
