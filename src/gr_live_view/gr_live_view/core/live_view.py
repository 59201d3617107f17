"""Watching a run live: the Foxglove server's settings and what the viewer draws (ROS-free).

- `FoxgloveConfig`: the parameter schema of the `foxglove_server` node (bind address, port,
  client publishing, the per-client send queue).
- `ros2msg_schema(type)`: the (name, encoding, data) a ROS 2 channel is advertised with, as
  foxglove_bridge does: `pkg/msg/Type`, `ros2msg`, the `.msg` text with its dependencies.
- `MarkersConfig` + `geodesic_xy`, `membrane_mesh`, `realizable_band`: the prediction drawn beside
  the robot by the `prediction_markers` node (nodes/prediction_markers.py).
- `to_native` / `coerce_for`: parameter values between rclpy and the Foxglove protocol.
- `LinkFrames` / `read_frames`: the frames gr-bringup sends its server process on the child's
  stdin (nodes/foxglove_link.py): the graph's time, the topics it serves and their messages.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
import math
import struct
from typing import Any, BinaryIO, Iterator, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields
import numpy as np

LOOPBACK = '127.0.0.1'


@dataclass(frozen=True)
class FoxgloveConfig:
    """Parameters of the foxglove_server node (read-only: fixed while clients are connected)."""

    host: str = param(LOOPBACK, '', 'address the WebSocket server binds; 127.0.0.1 = this '
                      'machine only. The protocol has no authentication: 0.0.0.0 lets anyone '
                      'on the network watch, and with client_publish anyone can drive the robot',
                      read_only=True)
    port: int = param(8765, '', 'TCP port of the WebSocket server; 0 picks a free one',
                      min=0, max=65535, read_only=True)
    client_publish: bool = param(False, '', 'let clients publish into the graph (the Foxglove '
                                 'Publish panel: e-stop); off: advertise is refused',
                                 read_only=True)
    client_topics: str = param('.*', '', 'regex (full match) of the topics clients may publish '
                               'to, with client_publish on', read_only=True)
    send_queue_messages: int = param(1024, '', 'per-client send queue: a client that reads '
                                     'slower loses its own oldest messages, never the graph '
                                     'time', min=1, max=1_000_000, read_only=True)
    poll_period_s: float = param(0.02, 's', 'wall period of forwarding the taken messages and '
                                 'the server time to clients', min=0.001, max=1.0,
                                 read_only=True)
    discovery_period_s: float = param(1.0, 's', 'wall period of looking for new topics',
                                      min=0.05, max=60.0, read_only=True)
    subscription_depth: int = param(200, '', 'messages kept per topic between two polls (keep '
                                    'last) with max_rate_hz 0; must cover rate × '
                                    'poll_period_s', min=1, max=100_000, read_only=True)
    max_rate_hz: float = param(50.0, 'Hz', 'per topic, the newest message at most this often '
                               '(wall clock; latched topics: every message); a 240 Hz pose '
                               'stream reaches the viewer at display rate and costs the graph '
                               'one cheap delivery per message. 0: every message, as '
                               'foxglove_bridge', min=0.0, max=10_000.0, read_only=True)
    exclude: str = param('', '', 'regex (search) of topics not served; empty: serve all',
                         read_only=True)
    remote_parameters: bool = param(True, '', 'also serve the parameters of nodes in other '
                                    'processes, through their parameter services',
                                    read_only=True)
    nice_increment: int = param(10, '', 'the standalone executable lowers its own CPU '
                                'priority by this (os.nice) so the control graph runs first on a '
                                'busy machine (also as the server process of gr-bringup); 0 '
                                'keeps it; never applied in process (serve(in_process=True))',
                                min=0, max=19, read_only=True)

    def __post_init__(self):
        validate_fields(self)
        if not self.host:
            raise ValueError(f'host must be a non-empty address, got {self.host!r}')

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'FoxgloveConfig':
        return from_mapping(cls, mapping)


@dataclass(frozen=True)
class MarkersConfig:
    """Parameters of the prediction_markers node."""

    robot: str = param('lab_vehicle', '', 'robot file: its turning limits set the realizable '
                       'band')
    horizon_s: float = param(120.0, 's', 'length of the predicted geodesic (coordinate time)',
                             min=0.0, min_open=True, max=3600.0)
    samples: int = param(1500, '', 'points of the predicted geodesic', min=10, max=100_000)
    rings: int = param(24, '', 'radial rows of the membrane mesh', min=2, max=400)
    sectors: int = param(48, '', 'angular columns of the membrane mesh', min=8, max=720)
    frame_id: str = param('membrane', '', 'frame of every marker (the membrane frame)')

    def __post_init__(self):
        validate_fields(self)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'MarkersConfig':
        return from_mapping(cls, mapping)


def add_foxglove_arguments(ap, what: str = 'the graph') -> None:
    """The --foxglove options shared by gr-bringup, gr-demo and gr-bag play."""
    d = FoxgloveConfig()
    g = ap.add_argument_group('Foxglove WebSocket server (see docs/foxglove.md)')
    g.add_argument('--foxglove', action='store_true',
                   help=f'serve {what} to the Foxglove app (ws://HOST:PORT)')
    g.add_argument('--foxglove-host', default=d.host,
                   help='bind address (default 127.0.0.1; the protocol has no authentication)')
    g.add_argument('--foxglove-port', type=int, default=d.port, help='TCP port (0: any free)')
    g.add_argument('--foxglove-client-publish', action='store_true',
                   help='let clients publish into the graph (e-stop from the app)')
    g.add_argument('--foxglove-max-rate-hz', type=float, default=d.max_rate_hz,
                   help=f'per topic, the newest message at most this often (default '
                   f'{d.max_rate_hz:g}; latched topics: every message); 0: every message')


# -- gr-bringup → its server process (nodes/foxglove_link.py) ----------------------------------
# A frame: kind (1 byte), payload length (uint32, little endian), payload.
_HEADER = struct.Struct('<cI')
_TIME = struct.Struct('<q')
_ID = struct.Struct('<I')
_ID_TIME = struct.Struct('<Iq')
FRAME_MAX_BYTES = 256 * 1024 * 1024


class LinkFrames:
    """The frames: the graph's time (T), a topic served under an id (A: topic, type, latched),
    its end (U), and one of its messages (M: id, log time, the CDR bytes)."""

    TIME, ADVERTISE, UNADVERTISE, MESSAGE = b'T', b'A', b'U', b'M'

    @staticmethod
    def _frame(kind: bytes, payload: bytes) -> bytes:
        return _HEADER.pack(kind, len(payload)) + payload

    @classmethod
    def time(cls, t_ns: int) -> bytes:
        return cls._frame(cls.TIME, _TIME.pack(int(t_ns)))

    @classmethod
    def advertise(cls, tap_id: int, topic: str, type_name: str, latched: bool) -> bytes:
        doc = json.dumps({'topic': topic, 'type': type_name, 'latched': bool(latched)})
        return cls._frame(cls.ADVERTISE, _ID.pack(tap_id) + doc.encode())

    @classmethod
    def unadvertise(cls, tap_id: int) -> bytes:
        return cls._frame(cls.UNADVERTISE, _ID.pack(tap_id))

    @classmethod
    def message(cls, tap_id: int, log_time_ns: int, data: bytes) -> bytes:
        return _HEADER.pack(cls.MESSAGE, _ID_TIME.size + len(data)) + \
            _ID_TIME.pack(tap_id, int(log_time_ns)) + data


def read_frames(stream: BinaryIO) -> Iterator[tuple[bytes, Any]]:
    """The frames of a stream until its end: (T, t_ns), (A, (id, {topic, type, latched})),
    (U, id), (M, (id, log_time_ns, bytes)). ValueError on a frame that is not one of these (the
    stream is then out of step: the reader stops)."""
    while True:
        head = stream.read(_HEADER.size)
        if len(head) < _HEADER.size:
            return
        kind, n = _HEADER.unpack(head)
        if n > FRAME_MAX_BYTES:
            raise ValueError(f'link frame {kind!r}: length {n} exceeds {FRAME_MAX_BYTES}')
        payload = stream.read(n) if n else b''
        if len(payload) < n:
            return     # the stream ended inside a frame: the writer is gone
        if kind == LinkFrames.TIME and n == _TIME.size:
            yield kind, _TIME.unpack(payload)[0]
        elif kind == LinkFrames.MESSAGE and n >= _ID_TIME.size:
            tap_id, t_ns = _ID_TIME.unpack_from(payload)
            yield kind, (tap_id, t_ns, payload[_ID_TIME.size:])
        elif kind == LinkFrames.UNADVERTISE and n == _ID.size:
            yield kind, _ID.unpack(payload)[0]
        elif kind == LinkFrames.ADVERTISE and n > _ID.size:
            doc = json.loads(payload[_ID.size:].decode())
            if not isinstance(doc, dict) or not {'topic', 'type', 'latched'} <= set(doc):
                raise ValueError(f'link frame A: {doc!r} is not a topic')
            yield kind, (_ID.unpack_from(payload)[0], doc)
        else:
            raise ValueError(f'link frame {kind!r} of {n} bytes is not a frame of the link')


def ros2msg_schema(type_name: str) -> tuple[str, str, str]:
    """('pkg/msg/Type', 'ros2msg', definition) of a ROS 2 type, as foxglove_bridge advertises it.

    ValueError if the type name is malformed; FileNotFoundError if its `.msg` is not installed.
    """
    from gr_common.core import msgdefs
    pkg, name = msgdefs.split_type(type_name)
    encoding, data = msgdefs.message_definition(f'{pkg}/msg/{name}')
    if not encoding:
        raise FileNotFoundError(f'no .msg definition of {type_name} under '
                                f'{[str(s) for s in msgdefs.share_dirs()]}')
    return f'{pkg}/msg/{name}', encoding, data


def geodesic_xy(tables, r0_m: float, phi0_rad: float, heading_rad: float,
                horizon_s: float, samples: int) -> np.ndarray:
    """(N, 2) membrane-frame points of the geodesic through (r0, φ0) with heading θ (from the
    outward radial direction), integrated by gr_membrane_model.core.orbits.predict_orbit."""
    from gr_membrane_model.core.orbits import predict_orbit
    pred = predict_orbit(tables, r0_m, heading_rad=heading_rad, t_end_s=horizon_s,
                         n_samples=samples)
    c, s = math.cos(phi0_rad), math.sin(phi0_rad)   # the prediction starts at φ = 0
    x, y = np.asarray(pred.x_m), np.asarray(pred.y_m)
    pts = np.column_stack([c * x - s * y, s * x + c * y])
    return pts[np.all(np.isfinite(pts), axis=1)]


def membrane_mesh(membrane, r_max_m: float, rings: int, sectors: int) -> np.ndarray:
    """(3·T, 3) triangle-list vertices of the surface z(r) over the disc r ≤ r_max_m."""
    r = np.linspace(0.0, r_max_m, rings + 1)
    phi = np.linspace(0.0, 2.0 * math.pi, sectors + 1)
    z = np.asarray(membrane.z_m(r), dtype=float)
    R, P = np.meshgrid(r, phi, indexing='ij')
    X, Y = R * np.cos(P), R * np.sin(P)
    Z = np.broadcast_to(z[:, None], R.shape)
    v = np.stack([X, Y, Z], axis=-1)
    a, b = v[:-1, :-1], v[1:, :-1]           # quad (i, j) → two triangles
    c, d = v[1:, 1:], v[:-1, 1:]
    tris = np.stack([a, b, c, a, c, d], axis=2)   # (rings, sectors, 6, 3)
    return tris.reshape(-1, 3)


def realizable_band(law, robot) -> list[tuple[float, float, bool]]:
    """The spacetime's radius range split into (r_from, r_to, realizable) intervals.

    Realizable: where the robot can turn as the law asks at a tangential heading (the worst
    case), from the controller's turning-reach check -- the one call, kept here.
    """
    from gr_robot_control.core.controller import turning_reach
    reach = turning_reach(law, robot)
    lo, hi = float(law.tables.r_min_m), float(law.tables.r_max_m)
    out, at = [], lo
    for a, b in sorted(reach.short_intervals_m):
        if a > at:
            out.append((at, a, True))
        out.append((max(a, at), b, False))
        at = b
    if at < hi:
        out.append((at, hi, True))
    return out


def to_native(value: Any) -> Any:
    """An rclpy parameter value as a plain Python value (arrays as lists)."""
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (bytes, bytearray)):
        return bytes(value)
    try:
        return [to_native(v) for v in value]
    except TypeError:
        return str(value)


def coerce_for(current: Any, value: Any) -> Any:
    """A value from the protocol in the type of the parameter's current value where that is
    lossless (the protocol may send 1 for 1.0); else the value unchanged, for the node to
    validate and reject with its own reason."""
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(current, (list, tuple)) and isinstance(value, list) and current and \
            isinstance(current[0], float):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                for v in value]
    return value
