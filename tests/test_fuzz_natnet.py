"""Seeded mutation fuzzing of the NatNet receive path (issue 7, "Fuzzing and input safety").

More than 100 000 packets — valid packets of every supported version (3.0, 3.1, 4.0, 4.1) built
with `core/natnet/encoder.py`, then mutated (bit flips, byte overwrites, inserted/deleted runs,
truncation, extension, int32 fields overwritten with huge/negative counts, a rewritten header
length, splices of two packets), plus plain random bytes — go through three contracts:

* `decoder.decode(packet, version)` returns a known message type or raises `DecodeError`
  (nothing else), for the packet's own version, a wrong version and no version;
* `CountingDecoder.decode` never raises and counts every packet exactly once;
* `NatNetClient.handle_packet` (the client's receive path, fed raw datagrams without sockets)
  never raises and hands on only frames whose bodies the bridge's conversion
  (`frames.to_z_up`, `MembraneCalibration.apply`, `sanitise_name`) takes without an exception.

A plain loop with `random.Random(seed)` keeps it fast (< 30 s here) and reproducible: a failure
names the seed and index that reproduce it (`_packets(seed)` regenerates the same stream).
"""
from __future__ import annotations

import math
import random
import socket
import struct
import time

from gr_tracking_bridge.core.natnet import decoder as dec
from gr_tracking_bridge.core.natnet import encoder as enc
from gr_tracking_bridge.core.natnet import protocol as p
from gr_tracking_bridge.core.natnet.bridge_config import sanitise_name
from gr_tracking_bridge.core.natnet.client import ClientConfig, NatNetClient
from gr_tracking_bridge.core.natnet.frames import MembraneCalibration, to_z_up
import pytest

VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1))
N_PACKETS = 100_000
MESSAGE_TYPES = (dec.FrameOfData, dec.ServerInfo, dec.ModelDef, dec.EchoResponse,
                 dec.Response, dec.OtherMessage)
INTERESTING_I32 = (0, 1, -1, 2, 255, 256, 0x7FFF, 0xFFFF, 0x10000, 0x7FFFFFFF, -0x80000000,
                   -2, 1 << 20, 1 << 24, 38, 39, 1000, 65503)
INTERESTING_U16 = (0, 1, 4, 0x7FFF, 0xFFFF, 65503, 65535)


def _seed_corpus() -> list[tuple[bytes, tuple[int, int]]]:
    """Valid packets of every message type and version, built by the emulator's encoder."""
    corpus = []
    for v in VERSIONS:
        bodies = [enc.rigid_body(i, (0.1 * i, 0.2, -0.3), (0.0, 0.0, math.sin(0.1 * i),
                                                           math.cos(0.1 * i)), 1e-4,
                                 tracking_valid=i % 3 != 0) for i in range(1, 6)]
        for n_bodies in (0, 1, 5):
            for extras in (None, enc.FrameExtras.populated(seed=n_bodies)):
                corpus.append((enc.encode_frame(1000 + n_bodies, bodies[:n_bodies], v,
                                                timestamp_s=12.5, mid_exposure_ticks=10 ** 9,
                                                data_received_ticks=10 ** 9 + 500,
                                                transmit_ticks=10 ** 9 + 900,
                                                params=p.FRAME_MODELS_CHANGED,
                                                precision_timestamp_s=7,
                                                precision_timestamp_frac=9, extras=extras), v))
        corpus.append((enc.encode_server_info(v, is_multicast=v[1] == 1), v))
        defs = [enc.BodyDef('robot', 1, markers=[(0.0, 0.01, 0.02)] * 3),
                enc.BodyDef('membrane centre', 2, parent_id=1, offset_m=(0.1, 0.0, 0.0))]
        corpus.append((enc.encode_modeldef(defs, v, marker_sets=[('robot', ['m1', 'm2'])],
                                           skeletons=[('sk', 3, defs[:1])],
                                           cameras=[('cam0', (1.0, 2.0, 3.0),
                                                     (0.0, 0.0, 0.0, 1.0))]), v))
    corpus.append((enc.encode_echo_response(123456789, 987654321), (4, 1)))
    corpus.append((enc.encode_request(p.NAT_RESPONSE, 'OK'), (4, 1)))
    corpus.append((enc.encode_connect((4, 1)), (4, 1)))
    corpus.append((p.packet(p.NAT_KEEPALIVE), (3, 0)))
    return corpus


def _mutate(rng: random.Random, data: bytes, other: bytes) -> bytes:
    """One to four random edits of a packet."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(10)
        n = len(b)
        if op == 0 and n:                                   # flip bits
            i = rng.randrange(n)
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and n:                                 # random byte
            b[rng.randrange(n)] = rng.randrange(256)
        elif op == 2 and n >= 4:                            # an int32 field: huge/negative
            i = rng.randrange(n - 3)
            b[i:i + 4] = struct.pack('<i', rng.choice(INTERESTING_I32))
        elif op == 3 and n >= 4:                            # the header's declared length
            length = rng.choice(INTERESTING_U16 + (n - 4, n - 3, n - 5))
            b[2:4] = struct.pack('<H', min(0xFFFF, max(0, length)))
        elif op == 4:                                       # truncate
            del b[rng.randrange(n + 1):]
        elif op == 5:                                       # extend with junk
            b += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        elif op == 6 and n:                                 # delete a run
            i = rng.randrange(n)
            del b[i:i + rng.randint(1, 16)]
        elif op == 7:                                       # insert a run
            i = rng.randrange(n + 1)
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 8 and other:                             # splice two packets
            i, j = rng.randrange(n + 1), rng.randrange(len(other) + 1)
            b = b[:i] + bytearray(other[j:])
        elif op == 9 and n >= 2:                            # another message id
            b[0:2] = struct.pack('<H', rng.choice((0, 1, 3, 5, 7, 8, 13, 100, 0xFFFF)))
    return bytes(b)


def _packets(seed: int, n: int):
    """(index, packet, version) of the seeded stream: ~85 % mutations, ~15 % random bytes."""
    rng = random.Random(seed)
    corpus = _seed_corpus()
    for i in range(n):
        r = rng.random()
        pkt, v = rng.choice(corpus)
        if r < 0.10:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
        elif r < 0.15:                  # a header that fits, then random bytes
            body = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 400)))
            data = struct.pack('<HH', rng.choice((p.NAT_FRAMEOFDATA, p.NAT_MODELDEF,
                                                  p.NAT_SERVERINFO)), len(body)) + body
        else:
            data = _mutate(rng, pkt, rng.choice(corpus)[0])
        yield i, data, v


def _bridge_conversion(frame: dec.FrameOfData, names: dict[int, str]) -> None:
    """What natnet_bridge does with a frame's bodies (minus the publish)."""
    cal = MembraneCalibration.from_body((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    for rb in frame.rigid_bodies:
        name = names.get(rb.id, f'id{rb.id}')
        sanitise_name(name)
        if not rb.tracking_valid or not all(map(math.isfinite, rb.position + rb.orientation)):
            continue
        for up in ('y', 'z'):
            pos, quat = to_z_up(rb.position, rb.orientation, up)
            cal.apply(pos, quat)


def test_seed_corpus_decodes_cleanly():
    for pkt, v in _seed_corpus():
        msg = dec.decode(pkt, v)
        assert isinstance(msg, MESSAGE_TYPES)
        if isinstance(msg, dec.FrameOfData):
            assert msg.complete, msg.error


@pytest.mark.parametrize('seed', [0])
def test_hundred_thousand_fuzzed_packets_raise_nothing_but_decode_error(seed):
    t0 = time.monotonic()
    counting = dec.CountingDecoder()           # learns the version from fuzzed SERVERINFOs
    counting_fixed = dec.CountingDecoder((4, 1), override=True)
    frames_out = []
    # the client's own command socket (it sends MODELDEF requests when fuzzed SERVERINFOs or
    # unknown bodies arrive) talks to this loopback sink standing in for Motive
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(('127.0.0.1', 0))
    client = NatNetClient(ClientConfig(server_address='127.0.0.1', local_interface='127.0.0.1',
                                       command_port=sink.getsockname()[1]),
                          on_frame=lambda f, stamp, rx: frames_out.append(f))
    client._open_sockets()
    client.decoder.version = (3, 1)
    try:
        failures, outcomes = _fuzz(seed, counting, counting_fixed, client, frames_out)
    finally:
        client._close_sockets()
        sink.close()
    elapsed = time.monotonic() - t0
    assert not failures, '\n'.join(failures[:20])
    # every packet counted exactly once by the never-raising decoders
    for cd in (counting, counting_fixed):
        assert cd.decoded + cd.malformed - cd.partial + cd.no_version == N_PACKETS
    assert client.stats.packets == N_PACKETS
    assert client.stats.callback_errors == 0
    # the mutations reach deep into the decoder, not only its header check
    assert outcomes['complete_frames'] > 0.02 * N_PACKETS, outcomes
    assert outcomes['decode_error'] > 0.2 * N_PACKETS, outcomes
    assert counting_fixed.partial > 0, 'no mutation ever broke a frame tail only'
    assert elapsed < 120.0, f'{elapsed:.1f} s'   # ~15-25 s here; generous for a loaded machine


def _fuzz(seed, counting, counting_fixed, client, frames_out):
    failures: list[str] = []
    outcomes = {'decoded': 0, 'decode_error': 0, 'frames': 0, 'complete_frames': 0}
    for i, data, v in _packets(seed, N_PACKETS):
        wrong = VERSIONS[(VERSIONS.index(v) + 1 + i % 3) % 4]
        for version in (v, wrong, None):
            try:
                msg = dec.decode(data, version)
            except dec.DecodeError:
                outcomes['decode_error'] += 1
                continue
            except Exception as exc:  # noqa: BLE001 - exactly what this test hunts
                failures.append(f'decode seed={seed} i={i} version={version}: '
                                f'{type(exc).__name__}: {exc}')
                continue
            if not isinstance(msg, MESSAGE_TYPES):
                failures.append(f'decode seed={seed} i={i}: returned {type(msg).__name__}')
                continue
            outcomes['decoded'] += 1
            if isinstance(msg, dec.FrameOfData):
                outcomes['frames'] += 1
                outcomes['complete_frames'] += msg.complete
                # a count can never claim more bodies than the bytes could hold
                if len(msg.rigid_bodies) * p.RIGID_BODY.size > len(data):
                    failures.append(f'seed={seed} i={i}: {len(msg.rigid_bodies)} bodies '
                                    f'from {len(data)} bytes')
        for cd in (counting, counting_fixed):
            try:
                cd.decode(data)
            except Exception as exc:  # noqa: BLE001
                failures.append(f'CountingDecoder seed={seed} i={i}: '
                                f'{type(exc).__name__}: {exc}')
        try:
            client.handle_packet(data, ('127.0.0.1', p.DEFAULT_COMMAND_PORT), 10 ** 18 + i)
        except Exception as exc:  # noqa: BLE001
            failures.append(f'client seed={seed} i={i}: {type(exc).__name__}: {exc}')
        for frame in frames_out:
            try:
                _bridge_conversion(frame, client.names_by_id)
            except Exception as exc:  # noqa: BLE001
                failures.append(f'bridge conversion seed={seed} i={i}: '
                                f'{type(exc).__name__}: {exc}')
        frames_out.clear()
        if len(failures) > 20:
            break
    return failures, outcomes


def test_packets_from_another_address_never_reach_the_decoder():
    client = NatNetClient(ClientConfig(server_address='127.0.0.1'),
                          on_frame=lambda *a: pytest.fail('frame from a foreign source'))
    client.decoder.version = (4, 1)
    frame = enc.encode_frame(1, [enc.rigid_body(1, (0, 0, 0))], (4, 1))
    for addr in (('127.0.0.2', 1510), ('10.0.0.1', 1511), ('0.0.0.0', 1511)):
        client.handle_packet(frame, addr, 1)
    assert client.stats.rejected_source == 3
    assert client.decoder.decoded == client.decoder.malformed == 0
