"""Emulator packets decoded by the independent `natnet` 0.3.0 decoder (PyPI) agree with ours.

natnet 0.3.0 is driven on raw bytes through its PacketBuffer / DataFrame / DataDescriptions /
ServerInfo readers (what its NatNetClient does after recvfrom). Its known gaps (reference
natnet.md §8) are respected: it does not read the 4.1 precision timestamp, so the 4.1 suffix
`params` is compared only from our side; ids are read unsigned there.
"""
from __future__ import annotations

import math

from gr_tracking_bridge.core.natnet.decoder import decode
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, rigid_body
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
from natnet.data_descriptions import DataDescriptions
from natnet.data_frame import DataFrame
from natnet.packet_buffer import PacketBuffer
from natnet.server_info import ServerInfo as TheirServerInfo
from natnet.version import Version
import pytest

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1)]


def _theirs(reader, packet: bytes, version):
    buf = PacketBuffer(packet)
    buf.pointer = 4                      # after iMessage, nDataBytes
    return reader.read_from_buffer(buf, Version(*version) if version else None)


def _assert_same_frame(packet: bytes, version) -> None:
    ours = decode(packet, version)
    theirs = _theirs(DataFrame, packet, version)
    assert ours.complete, ours.error
    assert theirs.prefix.frame_number == ours.frame_number & 0xFFFFFFFF
    assert len(theirs.rigid_bodies) == len(ours.rigid_bodies)
    for a, b in zip(ours.rigid_bodies, theirs.rigid_bodies):
        assert a.id & 0xFFFFFFFF == b.id_num
        assert a.position == b.pos and a.orientation == b.rot     # bit-identical floats
        assert a.mean_error == b.marker_error and a.tracking_valid == b.tracking_valid
    assert len(theirs.marker_sets) == ours.n_marker_sets
    assert len(theirs.unlabeled_marker_pos) == ours.n_unlabeled_markers
    assert len(theirs.skeletons) == ours.n_skeletons
    assert len(theirs.labeled_markers) == ours.n_labeled_markers
    assert len(theirs.force_plates) == ours.n_force_plates
    assert len(theirs.devices) == ours.n_devices
    if version >= (4, 1):
        assert len(theirs.assets) == ours.n_assets
    s = theirs.suffix
    assert s.timestamp == ours.timestamp_s
    assert (s.stamp_camera_mid_exposure, s.stamp_data_received, s.stamp_transmit) == (
        ours.mid_exposure_ticks, ours.data_received_ticks, ours.transmit_ticks)
    if version < (4, 1):
        assert s.param == ours.params


@pytest.mark.parametrize('version', VERSIONS)
def test_emulator_stream_decodes_identically_in_natnet_0_3_0(version):
    bodies = [BodyDef('robot', 1, markers=[(0.0, 0.0, 0.01), (0.05, 0.0, 0.0)]),
              BodyDef('calibration', 2)]

    def trajectory(t):
        return [rigid_body(1, (math.cos(t), 0.02, math.sin(t)), (0, math.sin(t / 2), 0,
                                                                 math.cos(t / 2)), 0.0005),
                rigid_body(2, (0.0, 0.0, 0.0), tracking_valid=False)]
    emu = NatNetEmulator(version, bodies=bodies, trajectory=trajectory, rate_hz=0)
    try:
        for i in range(50):
            _assert_same_frame(emu.frame_packet(trajectory(0.1 * i), 0.1 * i), version)
        info = emu.server_info_packet()
        theirs = _theirs(TheirServerInfo, info, None)
        ours = decode(info)
        assert theirs.application_name == ours.app_name
        assert theirs.nat_net_protocol_version.components[:2] == ours.version == version
        md = emu.modeldef_packet()
        theirs = _theirs(DataDescriptions, md, version)
        ours = decode(md, version)
        assert {d.id_num: d.name for d in theirs.rigid_bodies} == ours.names_by_id()
        assert [len(d.markers) for d in theirs.rigid_bodies] == [
            d.n_markers for d in ours.rigid_bodies]
    finally:
        emu.stop()


_f32 = st.floats(-100, 100, allow_nan=False, width=32)


@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(version=st.sampled_from(VERSIONS),
       poses=st.lists(st.tuples(st.integers(0, 10**6), st.tuples(_f32, _f32, _f32),
                                st.tuples(_f32, _f32, _f32, _f32), st.booleans()), max_size=5))
def test_random_frames_decode_identically_in_natnet_0_3_0(version, poses):
    emu = NatNetEmulator(version, rate_hz=0)
    try:
        packet = emu.frame_packet([rigid_body(i, pos, q, 0.001, v) for i, pos, q, v in poses],
                                  1.5)
    finally:
        emu.stop()
    _assert_same_frame(packet, version)
