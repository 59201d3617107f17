"""gr-natnet: decode NatNet captures, replay them, or serve a trajectory (loopback by default).

  gr-natnet dump FILE [--version X.Y] [--json] [--ports 1510,1511]
  gr-natnet replay FILE [--bind 127.0.0.1] [--port 1510] [--speed 1.0] [--loop] [--version X.Y]
  gr-natnet serve [--csv FILE] [--version 4.1] [--rate 120] [--bind 127.0.0.1] [--port 1510]

FILE is a pcap or pcapng capture (Wireshark, tcpdump) — UDP payloads on the NatNet ports — or a
single raw packet. The version comes from the capture's own SERVERINFO when it holds one, else
from --version.
"""
from __future__ import annotations

import argparse
import bisect
import csv
import json
import math
from pathlib import Path
import sys
import time

from gr_tracking_bridge.core.natnet import protocol as p
from gr_tracking_bridge.core.natnet.decoder import (decode, DecodeError, FrameOfData, ModelDef,
                                                    ServerInfo, split_header)
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, rigid_body
from gr_tracking_bridge.core.natnet.pcap import is_capture, PcapError, read_udp


def load_packets(path: str, ports: set[int]) -> list[tuple[float, tuple, bytes]]:
    """(t_s, source address, payload) per NatNet packet in a capture, or the one raw packet."""
    data = Path(path).read_bytes()
    if not is_capture(data[:4]):
        return [(0.0, ('', 0), data)]
    return [(d.t_s, d.src, d.payload) for d in read_udp(path)
            if d.src[1] in ports or d.dst[1] in ports]


def capture_version(packets) -> p.Version | None:
    for _t, _src, payload in packets:
        try:
            message_id, _ = split_header(payload)
            if message_id == p.NAT_SERVERINFO:
                return decode(payload).version
        except DecodeError:
            continue
    return None


def to_json(msg) -> dict:
    if isinstance(msg, FrameOfData):
        out = {'type': 'frame', 'frame_number': msg.frame_number, 'timestamp_s': msg.timestamp_s,
               'rigid_bodies': [{'id': rb.id, 'position_m': list(rb.position),
                                 'orientation_xyzw': list(rb.orientation),
                                 'tracking_valid': rb.tracking_valid,
                                 'mean_error_m': rb.mean_error} for rb in msg.rigid_bodies]}
        if not msg.complete:
            out['error'] = msg.error
        return out
    if isinstance(msg, ServerInfo):
        return {'type': 'server_info', 'app_name': msg.app_name,
                'app_version': list(msg.app_version), 'natnet_version': list(msg.natnet_version),
                'clock_frequency_hz': msg.clock_frequency_hz, 'data_port': msg.data_port,
                'is_multicast': msg.is_multicast, 'multicast_group': msg.multicast_group}
    if isinstance(msg, ModelDef):
        return {'type': 'model_def', 'names': [rb.name for rb in msg.rigid_bodies],
                'rigid_bodies': [{'id': rb.id, 'name': rb.name, 'parent_id': rb.parent_id}
                                 for rb in msg.rigid_bodies]}
    name = getattr(msg, 'name', None) or type(msg).__name__.lower()
    return {'type': {'EchoResponse': 'echo_response', 'Response': 'response'}.get(
        type(msg).__name__, name)}


def _text(obj: dict) -> str:
    if obj['type'] == 'frame':
        bodies = ' '.join(
            f'[{rb["id"]}{"" if rb["tracking_valid"] else " LOST"} '
            + ' '.join(f'{v:+.4f}' for v in rb['position_m']) + ']' for rb in obj['rigid_bodies'])
        return f'frame {obj["frame_number"]} t={obj["timestamp_s"]:.4f}s {bodies}'
    if obj['type'] == 'server_info':
        v = obj['natnet_version']
        return (f'server_info {obj["app_name"]!r} NatNet {v[0]}.{v[1]} '
                f'f={obj["clock_frequency_hz"]}')
    if obj['type'] == 'model_def':
        return 'model_def ' + ', '.join(f'{b["id"]}={b["name"]}' for b in obj['rigid_bodies'])
    return ' '.join(f'{k}={v}' for k, v in obj.items())


def cmd_dump(args) -> int:
    packets = load_packets(args.file, args.ports)
    version = capture_version(packets) or args.version
    missing_version = False
    for _t, _src, payload in packets:
        try:
            obj = to_json(decode(payload, version))
        except DecodeError as exc:
            missing_version |= 'needs a NatNet version' in str(exc)
            obj = {'type': 'malformed', 'error': str(exc)}
        print(json.dumps(obj) if args.json else _text(obj))
    if missing_version:
        print('gr-natnet: the capture holds no SERVERINFO; pass --version X.Y', file=sys.stderr)
        return 2
    return 0


def _serve(emu: NatNetEmulator, body: str) -> None:
    emu.start()
    print(f'gr-natnet: NatNet {emu.version[0]}.{emu.version[1]} {body} on '
          f'{emu.bind_address}:{emu.command_port}', file=sys.stderr, flush=True)


def cmd_replay(args) -> int:
    packets = load_packets(args.file, args.ports)
    version = capture_version(packets) or args.version
    if version is None:
        print('gr-natnet: the capture holds no SERVERINFO; pass --version X.Y', file=sys.stderr)
        return 2
    frames, modeldef = [], None
    for t, _src, payload in packets:
        try:
            message_id, _ = split_header(payload)
        except DecodeError:
            continue
        if message_id == p.NAT_FRAMEOFDATA:
            frames.append((t, payload))
        elif message_id == p.NAT_MODELDEF and modeldef is None:
            modeldef = payload
    if not frames:
        print('gr-natnet: no NAT_FRAMEOFDATA in the capture', file=sys.stderr)
        return 1
    emu = NatNetEmulator(version, bind_address=args.bind, command_port=args.port, rate_hz=0,
                         multicast=args.multicast, data_port=args.data_port)
    emu.modeldef_raw = modeldef
    _serve(emu, f'replaying {len(frames)} frames of {args.file}')
    try:
        while True:
            t_first, start = frames[0][0], time.monotonic()
            for t, payload in frames:
                delay = (t - t_first) / args.speed - (time.monotonic() - start)
                time.sleep(max(0.0, delay) if t > 0 else 1.0 / 120.0)
                emu.send_packet(payload)
            if not args.loop:
                break
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


def _csv_trajectory(path: str):
    rows = []
    with open(path, newline='') as f:
        for row in csv.DictReader(f):
            rows.append((float(row['t_s']), tuple(float(row[k]) for k in ('x', 'y', 'z')),
                         tuple(float(row.get(k, d)) for k, d in
                               (('qx', 0), ('qy', 0), ('qz', 0), ('qw', 1)))))
    if not rows:
        raise ValueError(f'{path}: no rows (columns t_s,x,y,z[,qx,qy,qz,qw])')
    rows.sort(key=lambda r: r[0])
    times = [r[0] for r in rows]
    period = times[-1] - times[0]

    def trajectory(t):      # sample-and-hold, looped
        tt = times[0] + (t % period if period > 0 else 0.0)
        i = max(0, bisect.bisect_right(times, tt) - 1)
        return [rigid_body(1, rows[i][1], rows[i][2], 0.0002)]
    return trajectory


def cmd_serve(args) -> int:
    if args.csv:
        try:
            trajectory = _csv_trajectory(args.csv)
        except (OSError, ValueError, KeyError) as exc:
            print(f'gr-natnet: bad trajectory CSV: {exc}', file=sys.stderr)
            return 1
    else:
        def trajectory(t):      # 0.5 m circle at 0.1 rev/s, Motive Y-up
            a = 2 * math.pi * 0.1 * t
            return [rigid_body(1, (0.5 * math.cos(a), 0.05, -0.5 * math.sin(a)),
                               (0.0, math.sin((a + math.pi / 2) / 2), 0.0,
                                math.cos((a + math.pi / 2) / 2)), 0.0002)]
    emu = NatNetEmulator(args.version or (4, 1), bind_address=args.bind, command_port=args.port,
                         bodies=[BodyDef(args.body, 1)], trajectory=trajectory,
                         rate_hz=args.rate, multicast=args.multicast, data_port=args.data_port)
    _serve(emu, f'serving body {args.body!r} at {args.rate:g} Hz')
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


def _version(text: str) -> p.Version:
    try:
        return p.parse_version(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _ports(text: str) -> set[int]:
    return {int(x) for x in text.split(',') if x}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='gr-natnet', description=__doc__.split('\n\n')[0])
    sub = ap.add_subparsers(dest='cmd', required=True)
    for name in ('dump', 'replay'):
        s = sub.add_parser(name)
        s.add_argument('file')
        s.add_argument('--version', type=_version, default=None,
                       help='NatNet version when the capture has no SERVERINFO')
        s.add_argument('--ports', type=_ports, default={1510, 1511},
                       help='UDP ports holding NatNet (default 1510,1511)')
    sub.choices['dump'].add_argument('--json', action='store_true',
                                     help='one JSON object per packet')
    for name in ('replay', 'serve'):
        s = sub.choices.get(name) or sub.add_parser(name)
        s.add_argument('--bind', default='127.0.0.1', help='server address (default loopback)')
        s.add_argument('--port', type=int, default=p.DEFAULT_COMMAND_PORT, help='command port')
        s.add_argument('--multicast', action='store_true', help='stream multicast (TTL 0)')
        s.add_argument('--data-port', type=int, default=p.DEFAULT_DATA_PORT)
    sub.choices['replay'].add_argument('--speed', type=float, default=1.0)
    sub.choices['replay'].add_argument('--loop', action='store_true')
    serve = sub.choices['serve']
    serve.add_argument('--csv', help='trajectory CSV: t_s,x,y,z[,qx,qy,qz,qw] (as streamed)')
    serve.add_argument('--version', type=_version, default=None)
    serve.add_argument('--rate', type=float, default=120.0)
    serve.add_argument('--body', default='robot')
    args = ap.parse_args(argv)
    try:
        return {'dump': cmd_dump, 'replay': cmd_replay, 'serve': cmd_serve}[args.cmd](args)
    except (OSError, PcapError) as exc:
        print(f'gr-natnet: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
