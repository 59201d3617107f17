"""NatNet packet builder (the emulator's side): frames 3.0, 3.1, 4.0, 4.1, SERVERINFO, MODELDEF.

Non-rigid-body sections (marker sets, unlabeled markers, skeletons, assets, labeled markers, force
plates, devices) can be populated through `FrameExtras` so that every decoder's skipping is
exercised. The layout follows reference natnet.md §2.1, §4, §5 (the same tables the decoder reads,
written independently here from the byte layout, not from the decoder).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import struct
from typing import Iterable, Sequence

from . import protocol as p
from .decoder import RigidBody

_I32 = struct.Struct('<i')


def rigid_body(rb_id: int, position: Sequence[float], orientation: Sequence[float] = (0, 0, 0, 1),
               mean_error: float = 0.0, tracking_valid: bool = True) -> RigidBody:
    """A rigid body to stream: position (x, y, z) m, orientation (qx, qy, qz, qw)."""
    return RigidBody(int(rb_id), tuple(float(v) for v in position),
                     tuple(float(v) for v in orientation), float(mean_error),
                     bool(tracking_valid), p.RB_TRACKING_VALID if tracking_valid else 0)


@dataclass
class FrameExtras:
    """Content of the sections a pose bridge skips. Tuples as the wire holds them."""

    marker_sets: list[tuple[str, list[tuple[float, float, float]]]] = field(default_factory=list)
    unlabeled_markers: list[tuple[float, float, float]] = field(default_factory=list)
    skeletons: list[tuple[int, list[RigidBody]]] = field(default_factory=list)
    assets: list[tuple[int, list[RigidBody], list[tuple]]] = field(default_factory=list)
    # labeled marker: (id, x, y, z, size, params, residual)
    labeled_markers: list[tuple[int, float, float, float, float, int, float]] = field(
        default_factory=list)
    force_plates: list[tuple[int, list[list[float]]]] = field(default_factory=list)
    devices: list[tuple[int, list[list[float]]]] = field(default_factory=list)

    @classmethod
    def populated(cls, seed: int = 0) -> 'FrameExtras':
        """Every section non-empty, with contents that vary with `seed`."""
        s = float(seed % 97)
        bone = rigid_body(0x10001, (0.1, 0.2 + s, 0.3), (0.0, 0.0, 0.0, 1.0), 0.001)
        return cls(
            marker_sets=[('vehicle', [(1.0, 2.0, 3.0), (4.0, 5.0, s)]),
                         ('all', [(0.5, 0.5, 0.5)])],
            unlabeled_markers=[(0.25, 0.5, s), (9.0, 8.0, 7.0)],
            skeletons=[(1, [bone, bone._replace(id=0x10002)])],
            assets=[(7, [bone._replace(id=0x70001)],
                     [(0x70001, 1.0, 2.0, 3.0, 0.01, 0x04, 1e-4)])],
            labeled_markers=[(0x10001, 0.1, 0.2, 0.3, 0.014, 0x04 | 0x08, 2e-4),
                             (0x00005, 1.1, 1.2, s, 0.012, 0x10, 0.0)],
            force_plates=[(1, [[0.5, 1.5, s], [2.0]])],
            devices=[(2, [[3.0], []])],
        )


def _rb_bytes(rbs: Iterable[RigidBody]) -> bytes:
    pack = p.RIGID_BODY.pack
    return b''.join(pack(rb.id, *rb.position, *rb.orientation, rb.mean_error,
                         _rb_params(rb)) for rb in rbs)


def _rb_params(rb: RigidBody) -> int:
    params = int(rb.params) & ~p.RB_TRACKING_VALID
    return params | (p.RB_TRACKING_VALID if rb.tracking_valid else 0)


def _section(count: int, body: bytes, bc: bool) -> bytes:
    """int32 count [int32 byteCount] records."""
    return _I32.pack(count) + (_I32.pack(len(body)) if bc else b'') + body


def _channels(items) -> bytes:
    out = []
    for item_id, channels in items:
        out.append(struct.pack('<ii', item_id, len(channels)))
        for ch in channels:
            out.append(_I32.pack(len(ch)) + struct.pack(f'<{len(ch)}f', *ch))
    return b''.join(out)


def encode_frame(frame_number: int, rigid_bodies: Sequence[RigidBody], version: p.Version,
                 timestamp_s: float = 0.0, mid_exposure_ticks: int = 0,
                 data_received_ticks: int = 0, transmit_ticks: int = 0, params: int = 0,
                 timecode: int = 0, timecode_sub: int = 0, precision_timestamp_s: int = 0,
                 precision_timestamp_frac: int = 0,
                 extras: FrameExtras | None = None) -> bytes:
    """A complete NAT_FRAMEOFDATA packet (header included) for NatNet `version` ≥ 3.0."""
    if not p.is_v3(version):
        raise ValueError(f'version must be >= 3.0, got {version[0]}.{version[1]}')
    bc = p.has_byte_counts(version)
    ex = extras or FrameExtras()
    parts = [_I32.pack(frame_number)]
    parts.append(_section(len(ex.marker_sets), b''.join(
        name.encode() + b'\0' + _I32.pack(len(ms)) + b''.join(struct.pack('<3f', *m) for m in ms)
        for name, ms in ex.marker_sets), bc))
    parts.append(_section(len(ex.unlabeled_markers), b''.join(
        struct.pack('<3f', *m) for m in ex.unlabeled_markers), bc))
    parts.append(_section(len(rigid_bodies), _rb_bytes(rigid_bodies), bc))
    parts.append(_section(len(ex.skeletons), b''.join(
        struct.pack('<ii', sk_id, len(bones)) + _rb_bytes(bones) for sk_id, bones in ex.skeletons),
        bc))
    if bc:
        parts.append(_section(len(ex.assets), b''.join(
            struct.pack('<ii', a_id, len(a_rbs)) + _rb_bytes(a_rbs) + _I32.pack(len(a_ms))
            + b''.join(p.LABELED_MARKER.pack(*m) for m in a_ms)
            for a_id, a_rbs, a_ms in ex.assets), bc))
    parts.append(_section(len(ex.labeled_markers), b''.join(
        p.LABELED_MARKER.pack(*m) for m in ex.labeled_markers), bc))
    parts.append(_section(len(ex.force_plates), _channels(ex.force_plates), bc))
    parts.append(_section(len(ex.devices), _channels(ex.devices), bc))
    if bc:
        parts.append(p.SUFFIX_41.pack(timecode, timecode_sub, timestamp_s, mid_exposure_ticks,
                                      data_received_ticks, transmit_ticks, precision_timestamp_s,
                                      precision_timestamp_frac, params, 0))
    else:
        parts.append(p.SUFFIX_3.pack(timecode, timecode_sub, timestamp_s, mid_exposure_ticks,
                                     data_received_ticks, transmit_ticks, params, 0))
    return p.packet(p.NAT_FRAMEOFDATA, b''.join(parts))


def encode_server_info(version: p.Version, app_name: str = 'gr-robot NatNet emulator',
                       app_version: Sequence[int] = (3, 1, 0, 0),
                       clock_frequency_hz: int = 10_000_000, data_port: int = p.DEFAULT_DATA_PORT,
                       is_multicast: bool = False,
                       multicast_group: str = p.DEFAULT_MULTICAST_GROUP) -> bytes:
    """NAT_SERVERINFO: 264-byte payload before 3.0, 279 bytes from 3.0."""
    name = app_name.encode()[:p.SERVERINFO_NAME_BYTES - 1]
    payload = name.ljust(p.SERVERINFO_NAME_BYTES, b'\0')
    payload += bytes(list(app_version)[:4]) + bytes([version[0], version[1], 0, 0])
    if p.is_v3(version):
        group = bytes(int(b) for b in multicast_group.split('.'))
        payload += struct.pack('<QHB', clock_frequency_hz, data_port, int(is_multicast)) + group
    return p.packet(p.NAT_SERVERINFO, payload)


@dataclass
class BodyDef:
    """A rigid body description for MODELDEF."""

    name: str
    id: int  # noqa: A003 - NatNet's name
    parent_id: int = -1
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    markers: list[tuple[float, float, float]] = field(default_factory=list)


def _rb_description(body: BodyDef, version: p.Version) -> bytes:
    out = [body.name.encode() + b'\0', struct.pack('<ii3f', body.id, body.parent_id,
                                                   *body.offset_m)]
    if p.has_rb_rotation(version):
        out.append(struct.pack('<4f', 0.0, 0.0, 0.0, 1.0))
    if p.is_v3(version):
        n = len(body.markers)
        out.append(_I32.pack(n) + b''.join(struct.pack('<3f', *m) for m in body.markers)
                   + b''.join(_I32.pack(0) for _ in body.markers))
        if version[0] >= 4:
            out.append(b''.join(f'{body.name}_{i + 1}'.encode() + b'\0' for i in range(n)))
    return b''.join(out)


def encode_modeldef(bodies: Sequence[BodyDef], version: p.Version,
                    marker_sets: Sequence[tuple[str, Sequence[str]]] = (),
                    skeletons: Sequence[tuple[str, int, Sequence[BodyDef]]] = (),
                    cameras: Sequence[tuple[str, Sequence[float], Sequence[float]]] = ()
                    ) -> bytes:
    """NAT_MODELDEF with marker sets, rigid bodies, skeletons and cameras (in that order)."""
    bc = p.has_byte_counts(version)
    entries = []
    for name, markers in marker_sets:
        entries.append((p.MODELDEF_MARKERSET, name.encode() + b'\0' + _I32.pack(len(markers))
                        + b''.join(m.encode() + b'\0' for m in markers)))
    for body in bodies:
        entries.append((p.MODELDEF_RIGIDBODY, _rb_description(body, version)))
    for name, sk_id, bones in skeletons:
        entries.append((p.MODELDEF_SKELETON, name.encode() + b'\0'
                        + struct.pack('<ii', sk_id, len(bones))
                        + b''.join(_rb_description(b, version) for b in bones)))
    for name, pos, quat in cameras:
        entries.append((p.MODELDEF_CAMERA, name.encode() + b'\0'
                        + struct.pack('<3f4f', *pos, *quat)))
    payload = _I32.pack(len(entries)) + b''.join(
        _I32.pack(kind) + (_I32.pack(len(body)) if bc else b'') + body for kind, body in entries)
    return p.packet(p.NAT_MODELDEF, payload)


def encode_echo_response(client_stamp: int, server_ticks: int) -> bytes:
    return p.packet(p.NAT_ECHORESPONSE, struct.pack('<QQ', client_stamp & (2**64 - 1),
                                                    server_ticks & (2**64 - 1)))


def encode_request(message_id: int, text: str | None = None) -> bytes:
    """A client request: header only, or an ASCII command (NUL-terminated)."""
    return p.packet(message_id, b'' if text is None else text.encode() + b'\0')


def encode_connect(version: p.Version | None = None, sender: str = 'gr-robot') -> bytes:
    """NAT_CONNECT with sSender (264 B) + connection options; requested version at 265-268."""
    payload = sender.encode()[:255].ljust(p.SENDER_NAME_BYTES, b'\0') + bytes(8)
    v = version or (0, 0)
    payload += bytes([0, v[0], v[1], 0, 0])
    return p.packet(p.NAT_CONNECT, payload)
