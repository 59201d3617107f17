"""Captures: pcap/pcapng written here by an independent writer, read back by `gr-natnet dump`."""
from __future__ import annotations

import json
import shutil
import socket
import struct
import subprocess
import sys
import threading

from gr_tracking_bridge.cli import natnet as cli
from gr_tracking_bridge.core.natnet.client import ClientConfig, NatNetClient
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, encode_frame, FrameExtras, rigid_body
from gr_tracking_bridge.core.natnet.pcap import read_udp
import numpy as np
import pytest
from ros_harness import wait_for

SERVER, CLIENT = ('10.0.0.5', 1510), ('10.0.0.9', 50123)
BODIES = [BodyDef('robot', 1), BodyDef('wand', 2)]


def _f32(v):
    return float(np.float32(v))


def _poses(i):
    return [rigid_body(1, (0.01 * i, 0.05, -0.02 * i), (0.0, 0.0, 0.0, 1.0), 0.0003),
            rigid_body(2, (1.0, 2.0, 3.0), tracking_valid=(i % 2 == 0))]


def _ipv4_fragments(src, dst, payload: bytes, ident: int, mtu: int = 1500) -> list[bytes]:
    """UDP in IPv4, split into fragments of at most `mtu` bytes (RFC 791)."""
    udp = struct.pack('>HHHH', src[1], dst[1], 8 + len(payload), 0) + payload
    chunk = (mtu - 20) // 8 * 8
    out = []
    for off in range(0, len(udp), chunk):
        part = udp[off:off + chunk]
        more = off + chunk < len(udp)
        hdr = struct.pack('>BBHHHBBH4s4s', 0x45, 0, 20 + len(part), ident,
                          (0x2000 if more else 0) | (off // 8), 64, 17, 0,
                          socket.inet_aton(src[0]), socket.inet_aton(dst[0]))
        out.append(hdr + part)
    return out


def _ethernet(ip: bytes) -> bytes:
    return b'\x02' * 6 + b'\x04' * 6 + b'\x08\x00' + ip


def write_pcap(path, records):
    """records: (t_s, ip packet). Little-endian, µs, Ethernet."""
    with open(path, 'wb') as f:
        f.write(struct.pack('<IHHiIII', 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
        for t, ip in records:
            frame = _ethernet(ip)
            sec = int(t)
            f.write(struct.pack('<IIII', sec, int(round((t - sec) * 1e6)), len(frame),
                                len(frame)) + frame)


def write_pcapng(path, records):
    """records: (t_s, ip packet). SHB + IDB (raw IPv4, if_tsresol = 9 → ns) + EPBs."""
    def block(btype, body):
        body += b'\0' * (-len(body) % 4)
        n = 12 + len(body)
        return struct.pack('<II', btype, n) + body + struct.pack('<I', n)
    with open(path, 'wb') as f:
        f.write(block(0x0A0D0D0A, struct.pack('<IHHq', 0x1A2B3C4D, 1, 0, -1)))
        opts = struct.pack('<HHB3x', 9, 1, 9) + struct.pack('<HH', 0, 0)
        f.write(block(1, struct.pack('<HHI', 101, 0, 65535) + opts))
        for t, ip in records:
            ns = int(round(t * 1e9))
            f.write(block(6, struct.pack('<IIIII', 0, ns >> 32, ns & 0xFFFFFFFF, len(ip),
                                         len(ip)) + ip))


def _capture(version, n_frames=6, big=False, spacing_s=0.001):
    emu = NatNetEmulator(version, bodies=BODIES, rate_hz=0)
    try:
        packets = [(CLIENT, SERVER, b'\x00\x00\x00\x00'), (SERVER, CLIENT,
                                                           emu.server_info_packet()),
                   (SERVER, CLIENT, emu.modeldef_packet())]
        for i in range(n_frames):
            packets.append((SERVER, CLIENT, emu.frame_packet(_poses(i), 0.01 * i)))
        if big:   # > MTU: IP-fragmented on the wire
            many = [rigid_body(100 + k, (k, 0, 0)) for k in range(120)]
            packets.append((SERVER, CLIENT, encode_frame(999, many, version,
                                                         extras=FrameExtras.populated(1))))
    finally:
        emu.stop()
    records = []
    for k, (src, dst, payload) in enumerate(packets):
        for ip in _ipv4_fragments(src, dst, payload, ident=k + 1):
            records.append((1700000000.0 + spacing_s * k, ip))
    return packets, records


def _dump(capsys, *argv):
    code = cli.main(['dump', *map(str, argv)])
    out = capsys.readouterr()
    return code, [json.loads(line) for line in out.out.splitlines() if line.strip()], out.err


@pytest.mark.parametrize('writer', [write_pcap, write_pcapng])
@pytest.mark.parametrize('version', [(3, 1), (4, 1)])
def test_capture_round_trip_through_dump_json(tmp_path, capsys, writer, version):
    packets, records = _capture(version, big=True)
    path = tmp_path / ('cap.pcap' if writer is write_pcap else 'cap.pcapng')
    writer(path, records)
    assert [d.payload for d in read_udp(path)] == [pk for _s, _d, pk in packets]
    code, objs, _err = _dump(capsys, path, '--json')
    assert code == 0
    assert [o['type'] for o in objs] == ['connect', 'server_info', 'model_def'] + ['frame'] * 7
    assert objs[1]['natnet_version'][:2] == list(version)
    assert objs[2]['names'] == ['robot', 'wand']
    for i, o in enumerate(objs[3:9]):
        assert o['frame_number'] == i + 1 and o['timestamp_s'] == pytest.approx(0.01 * i)
        want = _poses(i)
        assert [rb['id'] for rb in o['rigid_bodies']] == [1, 2]
        for got, w in zip(o['rigid_bodies'], want):
            assert got['position_m'] == [_f32(v) for v in w.position]
            assert got['orientation_xyzw'] == [_f32(v) for v in w.orientation]
            assert got['tracking_valid'] == w.tracking_valid
            assert got['mean_error_m'] == _f32(w.mean_error)
    assert len(objs[9]['rigid_bodies']) == 120       # the reassembled fragmented frame


def test_version_comes_from_the_flag_when_the_capture_has_no_serverinfo(tmp_path, capsys):
    packets, records = _capture((4, 0))
    path = tmp_path / 'frames_only.pcap'
    write_pcap(path, records[3:])        # drop connect, SERVERINFO, MODELDEF
    code, objs, err = _dump(capsys, path, '--json')
    assert code == 2 and 'pass --version' in err
    code, objs, _ = _dump(capsys, path, '--json', '--version', '4.0')
    assert code == 0 and [o['frame_number'] for o in objs] == [1, 2, 3, 4, 5, 6]


def test_a_raw_packet_file_is_one_packet(tmp_path, capsys):
    raw = tmp_path / 'frame.bin'
    raw.write_bytes(encode_frame(77, _poses(3), (3, 0)))
    code, objs, _ = _dump(capsys, raw, '--json', '--version', '3.0')
    assert code == 0 and len(objs) == 1 and objs[0]['frame_number'] == 77
    code = cli.main(['dump', str(raw), '--version', '3.0'])
    assert code == 0 and 'frame 77' in capsys.readouterr().out


def test_replay_feeds_a_capture_to_a_client(tmp_path):
    packets, records = _capture((4, 1), n_frames=100, spacing_s=0.01)   # 1 s of stream
    path = tmp_path / 'cap.pcap'
    write_pcap(path, records)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    got = []
    client = NatNetClient(ClientConfig(command_port=port, keepalive_s=0.1, connect_retry_s=0.1),
                          on_frame=lambda f, s, r: got.append(f.frame_number))
    client.start()
    t = threading.Thread(target=cli.main, args=(['replay', str(path), '--port', str(port),
                                                 '--speed', '1'],), daemon=True)
    try:
        t.start()
        wait_for(lambda: client.names_by_id == {1: 'robot', 2: 'wand'} and len(got) >= 20, 15.0,
                 what='replayed frames')
        assert set(got) <= set(range(1, 101))
    finally:
        t.join(timeout=10.0)      # the replay ends with the capture
        client.stop()
    assert not t.is_alive()


def test_the_console_script_dumps_a_capture(tmp_path):
    _packets, records = _capture((4, 1))
    path = tmp_path / 'cap.pcapng'
    write_pcapng(path, records)
    exe = shutil.which('gr-natnet')
    cmd = [exe] if exe else [sys.executable, '-m', 'gr_tracking_bridge.cli.natnet']
    out = subprocess.run(cmd + ['dump', str(path), '--json'], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    objs = [json.loads(line) for line in out.splitlines()]
    assert [o['frame_number'] for o in objs if o['type'] == 'frame'] == [1, 2, 3, 4, 5, 6]


def test_serve_trajectory_csv_is_sampled_and_held_and_looped(tmp_path):
    path = tmp_path / 'traj.csv'
    path.write_text('t_s,x,y,z\n0.0,0.0,0.0,0.0\n1.0,1.0,0.0,0.0\n2.0,2.0,0.0,0.0\n')
    traj = cli._csv_trajectory(str(path))
    assert traj(0.5)[0].position[0] == 0.0
    assert traj(1.5)[0].position[0] == 1.0
    assert traj(2.5)[0].position[0] == 0.0       # looped: period 2 s
    assert traj(0.0)[0].orientation == (0.0, 0.0, 0.0, 1.0)
