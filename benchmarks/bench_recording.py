"""Recording benchmark: the Recorder beside an rclpy raw-subscription baseline that only counts.

Figures (each beside its baseline, measured in the same run):
1. 1 kHz aggregate (mocap/pose 400 Hz, imu/data 400 Hz, state/odom 100 Hz, cmd_vel 100 Hz) for
   60 s (10 s with --quick): messages recorded vs messages the counting baseline received, and
   drops (published − recorded); goal ≥ 95 % of the baseline and zero drops.
2. Saturation: the publisher as fast as it can for 10 s (5 s), twice each, alternating (once):
   the best recorded msg/s vs the best baseline msg/s.
3. Bytes per message on disk (zstd MCAP, whole bag incl. index/summary) vs raw CDR bytes.
4. gr-analyze time per hour of recorded data (a synthetic 100 Hz state/odom bag, 1 h; 6 min
   with --quick, scaled) vs only reading the same bag's messages.

Everything on loopback with a private ROS_DOMAIN_ID; subscribers run in their own processes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / 'tests'))

import benchlib  # noqa: E402

TOPICS = {'/gr/mocap/pose': ('geometry_msgs/msg/PoseStamped', 400),
          '/gr/imu/data': ('sensor_msgs/msg/Imu', 400),
          '/gr/state/odom': ('nav_msgs/msg/Odometry', 100),
          '/gr/cmd_vel': ('geometry_msgs/msg/TwistStamped', 100)}


def _qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def _classes():
    from gr_common.ros.messages import message_class
    return {t: message_class(ty) for t, (ty, _hz) in TOPICS.items()}


def run_baseline(out_file: str) -> None:
    """Child process: raw subscriptions that only count; writes the count at SIGINT."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init()
    node = rclpy.create_node('baseline_counter')
    count = [0]

    def cb(_data, _info):
        count[0] += 1
    for topic, cls in _classes().items():
        node.create_subscription(cls, topic, cb, _qos(), raw=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        Path(out_file).write_text(json.dumps({'received': count[0]}))
        node.destroy_node()
        rclpy.try_shutdown()


def _payloads() -> dict:
    from rclpy.serialization import serialize_message
    out = {}
    for topic, cls in _classes().items():
        m = cls()
        if hasattr(m, 'header'):
            m.header.frame_id = 'membrane'
        out[topic] = serialize_message(m)
    return out


def _publish(node, pubs, payloads, duration_s: float, paced: bool) -> int:
    """Publish for duration_s: at the TOPICS rates (paced) or as fast as possible."""
    n = 0
    t0 = time.monotonic()
    if not paced:
        order = list(pubs)
        while time.monotonic() - t0 < duration_s:
            for topic in order:
                pubs[topic].publish(payloads[topic])
                n += 1
        return n
    # a 1 kHz tick; each topic publishes on ticks that are multiples of 1000/rate
    ticks = {t: round(1000 / hz) for t, (_ty, hz) in TOPICS.items()}
    k = 0
    while True:
        due = t0 + k / 1000.0
        if due - t0 >= duration_s:
            break
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        for topic, every in ticks.items():
            if k % every == 0:
                pubs[topic].publish(payloads[topic])
                n += 1
        k += 1
    return n


def _phase(ctx, role: str, duration_s: float, paced: bool, work: Path, env: dict,
           tag: str = '') -> dict:
    """One measurement: start the subscriber process, publish, stop it, count."""
    import rclpy
    node = rclpy.create_node(f'bench_pub_{role}_{int(paced)}{tag}', context=ctx)
    classes = _classes()
    pubs = {t: node.create_publisher(classes[t], t, _qos()) for t in TOPICS}
    payloads = _payloads()
    count_file = work / f'{role}_{int(paced)}{tag}.json'
    bag_name = f'bag_{int(paced)}{tag}'
    if role == 'baseline':
        cmd = [sys.executable, str(Path(__file__).resolve()), '--role', 'baseline',
               '--out', str(count_file)]
    else:
        cmd = [sys.executable, '-m', 'gr_recording.nodes.recorder', '--ros-args',
               '-p', f'output_dir:={work}', '-p', f'bag_name:={bag_name}',
               '-p', 'topics:=[' + ','.join(TOPICS) + ']', '-p', 'discovery_period_s:=0.2']
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=open(work / f'{role}_{int(paced)}{tag}.err', 'wb'))
    try:
        deadline = time.monotonic() + 60
        while not all(p.get_subscription_count() > 0 for p in pubs.values()):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f'{role} never subscribed (exit {proc.poll()})')
            time.sleep(0.05)
        time.sleep(1.0)
        t0 = time.monotonic()
        published = _publish(node, pubs, payloads, duration_s, paced)
        elapsed = time.monotonic() - t0
        time.sleep(2.0)           # let reliable delivery and the writer drain
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        node.destroy_node()
    if role == 'baseline':
        got = json.loads(count_file.read_text())['received']
        size = None
    else:
        from gr_recording.core.bag.reader import BagReader
        with BagReader(work / bag_name) as r:
            got = r.message_count
        size = sum(p.stat().st_size for p in (work / bag_name).glob('*.mcap'))
    return {'published': published, 'received': got, 'elapsed_s': elapsed,
            'rate_mps': got / elapsed, 'bag_bytes': size}


def bench_rates(duration_s: float, sat_s: float, sat_repeats: int) -> tuple[list, dict]:
    import rclpy
    from rclpy.context import Context
    from ros_harness import DomainLease, ros_env
    lease = DomainLease()
    env = ros_env(lease.domain_id)
    os.environ.update({'ROS_DOMAIN_ID': str(lease.domain_id),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    details = {}
    try:
        with tempfile.TemporaryDirectory(prefix='bench_rec_') as tmp:
            work = Path(tmp)
            for role in ('baseline', 'recorder'):
                details[f'{role}_1khz'] = _phase(ctx, role, duration_s, True, work, env)
            # saturation is noisy on a shared machine: alternate the two, keep each one's best
            for rep in range(sat_repeats):
                for role in ('baseline', 'recorder'):
                    d = _phase(ctx, role, sat_s, False, work, env, tag=str(rep))
                    best = details.get(f'{role}_saturation')
                    details.setdefault(f'{role}_saturation_all_mps', []).append(d['rate_mps'])
                    if best is None or d['rate_mps'] > best['rate_mps']:
                        details[f'{role}_saturation'] = d
    finally:
        rclpy.try_shutdown(context=ctx)
        lease.release()
    b, r = details['baseline_1khz'], details['recorder_1khz']
    bs, rs = details['baseline_saturation'], details['recorder_saturation']
    drops = r['published'] - r['received']
    payload = sum(len(v) * hz for v, (_t, hz) in zip(_payloads().values(), TOPICS.values())) \
        / sum(hz for _t, hz in TOPICS.values())
    per_msg = r['bag_bytes'] / max(1, r['received'])
    figures = [
        benchlib.figure('recorded messages at 1 kHz aggregate', r['received'], 'messages',
                        baseline='rclpy raw subscriptions that only count (same publisher)',
                        baseline_value=b['received'],
                        ratio_meaning='recorded / baseline received',
                        goal='>= 0.95 of baseline', met=r['received'] >= 0.95 * b['received'],
                        duration_s=duration_s, published=r['published']),
        benchlib.figure('drops at 1 kHz aggregate (published - recorded)', drops, 'messages',
                        goal='0', met=drops == 0),
        benchlib.figure('sustained recording rate (saturating publisher)', rs['rate_mps'],
                        'msg/s', baseline='rclpy raw subscriptions that only count',
                        baseline_value=bs['rate_mps'], ratio_meaning='recorder / baseline',
                        goal='>= 0.95 of baseline', met=rs['rate_mps'] >= 0.95 * bs['rate_mps'],
                        publisher_rate_mps=rs['published'] / rs['elapsed_s']),
        benchlib.figure('bytes per message on disk (zstd MCAP, 1 kHz mix)', per_msg, 'B/msg',
                        baseline='raw CDR payload bytes per message (same mix)',
                        baseline_value=payload, ratio_meaning='on disk / raw payload'),
    ]
    return figures, details


def bench_analysis(hours: float) -> tuple[list, dict]:
    import numpy as np
    from rclpy.serialization import serialize_message
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String

    from gr_membrane_model.core.dynamics import simulate_vehicle
    from gr_membrane_model.core.spacetime_file import dump_spacetime, tables_from_parameters
    from gr_membrane_model.core.spacetime_gen import generate_parameters
    from gr_recording.core.analysis import analyze_bags
    from gr_common.core import qos_profiles as qos
    from gr_recording.core.bag.reader import BagReader
    from gr_recording.core.bag.writer import BagWriter
    with tempfile.TemporaryDirectory(prefix='bench_an_') as tmp:
        tmp = Path(tmp)
        params = generate_parameters('schwarzschild_isotropic', {'r_s_m': 0.0031}, 0.05, 0.2,
                                     name='bench_strong_field')
        (tmp / 'spacetimes').mkdir()
        (tmp / 'spacetimes' / 'bench_strong_field.yaml').write_text(dump_spacetime(params))
        os.environ['GR_CONFIG_DIR'] = str(tmp)
        tables = tables_from_parameters(params)
        t_end = hours * 3600.0
        res = simulate_vehicle(tables, 0.15, math.radians(90), t_end_s=t_end, rtol=1e-9,
                               t_eval=np.arange(0.0, t_end, 0.01))
        w = BagWriter(tmp / 'hour')
        w.add_topic('/gr/state/odom', 'nav_msgs/msg/Odometry', [qos.profile()])
        w.add_topic('/gr/spacetime', 'std_msgs/msg/String',
                    [qos.profile(durability='transient_local')])
        t0 = 1_700_000_000 * 10 ** 9
        w.write('/gr/spacetime', serialize_message(String(data=json.dumps(
            {'name': tables.name, 'content_hash': tables.content_hash()}))), t0, t0)
        m = Odometry()
        m.header.frame_id, m.child_frame_id = 'membrane', 'base_link'
        for t, x, y in zip(res.t, res.x_m, res.y_m):
            ns = t0 + int(round(t * 1e9))
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 10 ** 9)
            m.pose.pose.position.x, m.pose.pose.position.y = float(x), float(y)
            w.write('/gr/state/odom', serialize_message(m), ns, ns)
        w.close()
        t = time.perf_counter()
        with BagReader(tmp / 'hour') as r:
            n = sum(1 for _ in r.messages())
        read_s = time.perf_counter() - t
        t = time.perf_counter()
        report = analyze_bags([tmp / 'hour'], tmp / 'out')
        analyze_s = time.perf_counter() - t
    per_hour = analyze_s / hours
    figures = [benchlib.figure('gr-analyze time per hour of recorded data (100 Hz odom)',
                               per_hour, 's/h', baseline='reading the same bag only',
                               baseline_value=read_s / hours,
                               ratio_meaning='analysis / read', messages=n,
                               hours_measured=hours,
                               n_orbits=report['measured']['n_orbits'])]
    return figures, {'messages': n, 'read_s': read_s, 'analyze_s': analyze_s,
                     'comparison': report['comparison']}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='10 s at 1 kHz, 5 s saturation, 6 min')
    ap.add_argument('--role', choices=['baseline'], help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    ap.add_argument('--only', choices=['rates', 'analysis'], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == 'baseline':
        run_baseline(args.out)
        return 0
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    duration, sat, reps, hours = (10.0, 5.0, 1, 0.1) if args.quick else (60.0, 10.0, 2, 1.0)
    figures, details = bench_rates(duration, sat, reps) if args.only != 'analysis' else ([], {})
    f2, d2 = bench_analysis(hours) if args.only != 'rates' else ([], {})
    benchlib.write_result('recording', figures + f2, quick=args.quick, rates=details,
                          analysis=d2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
