"""`gr-bag info|play|recover|export`: inspect, replay, repair and export recorded runs.

    gr-bag info BAG [--json]
    gr-bag play BAG [--rate X] [--topics T ...] [--clock [HZ]] [--delay S]
                    [--wait-for-subscribers S] [--foxglove [--foxglove-port 8765]]
    gr-bag recover BAG [--force]
    gr-bag export BAG --topic T --csv [--out FILE]

BAG is a bag directory (metadata.yaml + <name>_N.mcap) or one .mcap file. Every failure prints
one line `gr-bag: error: ...` to stderr and exits with code 1 (2 for usage errors).
"""
from __future__ import annotations

import argparse
import collections
import csv
from datetime import datetime, timezone
import json
import os
import sys
import time

from gr_recording.core.bag.errors import BagError
from gr_recording.core.bag.player import Pacer, Ticker
from gr_recording.core.bag.reader import BagReader
from gr_recording.core.bag.recovery import recover_bag


def _size(n: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{int(n)} B'
        n /= 1024
    return f'{n} B'


def _stamp(ns: int) -> str:
    dt = datetime.fromtimestamp(ns // 10 ** 9, tz=timezone.utc)
    return f'{dt:%b %d %Y %H:%M:%S}.{ns % 10 ** 9:09d} ({ns // 10 ** 9}.{ns % 10 ** 9:09d})'


def cmd_info(args) -> int:
    with BagReader(args.bag) as r:
        info = r.info()
        distro = (r.metadata or {}).get('ros_distro', '')
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    topics = info['topics']
    width = max([len(t['name']) for t in topics] + [1])
    lines = [f'Files:             {", ".join(info["files"])}',
             f'Bag size:          {_size(info["size_bytes"])}',
             'Storage id:        mcap',
             f'ROS Distro:        {distro or "(bare file)"}',
             f'Duration:          {info["duration_ns"] / 1e9:.9f}s',
             f'Start:             {_stamp(info["start_ns"])}',
             f'End:               {_stamp(info["end_ns"])}',
             f'Messages:          {info["message_count"]}',
             f'Chunk compression: {", ".join(info["chunk_compression"]) or "none"}']
    for i, t in enumerate(topics):
        head = 'Topic information: ' if i == 0 else ' ' * 19
        lines.append(f'{head}Topic: {t["name"]:<{width}} | Type: {t["type"]} | '
                     f'Count: {t["count"]} | Serialization Format: cdr')
    if not topics:
        lines.append('Topic information:')
    print('\n'.join(lines))
    return 0


def cmd_recover(args) -> int:
    report = recover_bag(args.bag, force=args.force)
    for f in report.files:
        state = 'intact' if f.intact else f'rebuilt, {f.lost_bytes} damaged bytes dropped'
        print(f'{f.path}: {f.messages} messages ({state}){"; " + f.error if f.error else ""}')
    with BagReader(args.bag) as r:   # verify: the recovered bag reads as a whole
        n = sum(1 for _ in r.messages())
    print(f'recovered {args.bag}: {n} messages in {len(report.files)} file(s), '
          f'metadata.yaml written')
    return 0


def _flatten(msg, prefix: str = '') -> dict:
    out = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        key = f'{prefix}{name}'
        if hasattr(value, 'get_fields_and_field_types'):
            out.update(_flatten(value, key + '.'))
        elif isinstance(value, (str, bytes, bool, int, float)):
            out[key] = value
        else:
            items = list(value)
            if items and hasattr(items[0], 'get_fields_and_field_types'):
                out[key] = json.dumps([_flatten(v) for v in items])
            elif len(items) <= 64 and _is_fixed(msg, name):
                for i, v in enumerate(items):
                    out[f'{key}.{i}'] = float(v) if not isinstance(v, (str, bytes)) else v
            else:
                out[key] = json.dumps([v if isinstance(v, (str, int)) else float(v)
                                       for v in items])
    return out


def _is_fixed(msg, name: str) -> bool:
    return '[' in msg.get_fields_and_field_types()[name] and \
        not msg.get_fields_and_field_types()[name].startswith('sequence')


def cmd_export(args) -> int:
    from rclpy.serialization import deserialize_message

    from gr_common.ros.messages import message_class
    with BagReader(args.bag) as r:
        if args.topic not in r.topics:
            raise BagError(f'{args.bag}: no topic {args.topic}; it has '
                           f'{", ".join(sorted(r.topics)) or "none"}')
        info = r.topics[args.topic]
        try:
            cls = message_class(info.type)
        except (ImportError, AttributeError, ValueError) as exc:
            raise BagError(f'type {info.type} of {args.topic} is not installed ({exc})') from None
        out = open(args.out, 'w', newline='') if args.out else sys.stdout
        try:
            writer = None
            n = 0
            for m in r.messages([args.topic]):
                try:
                    row = _flatten(deserialize_message(m.data, cls))
                except Exception as exc:
                    raise BagError(f'{args.topic}: message {n} does not decode as {info.type} '
                                   f'({exc})') from None
                row = {'log_time_ns': m.log_time_ns, 'publish_time_ns': m.publish_time_ns,
                       **row}
                if writer is None:
                    writer = csv.DictWriter(out, fieldnames=list(row))
                    writer.writeheader()
                writer.writerow(row)
                n += 1
        finally:
            if out is not sys.stdout:
                out.close()
    print(f'exported {n} messages of {args.topic}', file=sys.stderr)
    return 0


def cmd_play(args) -> int:
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from gr_common.ros.messages import message_class, playback_qos
    with BagReader(args.bag) as r:
        topics = args.topics or sorted(r.topics)
        unknown = [t for t in topics if t not in r.topics]
        if unknown:
            raise BagError(f'{args.bag}: no topic(s) {", ".join(unknown)}; it has '
                           f'{", ".join(sorted(r.topics))}')
        classes = {}
        for t in topics:
            try:
                classes[t] = message_class(r.topics[t].type)
            except (ImportError, AttributeError, ValueError):
                print(f'gr-bag: warning: skipping {t}: type {r.topics[t].type} not installed',
                      file=sys.stderr)
        rclpy.init(args=['gr-bag', '--ros-args', *args.ros_args] if args.ros_args else None)
        node = rclpy.create_node('gr_bag_player')
        viewer = None
        try:
            if args.foxglove:
                from gr_live_view.nodes.hosting import ReplayViewer
                viewer = ReplayViewer(args, sorted(r.topics))
            pubs = {t: node.create_publisher(cls, t,
                                             playback_qos(r.topics[t].offered_qos_profiles))
                    for t, cls in classes.items()}
            pacer = Pacer(args.rate)
            if args.clock:
                clock_pub = node.create_publisher(Clock, '/clock', QoSProfile(
                    depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE))
                clock_msg = Clock()
                clock_last = [0]

                def publish_clock(ns: int) -> None:
                    ns = clock_last[0] = max(ns, clock_last[0])   # never backwards
                    clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(ns, 10 ** 9)
                    clock_pub.publish(clock_msg)
                pacer.ticker = Ticker(args.clock, publish_clock)
            if args.wait_for_subscribers:
                deadline = time.monotonic() + args.wait_for_subscribers
                while time.monotonic() < deadline and not all(
                        p.get_subscription_count() > 0 for p in pubs.values()):
                    time.sleep(0.05)
            time.sleep(args.delay)
            n, late = 0, 0.0
            ahead = ReadAhead(r.messages(list(pubs)))
            while True:
                m = ahead.pop()
                if m is None:
                    break
                # read ahead while the next message is not yet due: no I/O on the critical path
                ahead.fill_until(pacer.due_s(m.log_time_ns) - READ_AHEAD_MARGIN_S,
                                 pacer.clock)
                late = max(late, pacer.wait(m.log_time_ns))
                if pacer.ticker is not None:
                    # /clock at the message's own log time just before it: a node on sim time
                    # sees each message at its recorded time, not up to one tick earlier
                    pacer.ticker.callback(m.log_time_ns)
                pubs[m.topic].publish(m.data)
                n += 1
            # /clock stopped with the last message (it is ticked from this loop)
            for p in pubs.values():   # reliable subscribers get the tail before we exit
                p.wait_for_all_acked(Duration(seconds=2))
            print(f'played {n} messages of {len(pubs)} topic(s) at rate {args.rate}; '
                  f'largest lateness {late * 1e3:.2f} ms', file=sys.stderr)
        except KeyboardInterrupt:
            pass
        finally:
            if viewer is not None:
                viewer.close()
            node.destroy_node()
            rclpy.try_shutdown()
    return 0


READ_AHEAD_MARGIN_S = 0.002
READ_AHEAD_MAX = 20_000


class ReadAhead:
    """A bounded buffer in front of the bag's message iterator."""

    def __init__(self, iterator):
        self._it = iter(iterator)
        self._buf: collections.deque = collections.deque()
        self._done = False
        self._read(256)

    def _read(self, n: int) -> None:
        for _ in range(n):
            try:
                self._buf.append(next(self._it))
            except StopIteration:
                self._done = True
                return

    def pop(self):
        if not self._buf and not self._done:
            self._read(1)
        return self._buf.popleft() if self._buf else None

    def fill_until(self, deadline_s: float, clock) -> None:
        while not self._done and len(self._buf) < READ_AHEAD_MAX and clock() < deadline_s:
            self._read(16)


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f'must be > 0, got {text}')
    return v


def _non_negative(text: str) -> float:
    v = float(text)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f'must be >= 0, got {text}')
    return v


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-bag', description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest='command', required=True)
    p = sub.add_parser('info', help='summary of a bag, like ros2 bag info')
    p.add_argument('bag')
    p.add_argument('--json', action='store_true', help='machine-readable summary')
    p.set_defaults(func=cmd_info)
    p = sub.add_parser('play', help='republish raw messages with recorded QoS and timing')
    p.add_argument('bag')
    p.add_argument('--rate', type=_positive, default=1.0, help='playback speed factor (> 0)')
    p.add_argument('--topics', nargs='+', help='only these topics (absolute names)')
    p.add_argument('--clock', type=_positive, nargs='?', const=100.0, default=None,
                   metavar='HZ', help='publish /clock from bag time at HZ (default 100)')
    p.add_argument('--delay', type=_non_negative, default=0.0,
                   help='seconds to wait after creating publishers (discovery) [s]')
    p.add_argument('--wait-for-subscribers', type=_non_negative, default=0.0, metavar='S',
                   help='first wait up to S seconds until every topic has a subscriber [s]')
    p.add_argument('--ros-args', nargs=argparse.REMAINDER, default=[], dest='ros_args',
                   help='ROS arguments for the player node (e.g. -r __ns:=/replay)')
    from gr_live_view.core.live_view import add_foxglove_arguments
    add_foxglove_arguments(p, 'the replay')
    p.set_defaults(func=cmd_play)
    p = sub.add_parser('recover', help='rebuild an unfinished (crashed) bag and its metadata')
    p.add_argument('bag')
    p.add_argument('--force', action='store_true', help='rebuild even if metadata.yaml exists')
    p.set_defaults(func=cmd_recover)
    p = sub.add_parser('export', help='one topic as CSV')
    p.add_argument('bag')
    p.add_argument('--topic', required=True)
    p.add_argument('--csv', action='store_true', required=True, help='CSV output (the format)')
    p.add_argument('--out', help='output file (default: stdout)')
    p.set_defaults(func=cmd_export)
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:
        os._exit(1)
    except (BagError, OSError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'gr-bag: error: {msg}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
