"""The NatNet decoder on frames of every version, truncated, corrupted and random bytes."""
from __future__ import annotations

import math
import struct

from gr_tracking_bridge.core.natnet import protocol as p
from gr_tracking_bridge.core.natnet.decoder import (CountingDecoder, decode, DecodeError,
                                                    EchoResponse, FrameOfData, ModelDef,
                                                    OtherMessage, ServerInfo)
from gr_tracking_bridge.core.natnet.encoder import (BodyDef, encode_echo_response, encode_frame,
                                                    encode_modeldef, encode_server_info,
                                                    FrameExtras, rigid_body)
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import pytest

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1)]
BODIES = [rigid_body(1, (0.5, -0.25, 1.5), (0.0, 0.6, 0.0, 0.8), 0.0012),
          rigid_body(7, (-1.0, 2.0, 3.0), (0.5, 0.5, 0.5, 0.5), 0.0, tracking_valid=False)]
# Hypothesis cases in this file: 600 + 5000 + 3000 + 1500 = 10 100, plus every truncation.
SETTINGS = {'deadline': None, 'suppress_health_check': [HealthCheck.too_slow], 'derandomize': True,
            'database': None}


def _frame(version, extras=True, **kw):
    kw.setdefault('timestamp_s', 12.25)
    return encode_frame(4242, BODIES, version, mid_exposure_ticks=1000, data_received_ticks=2000,
                        transmit_ticks=3000, params=0x02,
                        extras=FrameExtras.populated(5) if extras else None, **kw)


@pytest.mark.parametrize('version', VERSIONS)
def test_frame_of_every_version_decodes_with_every_section_skipped(version):
    f = decode(_frame(version), version)
    assert isinstance(f, FrameOfData) and f.complete, f.error
    assert f.frame_number == 4242
    assert [rb.id for rb in f.rigid_bodies] == [1, 7]
    rb = f.rigid_bodies[0]
    assert rb.position == pytest.approx((0.5, -0.25, 1.5))
    assert rb.orientation == pytest.approx((0.0, 0.6, 0.0, 0.8))
    assert rb.mean_error == pytest.approx(0.0012)
    assert rb.tracking_valid and not f.rigid_bodies[1].tracking_valid
    assert (f.timestamp_s, f.mid_exposure_ticks, f.transmit_ticks) == (12.25, 1000, 3000)
    assert f.models_changed
    assert (f.n_marker_sets, f.n_skeletons, f.n_labeled_markers, f.n_force_plates,
            f.n_devices) == (2, 1, 2, 1, 1)
    assert f.n_assets == (1 if version >= (4, 1) else 0)
    assert f.latency_s(10_000_000) == pytest.approx(2000 / 1e7)


def test_precision_timestamp_is_read_only_with_byte_counts():
    f = decode(_frame((4, 1), precision_timestamp_s=77, precision_timestamp_frac=5), (4, 1))
    assert (f.precision_timestamp_s, f.precision_timestamp_frac, f.params) == (77, 5, 2)


def test_a_4_1_frame_read_as_4_0_is_flagged_not_trusted():
    # The byte counts shift every record: a decoder that ignores them reads junk (peers' #80).
    try:
        f = decode(_frame((4, 1), extras=False), (4, 0))
    except DecodeError:
        return
    assert not f.complete
    assert [rb.id for rb in f.rigid_bodies] != [1, 7]


def test_byte_count_that_disagrees_with_the_walk_is_rejected():
    pk = bytearray(_frame((4, 1)))
    # marker-set byte count sits right after frame number and count: offset 4 + 4 + 4
    (bc,) = struct.unpack_from('<i', pk, 12)
    struct.pack_into('<i', pk, 12, bc + 4)
    with pytest.raises(DecodeError, match='byte count'):
        decode(bytes(pk), (4, 1))


def test_negative_count_is_rejected():
    pk = bytearray(_frame((3, 1)))
    struct.pack_into('<i', pk, 8, -1)       # marker set count
    with pytest.raises(DecodeError, match='negative'):
        decode(bytes(pk), (3, 1))


@pytest.mark.parametrize('version', VERSIONS)
def test_suffix_error_keeps_the_decoded_poses(version):
    pk = _frame(version)
    short = pk[:-10]
    short = struct.pack('<HH', p.NAT_FRAMEOFDATA, len(short) - 4) + short[4:]
    f = decode(short, version)
    assert not f.complete and 'suffix' in f.error
    assert [rb.id for rb in f.rigid_bodies] == [1, 7]
    dec = CountingDecoder(version)
    assert isinstance(dec.decode(short), FrameOfData)
    assert dec.malformed == 1 and dec.partial == 1


@pytest.mark.parametrize('version', VERSIONS)
def test_every_truncation_raises_decode_error_or_flags_the_frame(version):
    pk = _frame(version)
    for n in range(len(pk)):
        cut = pk[:n]
        if n >= 4:      # keep the header honest so the walk itself must notice
            cut = struct.pack('<HH', p.NAT_FRAMEOFDATA, n - 4) + cut[4:]
        try:
            f = decode(cut, version)
        except DecodeError:
            continue
        assert not f.complete, f'{n}-byte prefix decoded as complete'


def test_header_longer_than_packet_is_rejected():
    pk = _frame((4, 1))
    with pytest.raises(DecodeError, match='declares'):
        decode(pk[:-1], (4, 1))


def test_frame_without_a_version_is_refused_and_counted_apart():
    with pytest.raises(DecodeError, match='needs a NatNet version'):
        decode(_frame((4, 1)), None)
    dec = CountingDecoder()
    assert dec.decode(_frame((4, 1))) is None
    assert dec.no_version == 1 and dec.malformed == 0
    assert isinstance(dec.decode(encode_server_info((4, 1))), ServerInfo)
    assert dec.version == (4, 1)
    assert isinstance(dec.decode(_frame((4, 1))), FrameOfData)


def test_override_wins_over_serverinfo():
    dec = CountingDecoder((3, 1), override=True)
    dec.decode(encode_server_info((4, 1)))
    assert dec.version == (3, 1)


@pytest.mark.parametrize('version', VERSIONS + [(2, 9)])
def test_server_info_layout(version):
    info = decode(encode_server_info(version, 'Motive', (3, 1, 2, 0), 3_000_000, 1600, True,
                                     '239.1.2.3'))
    assert info.app_name == 'Motive' and info.version == version
    assert info.app_version == (3, 1, 2, 0)
    if version >= (3, 0):
        assert (info.clock_frequency_hz, info.data_port, info.is_multicast,
                info.multicast_group) == (3_000_000, 1600, True, '239.1.2.3')
        assert len(encode_server_info(version)) == 283
    else:
        assert info.clock_frequency_hz is None and len(encode_server_info(version)) == 268


@pytest.mark.parametrize('version', VERSIONS + [(4, 2)])
def test_modeldef_names_and_ids(version):
    pk = encode_modeldef([BodyDef('robot', 1, markers=[(0, 0, 0), (0.1, 0, 0)]),
                          BodyDef('membrane centre', 9, offset_m=(0.0, 0.01, 0.0))], version,
                         marker_sets=[('robot', ['m1', 'm2'])],
                         skeletons=[('walker', 3, [BodyDef('hip', 0x30001)])],
                         cameras=[('cam1', (1, 2, 3), (0, 0, 0, 1))])
    md = decode(pk, version)
    assert isinstance(md, ModelDef)
    assert md.names_by_id() == {1: 'robot', 9: 'membrane centre'}
    assert md.rigid_bodies[0].n_markers == 2
    assert md.rigid_bodies[1].offset_m == pytest.approx((0.0, 0.01, 0.0))
    assert (md.rigid_bodies[0].rotation_offset is not None) == (version >= (4, 2))
    assert md.marker_sets == ('robot',) and md.skeletons == ('walker',) and md.n_other == 1


def test_modeldef_unknown_type_is_skipped_by_size_under_byte_counts():
    known = encode_modeldef([BodyDef('robot', 1)], (4, 1))
    n = struct.unpack_from('<i', known, 4)[0]
    alien = struct.pack('<ii', 42, 6) + b'abcdef'
    payload = struct.pack('<i', n + 1) + alien + known[8:]
    md = decode(p.packet(p.NAT_MODELDEF, payload), (4, 1))
    assert md.names_by_id() == {1: 'robot'} and md.n_other == 1
    with pytest.raises(DecodeError, match='unknown MODELDEF'):
        decode(p.packet(p.NAT_MODELDEF, struct.pack('<ii', 1, 42)), (4, 0))


def test_echo_and_other_messages():
    e = decode(encode_echo_response(123456789, 2**40))
    assert isinstance(e, EchoResponse) and (e.client_stamp, e.server_ticks) == (123456789, 2**40)
    ka = decode(p.packet(p.NAT_KEEPALIVE))
    assert isinstance(ka, OtherMessage) and ka.name == 'keepalive'


# ------------------------------------------------------------------ fuzzing (hypothesis)
_finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)
_rb = st.builds(lambda i, pos, q, e, v: rigid_body(i, pos, q, e, v),
                st.integers(0, 2**31 - 1), st.tuples(_finite, _finite, _finite),
                st.tuples(_finite, _finite, _finite, _finite),
                st.floats(0, 1, width=32), st.booleans())


@settings(max_examples=600, **SETTINGS)
@given(version=st.sampled_from(VERSIONS), bodies=st.lists(_rb, max_size=6),
       frame_number=st.integers(-2**31, 2**31 - 1), seed=st.integers(0, 1000),
       extras=st.booleans(), ts=st.floats(0, 1e6, allow_nan=False))
def test_encoded_frames_round_trip(version, bodies, frame_number, seed, extras, ts):
    pk = encode_frame(frame_number, bodies, version, timestamp_s=ts, transmit_ticks=seed,
                      extras=FrameExtras.populated(seed) if extras else None)
    f = decode(pk, version)
    assert f.complete and f.frame_number == frame_number and f.timestamp_s == ts
    assert [rb.id for rb in f.rigid_bodies] == [rb.id for rb in bodies]
    for got, want in zip(f.rigid_bodies, bodies):
        assert got.position == pytest.approx(want.position, rel=1e-6, abs=1e-6)
        assert got.tracking_valid == want.tracking_valid


def _counting_survives(data: bytes, version) -> None:
    dec = CountingDecoder(version)
    msg = dec.decode(data)
    assert msg is not None or dec.malformed == 1


@settings(max_examples=5000, **SETTINGS)
@given(data=st.binary(max_size=600), version=st.sampled_from(VERSIONS + [(2, 9), (9, 9)]))
def test_random_bytes_never_raise(data, version):
    _counting_survives(data, version)
    try:
        decode(data, version)
    except DecodeError:
        pass


_BASE = {}
for _v in VERSIONS:
    _BASE[_v, 'frame'] = _frame(_v)
    _BASE[_v, 'model'] = encode_modeldef([BodyDef('robot', 1, markers=[(0, 0, 0)])], _v,
                                         marker_sets=[('robot', ['a'])])
    _BASE[_v, 'info'] = encode_server_info(_v)


@settings(max_examples=3000, **SETTINGS)
@given(version=st.sampled_from(VERSIONS), message=st.sampled_from(['frame', 'model', 'info']),
       edits=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1,
                      max_size=8),
       cut=st.integers(0, 10**6))
def test_corrupted_valid_packets_never_raise(version, message, edits, cut):
    pk = bytearray(_BASE[version, message])
    for pos, value in edits:
        pk[4 + pos % (len(pk) - 4)] = value         # keep the header, corrupt the body
    pk = bytes(pk[:max(4, cut % (len(pk) + 1))])
    _counting_survives(pk, version)
    dec = CountingDecoder(version)
    msg = dec.decode(pk)
    if isinstance(msg, FrameOfData):
        assert all(len(rb.position) == 3 and len(rb.orientation) == 4 for rb in msg.rigid_bodies)


@settings(max_examples=1500, **SETTINGS)
@given(version=st.sampled_from(VERSIONS), counts=st.lists(st.integers(-2**31, 2**31 - 1),
                                                          min_size=1, max_size=12))
def test_frames_of_arbitrary_counts_never_raise(version, counts):
    payload = struct.pack('<i', 1) + b''.join(struct.pack('<i', c) for c in counts)
    _counting_survives(p.packet(p.NAT_FRAMEOFDATA, payload), version)
    _counting_survives(p.packet(p.NAT_MODELDEF, payload), version)


def test_nan_poses_decode_as_streamed():
    f = decode(encode_frame(1, [rigid_body(1, (math.nan, 0, 0))], (4, 1)), (4, 1))
    assert math.isnan(f.rigid_bodies[0].position[0])
