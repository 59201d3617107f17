"""NatNet client ↔ emulator over real UDP sockets on 127.0.0.1 (no ROS)."""
from __future__ import annotations

import socket
import threading
import time

from gr_tracking_bridge.core.natnet import protocol as p
from gr_tracking_bridge.core.natnet.client import ClientConfig, EchoClock, NatNetClient
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, encode_frame, rigid_body
import pytest
from ros_harness import wait_for

BODIES = [BodyDef('robot', 1)]


def _traj(t):
    return [rigid_body(1, (t, 0.0, 0.0))]


class Collector:
    def __init__(self):
        self.frames = []
        self.lock = threading.Lock()

    def __call__(self, frame, stamp_ns, receipt_ns):
        with self.lock:
            self.frames.append((frame, stamp_ns, receipt_ns))

    def __len__(self):
        return len(self.frames)


def _client(emu, collector, **kw):
    cfg = ClientConfig(command_port=emu.command_port, keepalive_s=0.1, connect_retry_s=0.2,
                       **kw)
    c = NatNetClient(cfg, on_frame=collector)
    c.start()
    return c


def test_unicast_handshake_modeldef_keepalive_and_frames():
    col = Collector()
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_traj, rate_hz=100) as emu:
        c = _client(emu, col)
        try:
            wait_for(lambda: len(col) >= 30 and c.names_by_id, 10.0, what='frames + MODELDEF')
            assert c.server_info.version == (4, 1)
            assert c.names_by_id == {1: 'robot'}
            assert emu.requests[p.NAT_CONNECT] >= 1 and emu.requests[p.NAT_REQUEST_MODELDEF] >= 1
            wait_for(lambda: emu.requests.get(p.NAT_KEEPALIVE, 0) >= 2, 5.0, what='keepalives')
            numbers = [f.frame_number for f, _s, _r in col.frames]
            assert numbers == sorted(numbers)
            assert c.decoder.malformed == 0 and c.stats.duplicates == 0
        finally:
            c.stop()


def test_modeldef_is_requested_again_when_the_model_changes():
    col = Collector()
    with NatNetEmulator((3, 1), bodies=BODIES, trajectory=_traj, rate_hz=100) as emu:
        c = _client(emu, col)
        try:
            wait_for(lambda: c.names_by_id == {1: 'robot'}, 10.0, what='first MODELDEF')
            emu.set_bodies([BodyDef('rover', 1)])
            wait_for(lambda: c.names_by_id == {1: 'rover'}, 10.0, what='refreshed MODELDEF')
        finally:
            c.stop()


def test_unknown_rigid_body_id_triggers_a_modeldef_request():
    col = Collector()
    with NatNetEmulator((4, 0), bodies=BODIES, rate_hz=100) as emu:
        emu.push([rigid_body(1, (0, 0, 0))])
        c = _client(emu, col)
        try:
            wait_for(lambda: c.names_by_id == {1: 'robot'}, 10.0, what='first MODELDEF')
            before = c.stats.modeldef_requests
            with emu._lock:
                emu.bodies = [BodyDef('robot', 1), BodyDef('new', 5)]   # no params bit
            emu.push([rigid_body(1, (0, 0, 0)), rigid_body(5, (1, 1, 1))])
            wait_for(lambda: c.names_by_id.get(5) == 'new', 10.0, what='MODELDEF for id 5')
            assert c.stats.modeldef_requests > before
        finally:
            c.stop()


def test_frame_gaps_and_duplicates_are_counted():
    emu = NatNetEmulator((4, 1), rate_hz=0)
    try:
        c = NatNetClient(ClientConfig(command_port=emu.command_port, version_override=(4, 1)))
        src = ('127.0.0.1', emu.command_port)
        for n in (1, 2, 5, 5, 4, 6):
            c.handle_packet(encode_frame(n, [], (4, 1)), src, 0)
        assert c.stats.frames == 6 and c.stats.gaps == 2 and c.stats.duplicates == 2
    finally:
        emu.stop()


def test_packets_from_other_addresses_are_dropped():
    col = Collector()
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_traj, rate_hz=50) as emu:
        c = _client(emu, col)
        try:
            wait_for(lambda: len(col) >= 3, 10.0, what='frames')
            impostor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            impostor.bind(('127.0.0.2', 0))
            try:
                for _ in range(10):
                    impostor.sendto(encode_frame(10**6, [rigid_body(1, (9, 9, 9))], (4, 1)),
                                    c.command_socket_address)
            finally:
                impostor.close()
            wait_for(lambda: c.stats.rejected_source >= 10, 5.0, what='rejections')
            assert all(f.frame_number < 10**6 for f, _s, _r in col.frames)
        finally:
            c.stop()


def test_server_silence_triggers_reconnect_and_streaming_resumes():
    col = Collector()
    emu = NatNetEmulator((4, 1), bodies=BODIES, trajectory=_traj, rate_hz=100).start()
    port = emu.command_port
    c = NatNetClient(ClientConfig(command_port=port, keepalive_s=0.1, connect_retry_s=0.2,
                                  server_timeout_s=0.5), on_frame=col)
    c.start()
    try:
        wait_for(lambda: len(col) >= 10, 10.0, what='frames')
        emu.stop()                                   # Motive quits
        wait_for(lambda: c.stats.reconnects >= 1 and not c.connected, 10.0, what='watchdog')
        emu = NatNetEmulator((3, 1), bodies=BODIES, trajectory=_traj, rate_hz=100,
                             command_port=port).start()       # Motive restarts, older stream
        n = len(col)
        wait_for(lambda: c.connected and len(col) >= n + 10, 10.0, what='frames after restart')
        assert c.decoder.version == (3, 1)
    finally:
        c.stop()
        emu.stop()


@pytest.mark.parametrize('source', ['receipt_minus_latency', 'capture'])
def test_stamps_remove_the_motive_latency(source):
    col = Collector()
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_traj, rate_hz=100,
                        latency_s=0.020) as emu:
        c = _client(emu, col, stamp_source=source, echo_period_s=0.1)
        try:
            wait_for(lambda: len(col) >= 60 and c.echo_clock.accepted >= 3, 10.0,
                     what='frames + echoes')
            lat = sorted((r - s) * 1e-9 for _f, s, r in col.frames[-30:])
            # Motive says 20 ms; loopback transit + scheduling adds a little (loaded machine)
            assert 0.018 < lat[len(lat) // 2] < 0.040
            stamps = [s for _f, s, _r in col.frames[-30:]]
            assert all(b > a for a, b in zip(stamps, stamps[1:]))
        finally:
            c.stop()


def test_echo_clock_recovers_offset_and_skew():
    clock = EchoClock()
    f = 1_000_000
    skew = 50e-6
    for i in range(40):                    # 4 s of echoes every 0.1 s, RTT 200 µs ± jitter
        t0 = 10**12 + i * 100_000_000
        rtt = 200_000 + (i % 3) * 300_000
        server_s = 5000.0 + (t0 + rtt / 2 - 10**12) * 1e-9 * (1 + skew)
        clock.add(t0, t0 + rtt, int(server_s * f), f)
    assert clock.skew == pytest.approx(skew, abs=5e-6)
    t_probe = 10**12 + 4_500_000_000
    s_probe = 5000.0 + 4.5 * (1 + skew)
    assert abs(clock.to_client_ns(s_probe) - t_probe) < 20_000     # 20 µs


def test_multicast_on_loopback():
    col = Collector()
    port = 47000 + (time.monotonic_ns() // 1000) % 1000
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_traj, rate_hz=100, multicast=True,
                        data_port=port) as emu:
        c = _client(emu, col, multicast=True, data_port=port)
        try:
            wait_for(lambda: len(col) >= 20, 10.0, what='multicast frames')
            assert c.stats.keepalives_sent == 0
        finally:
            c.stop()


def test_a_transport_mismatch_is_reported():
    logs = []
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_traj, rate_hz=10,
                        multicast=False) as emu:
        c = NatNetClient(ClientConfig(command_port=emu.command_port, multicast=True,
                                      data_port=47999),
                         on_log=lambda level, text: logs.append((level, text)))
        c.start()
        try:
            wait_for(lambda: c.connected, 10.0, what='SERVERINFO')
        finally:
            c.stop()
    assert any(level == 'warn' and 'Motive streams unicast' in text for level, text in logs)
