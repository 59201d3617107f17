"""Bounds-checked NatNet decoder: NAT_FRAMEOFDATA 3.0-4.1, NAT_SERVERINFO, NAT_MODELDEF.

`decode(packet, version)` returns a typed message object or raises `DecodeError` (and nothing
else, whatever the bytes). `CountingDecoder.decode()` never raises: it counts malformed packets and
returns None, so the receive path keeps running (reference natnet.md §10).

Every count is checked against the bytes that remain before it is used; negative counts are
rejected; under byte counts (`BC`, 4.1+) the walk of each section must end where its byte count
says. An error after the rigid-body section (skeletons ... suffix) keeps the decoded poses: the
frame comes back with `complete=False` and `error` set.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import struct
from typing import NamedTuple

from . import protocol as p

_I32 = struct.Struct('<i')
_I32X2 = struct.Struct('<ii')
_F32X3 = struct.Struct('<3f')
_F32X4 = struct.Struct('<4f')
_ECHO = struct.Struct('<QQ')
_RB_SIZE = p.RIGID_BODY.size
_LM_SIZE = p.LABELED_MARKER.size


class DecodeError(ValueError):
    """A packet is malformed (truncated, negative count, byte count mismatch, unknown layout)."""


class RigidBody(NamedTuple):
    """One rigid body of a frame, as streamed (Motive world frame, metres)."""

    id: int  # noqa: A003 - NatNet's name, the public API's field
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]     # qx, qy, qz, qw
    mean_error: float                                  # m
    tracking_valid: bool
    params: int


@dataclass(slots=True)
class FrameOfData:
    """NAT_FRAMEOFDATA. Tick stamps are Motive host-clock ticks (see ServerInfo)."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...]
    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float = float('nan')          # seconds since Motive start
    mid_exposure_ticks: int = 0
    data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int = 0             # 4.1+ only
    precision_timestamp_frac: int = 0
    params: int = 0
    n_marker_sets: int = 0
    n_unlabeled_markers: int = 0
    n_skeletons: int = 0
    n_assets: int = 0
    n_labeled_markers: int = 0
    n_force_plates: int = 0
    n_devices: int = 0
    complete: bool = True
    error: str = ''

    @property
    def models_changed(self) -> bool:
        return bool(self.params & p.FRAME_MODELS_CHANGED)

    def latency_s(self, clock_frequency_hz: int | None) -> float | None:
        """(tx - mid)/f: camera + Motive latency at transmit; None without f or stamps."""
        if not clock_frequency_hz or not self.complete or self.transmit_ticks == 0:
            return None
        return (self.transmit_ticks - self.mid_exposure_ticks) / clock_frequency_hz


@dataclass(slots=True)
class ServerInfo:
    """NAT_SERVERINFO (reference §2.1)."""

    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency_hz: int | None = None
    data_port: int | None = None
    is_multicast: bool | None = None
    multicast_group: str | None = None

    @property
    def version(self) -> p.Version:
        return (self.natnet_version[0], self.natnet_version[1])


class RigidBodyDescription(NamedTuple):
    name: str
    id: int  # noqa: A003 - NatNet's name
    parent_id: int
    offset_m: tuple[float, float, float]
    rotation_offset: tuple[float, float, float, float] | None
    n_markers: int


@dataclass(slots=True)
class ModelDef:
    """NAT_MODELDEF: rigid-body names and ids (plus the names of other datasets)."""

    rigid_bodies: tuple[RigidBodyDescription, ...]
    marker_sets: tuple[str, ...] = ()
    skeletons: tuple[str, ...] = ()
    n_other: int = 0

    def names_by_id(self) -> dict[int, str]:
        return {rb.id: rb.name for rb in self.rigid_bodies}


@dataclass(slots=True)
class EchoResponse:
    client_stamp: int
    server_ticks: int


@dataclass(slots=True)
class Response:
    """NAT_RESPONSE: a reply to a NAT_REQUEST string command (payload kept raw)."""

    payload: bytes

    def as_float(self) -> float | None:
        return struct.unpack_from('<f', self.payload)[0] if len(self.payload) == 4 else None

    def as_int(self) -> int | None:
        return _I32.unpack_from(self.payload)[0] if len(self.payload) == 4 else None


@dataclass(slots=True)
class OtherMessage:
    """Any other message id (requests, keepalive, message strings, ...), payload raw."""

    message_id: int
    payload: bytes = field(default=b'')

    @property
    def name(self) -> str:
        return p.MESSAGE_NAMES.get(self.message_id, f'unknown_{self.message_id}')


Message = FrameOfData | ServerInfo | ModelDef | EchoResponse | Response | OtherMessage


def split_header(packet: bytes) -> tuple[int, memoryview]:
    """(message id, payload view); DecodeError when the header or declared length is wrong."""
    n = len(packet)
    if n < 4:
        raise DecodeError(f'packet of {n} bytes is shorter than the 4-byte header')
    message_id, n_bytes = p.HEADER.unpack_from(packet, 0)
    if n_bytes > n - 4:
        raise DecodeError(f'header declares {n_bytes} payload bytes, packet holds {n - 4}')
    return message_id, memoryview(packet)[4:4 + n_bytes]


def decode(packet: bytes, version: p.Version | None = None) -> Message:
    """Decode one NatNet packet. `version` (major, minor) is needed for frames and MODELDEF."""
    message_id, payload = split_header(packet)
    try:
        if message_id == p.NAT_FRAMEOFDATA:
            return decode_frame(payload, _need_version(version, 'NAT_FRAMEOFDATA'))
        if message_id == p.NAT_SERVERINFO:
            return decode_server_info(payload)
        if message_id == p.NAT_MODELDEF:
            return decode_modeldef(payload, _need_version(version, 'NAT_MODELDEF'))
        if message_id == p.NAT_ECHORESPONSE:
            if len(payload) < _ECHO.size:
                raise DecodeError(f'echo response of {len(payload)} bytes, need 16')
            return EchoResponse(*_ECHO.unpack_from(payload, 0))
        if message_id == p.NAT_RESPONSE:
            return Response(bytes(payload))
        return OtherMessage(message_id, bytes(payload))
    except DecodeError:
        raise
    except (struct.error, IndexError, ValueError, OverflowError) as exc:  # belt and braces
        raise DecodeError(f'malformed message {message_id}: {exc}') from None


def _need_version(version, what: str) -> p.Version:
    if version is None or tuple(version[:2]) == (0, 0):
        raise DecodeError(f'{what} needs a NatNet version (no SERVERINFO yet, no override)')
    return (int(version[0]), int(version[1]))


def _count(buf, o: int, end: int, record_bytes: int, what: str) -> tuple[int, int]:
    """Read an int32 count at o; check count * record_bytes fits before end."""
    if o + 4 > end:
        raise DecodeError(f'truncated before the {what} count at byte {o}')
    n = _I32.unpack_from(buf, o)[0]
    if n < 0:
        raise DecodeError(f'negative {what} count {n}')
    if n * record_bytes > end - o - 4:
        raise DecodeError(f'{what} count {n} needs more bytes than the {end - o - 4} left')
    return n, o + 4


def _byte_count(buf, o: int, end: int, what: str) -> tuple[int, int]:
    """Read a BC int32 byte count at o; returns (section end, offset after it)."""
    if o + 4 > end:
        raise DecodeError(f'truncated before the {what} byte count')
    bc = _I32.unpack_from(buf, o)[0]
    if bc < 0 or bc > end - o - 4:
        raise DecodeError(f'{what} byte count {bc} does not fit the {end - o - 4} bytes left')
    return o + 4 + bc, o + 4


def _check_walk(o: int, section_end: int | None, what: str) -> None:
    if section_end is not None and o != section_end:
        raise DecodeError(f'{what} byte count says the section ends at {section_end}, '
                          f'its records end at {o}')


def _skip_cstr(buf: bytes, o: int, end: int, what: str) -> int:
    i = buf.find(b'\0', o, end)
    if i < 0:
        raise DecodeError(f'unterminated {what} string at byte {o}')
    return i + 1


def _read_cstr(buf: bytes, o: int, end: int, what: str) -> tuple[str, int]:
    i = buf.find(b'\0', o, end)
    if i < 0:
        raise DecodeError(f'unterminated {what} string at byte {o}')
    return buf[o:i].decode('utf-8', errors='replace'), i + 1


def _skip_rb_records(buf, o: int, end: int, what: str) -> int:
    n, o = _count(buf, o, end, _RB_SIZE, what)
    return o + n * _RB_SIZE


def decode_frame(payload, version: p.Version) -> FrameOfData:
    """NAT_FRAMEOFDATA payload (reference §4)."""
    buf = bytes(payload)
    end = len(buf)
    bc = p.has_byte_counts(version)
    if end < 4:
        raise DecodeError('frame shorter than its frame number')
    frame_number = _I32.unpack_from(buf, 0)[0]
    o = 4
    # 2: marker sets
    n_ms, o = _count(buf, o, end, 5, 'marker set')
    sec_end, o = _byte_count(buf, o, end, 'marker set') if bc else (None, o)
    for _ in range(n_ms):
        o = _skip_cstr(buf, o, end, 'marker set name')
        m, o = _count(buf, o, end, 12, 'marker set marker')
        o += 12 * m
    _check_walk(o, sec_end, 'marker set')
    # 3: legacy unlabeled markers
    n_um, o = _count(buf, o, end, 12, 'unlabeled marker')
    sec_end, o = _byte_count(buf, o, end, 'unlabeled marker') if bc else (None, o)
    o += 12 * n_um
    _check_walk(o, sec_end, 'unlabeled marker')
    # 4: rigid bodies
    n_rb, o = _count(buf, o, end, _RB_SIZE, 'rigid body')
    sec_end, o = _byte_count(buf, o, end, 'rigid body') if bc else (None, o)
    if n_rb * _RB_SIZE > end - o:
        raise DecodeError(f'rigid body count {n_rb} does not fit the {end - o} bytes left')
    new = tuple.__new__     # RigidBody(...) without the generated __new__'s overhead
    rbs = tuple([
        new(RigidBody, (i, (x, y, z), (qx, qy, qz, qw), err, bool(prm & 1), prm))
        for i, x, y, z, qx, qy, qz, qw, err, prm
        in p.RIGID_BODY.iter_unpack(buf[o:o + n_rb * _RB_SIZE])])
    o += n_rb * _RB_SIZE
    _check_walk(o, sec_end, 'rigid body')
    frame = FrameOfData(frame_number, rbs, n_marker_sets=n_ms, n_unlabeled_markers=n_um)
    try:
        _decode_frame_tail(buf, o, end, version, bc, frame)
    except DecodeError as exc:
        frame.complete = False
        frame.error = str(exc)
    except (struct.error, IndexError, ValueError, OverflowError) as exc:
        frame.complete = False
        frame.error = f'malformed frame tail: {exc}'
    return frame


def _decode_frame_tail(buf: bytes, o: int, end: int, version: p.Version, bc: bool,
                       frame: FrameOfData) -> None:
    # 5: skeletons
    n, o = _count(buf, o, end, 8, 'skeleton')
    sec_end, o = _byte_count(buf, o, end, 'skeleton') if bc else (None, o)
    for _ in range(n):
        o = _skip_rb_records(buf, o + 4, end, 'skeleton rigid body')
    _check_walk(o, sec_end, 'skeleton')
    frame.n_skeletons = n
    # 6: assets (4.1+)
    if bc:
        n, o = _count(buf, o, end, 12, 'asset')
        sec_end, o = _byte_count(buf, o, end, 'asset')
        for _ in range(n):
            o = _skip_rb_records(buf, o + 4, end, 'asset rigid body')
            m, o = _count(buf, o, end, _LM_SIZE, 'asset marker')
            o += m * _LM_SIZE
        _check_walk(o, sec_end, 'asset')
        frame.n_assets = n
    # 7: labeled markers
    n, o = _count(buf, o, end, _LM_SIZE, 'labeled marker')
    sec_end, o = _byte_count(buf, o, end, 'labeled marker') if bc else (None, o)
    o += n * _LM_SIZE
    _check_walk(o, sec_end, 'labeled marker')
    frame.n_labeled_markers = n
    # 8, 9: force plates, devices: n × (int32 id, int32 nCh, nCh × (int32 nF, nF × f32))
    for what in ('force plate', 'device'):
        n, o = _count(buf, o, end, 8, what)
        sec_end, o = _byte_count(buf, o, end, what) if bc else (None, o)
        for _ in range(n):
            n_ch, o = _count(buf, o + 4, end, 4, what + ' channel')
            for _ in range(n_ch):
                n_f, o = _count(buf, o, end, 4, what + ' sample')
                o += 4 * n_f
        _check_walk(o, sec_end, what)
        if what == 'force plate':
            frame.n_force_plates = n
        else:
            frame.n_devices = n
    # 10: suffix
    suffix = p.SUFFIX_41 if bc else p.SUFFIX_3
    if end - o < suffix.size:
        raise DecodeError(f'suffix needs {suffix.size} bytes, {end - o} left')
    if bc:
        (frame.timecode, frame.timecode_sub, frame.timestamp_s, frame.mid_exposure_ticks,
         frame.data_received_ticks, frame.transmit_ticks, frame.precision_timestamp_s,
         frame.precision_timestamp_frac, frame.params, _eod) = suffix.unpack_from(buf, o)
    else:
        (frame.timecode, frame.timecode_sub, frame.timestamp_s, frame.mid_exposure_ticks,
         frame.data_received_ticks, frame.transmit_ticks, frame.params,
         _eod) = suffix.unpack_from(buf, o)
    frame.params &= 0xFFFF


def decode_server_info(payload) -> ServerInfo:
    """NAT_SERVERINFO payload (reference §2.1): 264 B before NatNet 3.0, 279 B from 3.0."""
    buf = bytes(payload)
    if len(buf) < 264:
        raise DecodeError(f'SERVERINFO of {len(buf)} bytes, need at least 264')
    name = buf[:p.SERVERINFO_NAME_BYTES].split(b'\0', 1)[0].decode('utf-8', errors='replace')
    app_version = tuple(buf[256:260])
    natnet_version = tuple(buf[260:264])
    info = ServerInfo(name, app_version, natnet_version)
    if natnet_version[0] >= 3:
        if len(buf) < 279:
            raise DecodeError(f'NatNet {natnet_version[0]}.{natnet_version[1]} SERVERINFO of '
                              f'{len(buf)} bytes, need 279')
        (info.clock_frequency_hz, info.data_port,
         mc) = struct.unpack_from('<QHB', buf, 264)
        info.is_multicast = bool(mc)
        info.multicast_group = '.'.join(str(b) for b in buf[275:279])
    return info


def _rb_description(buf: bytes, o: int, end: int, version: p.Version
                    ) -> tuple[RigidBodyDescription, int]:
    name, o = _read_cstr(buf, o, end, 'rigid body name')
    if end - o < 20:
        raise DecodeError('truncated rigid body description')
    rb_id, parent = _I32X2.unpack_from(buf, o)
    offset = _F32X3.unpack_from(buf, o + 8)
    o += 20
    rot = None
    if p.has_rb_rotation(version):
        if end - o < 16:
            raise DecodeError('truncated rigid body rotation offset')
        rot = _F32X4.unpack_from(buf, o)
        o += 16
    n_m = 0
    if p.is_v3(version):
        n_m, o = _count(buf, o, end, 16, 'rigid body description marker')
        o += 16 * n_m
        if version[0] >= 4:
            for _ in range(n_m):
                o = _skip_cstr(buf, o, end, 'rigid body marker name')
    return RigidBodyDescription(name, rb_id, parent, offset, rot, n_m), o


def decode_modeldef(payload, version: p.Version) -> ModelDef:
    """NAT_MODELDEF payload (reference §5)."""
    buf = bytes(payload)
    end = len(buf)
    bc = p.has_byte_counts(version)
    n_sets, o = _count(buf, 0, end, 8 if bc else 4, 'dataset')
    rbs, marker_sets, skeletons = [], [], []
    n_other = 0
    for _ in range(n_sets):
        if end - o < 4:
            raise DecodeError('truncated before a dataset type')
        kind = _I32.unpack_from(buf, o)[0]
        o += 4
        entry_end = None
        if bc:
            entry_end, o = _byte_count(buf, o, end, f'dataset type {kind}')
        limit = entry_end if entry_end is not None else end
        if kind == p.MODELDEF_RIGIDBODY:
            rb, o = _rb_description(buf, o, limit, version)
            rbs.append(rb)
        elif kind == p.MODELDEF_MARKERSET:
            name, o = _read_cstr(buf, o, limit, 'marker set name')
            m, o = _count(buf, o, limit, 1, 'marker set marker name')
            for _ in range(m):
                o = _skip_cstr(buf, o, limit, 'marker name')
            marker_sets.append(name)
        elif kind == p.MODELDEF_SKELETON:
            name, o = _read_cstr(buf, o, limit, 'skeleton name')
            m, o = _count(buf, o + 4, limit, 21, 'skeleton bone')
            for _ in range(m):
                _, o = _rb_description(buf, o, limit, version)
            skeletons.append(name)
        elif entry_end is not None:
            n_other += 1            # unknown or unneeded type: jump by sizeInBytes
            o = entry_end
        elif kind == p.MODELDEF_CAMERA:
            o = _skip_cstr(buf, o, limit, 'camera name') + 28
            n_other += 1
        elif kind == p.MODELDEF_DEVICE:
            o = _skip_cstr(buf, o + 4, limit, 'device name')
            o = _skip_cstr(buf, o, limit, 'device serial')
            m, o = _count(buf, o + 8, limit, 1, 'device channel')
            for _ in range(m):
                o = _skip_cstr(buf, o, limit, 'device channel name')
            n_other += 1
        elif kind == p.MODELDEF_FORCEPLATE:
            o = _skip_cstr(buf, o + 4, limit, 'force plate serial')
            o += 4 * (2 + 3 + 144 + 12 + 2)
            m, o = _count(buf, o, limit, 1, 'force plate channel')
            for _ in range(m):
                o = _skip_cstr(buf, o, limit, 'force plate channel name')
            n_other += 1
        else:
            raise DecodeError(f'unknown MODELDEF dataset type {kind} without byte counts')
        if o > limit:
            raise DecodeError(f'dataset type {kind} runs past the end of its data')
        if entry_end is not None:
            if o != entry_end and kind in (p.MODELDEF_RIGIDBODY, p.MODELDEF_MARKERSET,
                                           p.MODELDEF_SKELETON):
                raise DecodeError(f'dataset type {kind} sizeInBytes says {entry_end}, '
                                  f'its fields end at {o}')
            o = entry_end
    return ModelDef(tuple(rbs), tuple(marker_sets), tuple(skeletons), n_other)


class CountingDecoder:
    """The receive path's decoder: never raises; counts decoded and malformed packets by type.

    `version` may be set later (from SERVERINFO); a SERVERINFO passing through updates it unless
    an override was given.
    """

    def __init__(self, version: p.Version | None = None, override: bool = False):
        self.version = version
        self.override = override and version is not None
        self.decoded = 0
        self.malformed = 0
        self.partial = 0            # frames whose tail failed but whose poses were kept
        self.no_version = 0
        self.last_error = ''

    def decode(self, packet: bytes) -> Message | None:
        try:
            msg = decode(packet, self.version)
        except DecodeError as exc:
            if self.version is None and 'needs a NatNet version' in str(exc):
                self.no_version += 1
            else:
                self.malformed += 1
            self.last_error = str(exc)
            return None
        except Exception as exc:  # noqa: BLE001 - the receive path must survive anything
            self.malformed += 1
            self.last_error = f'unexpected {type(exc).__name__}: {exc}'
            return None
        self.decoded += 1
        if isinstance(msg, FrameOfData) and not msg.complete:
            self.partial += 1
            self.malformed += 1
            self.last_error = msg.error
        elif isinstance(msg, ServerInfo) and not self.override:
            self.version = msg.version
        return msg
