"""NatNet benchmarks: decode throughput vs natnet 0.3.0, packet → PoseStamped latency.

  python benchmarks/bench_natnet.py [--quick]

1. Decode throughput (frames/s) of gr_tracking_bridge's decoder and of natnet 0.3.0's
   DataFrame reader on the same packet set (every version 3.0-4.1, 10 rigid bodies, every other
   section populated), best of 5.
2. Latency from `sendto()` of a NAT_FRAMEOFDATA on 127.0.0.1 to the PoseStamped arriving in a
   subscriber of another process (natnet_bridge node in its own process, real DDS on loopback):
   p50/p99, beside the bare loopback UDP one-way latency measured in the same run.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import threading
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / 'tests'))
import benchlib  # noqa: E402

from gr_tracking_bridge.core.natnet.decoder import decode  # noqa: E402
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator  # noqa: E402
from gr_tracking_bridge.core.natnet.encoder import BodyDef  # noqa: E402
from gr_tracking_bridge.core.natnet.encoder import encode_frame  # noqa: E402
from gr_tracking_bridge.core.natnet.encoder import FrameExtras, rigid_body  # noqa: E402

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1)]


def packet_set(n_per_version: int):
    out = []
    for v in VERSIONS:
        for i in range(n_per_version):
            bodies = [rigid_body(k + 1, (0.01 * i, 0.1 * k, 0.2), (0, 0, 0.6, 0.8), 1e-4)
                      for k in range(10)]
            out.append((v, encode_frame(i, bodies, v, timestamp_s=i / 120.0, transmit_ticks=i,
                                        extras=FrameExtras.populated(i))))
    return out


def bench_decode(quick: bool) -> list[dict]:
    from natnet.data_frame import DataFrame
    from natnet.packet_buffer import PacketBuffer
    from natnet.version import Version

    packets = packet_set(250 if quick else 1000)
    their_versions = {v: Version(*v) for v in VERSIONS}

    def ours():
        for v, pk in packets:
            decode(pk, v)

    def theirs():
        for v, pk in packets:
            buf = PacketBuffer(pk)
            buf.pointer = 4
            DataFrame.read_from_buffer(buf, their_versions[v])
    t_ours, _ = benchlib.best_of(ours, 3 if quick else 5)
    t_theirs, _ = benchlib.best_of(theirs, 3 if quick else 5)
    n = len(packets)
    rate, base = n / t_ours, n / t_theirs
    return [benchlib.figure('decode_throughput', rate, 'frames/s',
                            baseline='natnet 0.3.0 DataFrame.read_from_buffer, same packets',
                            baseline_value=base, ratio=rate / base,
                            ratio_meaning='ours / natnet (higher is faster)',
                            goal='faster than natnet 0.3.0', met=rate > base,
                            packets=n, mean_packet_bytes=sum(len(p) for _v, p in packets) / n)]


def bench_latency(quick: bool) -> tuple[list[dict], dict]:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from ros_harness import DomainLease, ros_env

    n = 300 if quick else 2000
    lease = DomainLease()
    env = ros_env(lease.domain_id)
    emu = NatNetEmulator((4, 1), bodies=[BodyDef('robot', 1)], rate_hz=0)
    emu.start()
    bridge = subprocess.Popen(
        [sys.executable, '-m', 'gr_tracking_bridge.nodes.natnet_bridge', '--ros-args',
         '-p', f'command_port:={emu.command_port}', '-p', 'transport:=unicast',
         '-p', 'up_axis:=z', '-p', 'keepalive_s:=0.2', '-p', 'echo_period_s:=0.0'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    ctx = Context()
    os.environ.update({'ROS_DOMAIN_ID': str(lease.domain_id),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    node = rclpy.create_node('natnet_latency_probe', context=ctx)
    sent: dict[int, int] = {}
    lat: list[float] = []

    def on_pose(msg):
        t = time.perf_counter_ns()
        i = int(round(msg.pose.position.x))
        if i in sent:
            lat.append((t - sent.pop(i)) * 1e-9)
    node.create_subscription(PoseStamped, 'mocap/pose', on_pose, qos_profile_sensor_data)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()
    spin = threading.Thread(target=lambda: [ex.spin_once(0.05) for _ in iter(stop.is_set, True)])
    spin.start()
    try:
        deadline = time.monotonic() + 60.0
        while not emu.clients or node.count_publishers('mocap/pose') == 0:
            if time.monotonic() > deadline or bridge.poll() is not None:
                raise RuntimeError('bridge did not connect: ' + bridge.stderr.read().decode()
                                   if bridge.poll() is not None else 'bridge did not connect')
            time.sleep(0.05)
        # warm-up: until poses flow
        for k in range(200):
            emu.send_packet(emu.frame_packet([rigid_body(1, (-1.0, 0, 0))], 0.0))
            time.sleep(0.01)
        for i in range(1, n + 1):
            pk = emu.frame_packet([rigid_body(1, (float(i), 0.0, 0.0))], i / 200.0)
            sent[i] = time.perf_counter_ns()
            emu.send_packet(pk)
            time.sleep(0.005)
        time.sleep(0.5)
    finally:
        stop.set()
        spin.join(5.0)
        bridge.send_signal(2)
        try:
            bridge.wait(10.0)
        except subprocess.TimeoutExpired:
            bridge.kill()
        emu.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        lease.release()
    base = benchlib.udp_loopback_latency(n, encode_frame(1, [rigid_body(1, (0, 0, 0))], (4, 1)))
    p50, p99 = benchlib.percentile(lat, 50), benchlib.percentile(lat, 99)
    b50, b99 = benchlib.percentile(base, 50), benchlib.percentile(base, 99)
    figs = [
        benchlib.figure('packet_to_posestamped_latency_p50', p50 * 1e3, 'ms',
                        baseline='bare UDP loopback one-way p50, same run',
                        baseline_value=b50 * 1e3, ratio=p50 / b50,
                        ratio_meaning='bridge / bare UDP', goal='< 2 ms', met=p50 < 2e-3),
        benchlib.figure('packet_to_posestamped_latency_p99', p99 * 1e3, 'ms',
                        baseline='bare UDP loopback one-way p99, same run',
                        baseline_value=b99 * 1e3, ratio=p99 / b99,
                        ratio_meaning='bridge / bare UDP', goal='< 10 ms', met=p99 < 10e-3),
        benchlib.figure('packet_to_posestamped_delivered', len(lat) / n, 'fraction',
                        goal='>= 0.99', met=len(lat) / n >= 0.99),
    ]
    return figs, {'frames_sent': n, 'poses_received': len(lat)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true')
    args = ap.parse_args(argv)
    figures = bench_decode(args.quick)
    lat_figs, details = bench_latency(args.quick)
    benchlib.write_result('natnet', figures + lat_figs, quick=args.quick, **details)
    return 0


if __name__ == '__main__':
    sys.exit(main())
