"""NatNet message ids, ports, layouts and the version predicates (reference natnet.md §1-§4).

Everything is little-endian; strings are NUL-terminated. `Version` is a `(major, minor)` tuple.
"""
from __future__ import annotations

import struct

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100

MESSAGE_NAMES = {
    NAT_CONNECT: 'connect', NAT_SERVERINFO: 'server_info', NAT_REQUEST: 'request',
    NAT_RESPONSE: 'response', NAT_REQUEST_MODELDEF: 'request_modeldef',
    NAT_MODELDEF: 'model_def', NAT_REQUEST_FRAMEOFDATA: 'request_frame',
    NAT_FRAMEOFDATA: 'frame', NAT_MESSAGESTRING: 'message_string',
    NAT_DISCONNECT: 'disconnect', NAT_KEEPALIVE: 'keepalive',
    NAT_DISCONNECTBYTIMEOUT: 'disconnect_by_timeout', NAT_ECHOREQUEST: 'echo_request',
    NAT_ECHORESPONSE: 'echo_response', NAT_DISCOVERY: 'discovery',
    NAT_UNRECOGNIZED_REQUEST: 'unrecognized_request',
}

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = '239.255.42.99'
MAX_PACKETSIZE = 65503
RECV_BUFFER_BYTES = 65536

SUPPORTED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1))

HEADER = struct.Struct('<HH')               # iMessage, nDataBytes
RIGID_BODY = struct.Struct('<i8fh')         # id, x y z, qx qy qz qw, meanError, params (38 B)
LABELED_MARKER = struct.Struct('<i4fhf')    # id, x y z, size, params, residual (26 B)
SUFFIX_3 = struct.Struct('<IIdQQQhi')       # 3.x, 4.0 (46 B)
SUFFIX_41 = struct.Struct('<IIdQQQIIhi')    # 4.1+ (54 B)
SERVERINFO_NAME_BYTES = 256
SERVERINFO_TAIL = struct.Struct('<4B4BQHB4B')   # Version, NatNetVersion, f, DataPort, mc, group
SENDER_NAME_BYTES = 256     # sSender in NAT_CONNECT is 256 name + 4 version + 4 NatNet version

RB_TRACKING_VALID = 0x01
FRAME_RECORDING = 0x01
FRAME_MODELS_CHANGED = 0x02

MODELDEF_MARKERSET = 0
MODELDEF_RIGIDBODY = 1
MODELDEF_SKELETON = 2
MODELDEF_FORCEPLATE = 3
MODELDEF_DEVICE = 4
MODELDEF_CAMERA = 5
MODELDEF_ASSET = 6

Version = tuple[int, int]


def has_byte_counts(version: Version) -> bool:
    """`BC`: int32 byte counts after every section count, assets section, precision stamp."""
    major, minor = version[0], version[1]
    return (major == 4 and minor >= 1) or major > 4


def is_v3(version: Version) -> bool:
    """`V3`: high-res suffix stamps, no per-RB marker arrays, labeled-marker residual."""
    return version[0] >= 3


def has_rb_rotation(version: Version) -> bool:
    """`RB_ROT`: MODELDEF rigid-body descriptions carry a rotation offset (4.2+)."""
    major, minor = version[0], version[1]
    return major > 4 or (major == 4 and minor >= 2)


def parse_version(text: str) -> Version:
    """'4.1' -> (4, 1); ValueError naming the value otherwise."""
    parts = str(text).strip().split('.')
    try:
        major, minor = int(parts[0]), int(parts[1]) if len(parts) > 1 else 0
    except ValueError:
        raise ValueError(f'version must look like MAJOR.MINOR, got {text!r}') from None
    if not (0 <= major <= 255 and 0 <= minor <= 255):
        raise ValueError(f'version must look like MAJOR.MINOR, got {text!r}')
    return (major, minor)


def packet(message_id: int, payload: bytes = b'') -> bytes:
    """Header + payload."""
    return HEADER.pack(message_id, len(payload)) + payload
