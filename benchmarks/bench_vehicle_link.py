"""Vehicle link benchmarks: command → vehicle latency, IMU → imu/data latency, host CPU.

  python benchmarks/bench_vehicle_link.py [--quick]

The emulated vehicle (gr-vehicle-emulator, its own process) and the vehicle_link node (its own
process) on loopback UDP; this process publishes cmd_vel at 100 Hz (stamped now()) and listens
to imu/data (200 Hz from the vehicle, batches of 4).
1. cmd_vel stamp → the SETPOINT carrying it read from the vehicle's socket (emulator's log),
   p50/p99, beside bare UDP loopback one-way latency (same run).
2. IMU capture (the stamp, REP 145) → imu/data received here, p50/p99, beside a stamped Imu
   published and received through DDS in this process (same run).
3. CPU of the vehicle_link process over the window, beside a bare rclpy process that receives
   the same 100 Hz cmd_vel and publishes 200 Hz Imu (the ROS work alone, same run).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import benchlib  # noqa: E402

BARE_NODE = r"""
import rclpy, sys
from geometry_msgs.msg import TwistStamped
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
rclpy.init()
n = rclpy.create_node('bare_baseline', namespace='/bench_bare')
n.create_subscription(TwistStamped, '/gr/cmd_vel', lambda m: None,
                      QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
pub = n.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
def tick():
    m = Imu(); m.header.stamp = n.get_clock().now().to_msg(); pub.publish(m)
n.create_timer(0.005, tick)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true')
    args = ap.parse_args(argv)
    duration = 6.0 if args.quick else 15.0
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    tmp = Path(tempfile.mkdtemp(prefix='bench_vl_'))
    sp_log = tmp / 'setpoints.csv'
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    emu = subprocess.Popen([sys.executable, '-m', 'gr_robot_control.cli.vehicle_emulator',
                            '--port', '0', '--setpoint-log', str(sp_log)],
                           stdout=subprocess.PIPE, text=True, env=env)
    ready = json.loads(emu.stdout.readline())
    link = subprocess.Popen([sys.executable, '-m', 'gr_robot_control.nodes.vehicle_link',
                             '--ros-args', '-r', '__ns:=/gr', '-p',
                             f'vehicle_port:={ready["udp"][1]}', '-p', 'local_port:=0'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    bare = subprocess.Popen([sys.executable, '-c', BARE_NODE], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node('bench_vehicle_link')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    imu_lat, dds_lat = [], []

    def on_imu(m):
        imu_lat.append((time.time_ns() - (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec))
                       * 1e-9)

    def on_dds(m):
        dds_lat.append((time.time_ns() - (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec))
                       * 1e-9)
    node.create_subscription(Imu, '/gr/imu/data', on_imu, qos_profile_sensor_data)
    node.create_subscription(Imu, '/bench/dds_imu', on_dds, qos_profile_sensor_data)
    pub_dds = node.create_publisher(Imu, '/bench/dds_imu', qos_profile_sensor_data)
    pub = node.create_publisher(TwistStamped, '/gr/cmd_vel',
                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    k = [0]

    def tick():
        m = TwistStamped()
        m.header.stamp = node.get_clock().now().to_msg()
        k[0] += 1
        m.twist.linear.x = 0.05 + 0.001 * (k[0] % 50)
        pub.publish(m)
        if k[0] % 2 == 0:
            d = Imu()
            d.header.stamp = node.get_clock().now().to_msg()
            pub_dds.publish(d)
    node.create_timer(0.01, tick)
    t_start = time.monotonic()
    while time.monotonic() - t_start < 5.0 and not imu_lat:   # discovery + handshake
        ex.spin_once(timeout_sec=0.05)
    imu_lat.clear()
    dds_lat.clear()
    cpu_s = benchlib.process_cpu_s
    c_link0, c_bare0, t0 = cpu_s(link.pid), cpu_s(bare.pid), time.monotonic()
    t_cmd0 = time.time_ns()
    k0 = k[0]
    while time.monotonic() - t0 < duration:
        ex.spin_once(timeout_sec=0.05)
    wall = time.monotonic() - t0
    cpu_link = (cpu_s(link.pid) - c_link0) / wall
    cpu_bare = (cpu_s(bare.pid) - c_bare0) / wall
    t_cmd1 = time.time_ns()
    n_cmd = k[0] - k0                   # published in the window (the timer slips when loaded)
    node.destroy_node()
    rclpy.try_shutdown()
    for p in (link, bare):
        p.send_signal(2)
    for p in (link, bare):
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
    emu.send_signal(2)
    emu.wait(10)
    seen, cmd_lat = set(), []
    with open(sp_log) as f:
        for r in csv.DictReader(f):
            stamp, rx = int(r['cmd_stamp_ns']), int(r['rx_ns'])
            if stamp and t_cmd0 <= stamp <= t_cmd1 and stamp not in seen:
                seen.add(stamp)     # the first SETPOINT carrying this command (not a resend)
                cmd_lat.append((rx - stamp) * 1e-9)
    base = benchlib.udp_loopback_latency(300 if args.quick else 1000, b'\0' * 31, 0.01)
    p = benchlib.percentile
    ms = 1e3
    figs = [
        benchlib.figure('cmd_vel_to_vehicle_setpoint_p50', p(cmd_lat, 50) * ms, 'ms',
                        baseline='bare UDP loopback one-way p50, same run',
                        baseline_value=p(base, 50) * ms, ratio_meaning='link / bare UDP',
                        goal='< 3 ms', met=p(cmd_lat, 50) < 3e-3),
        benchlib.figure('cmd_vel_to_vehicle_setpoint_p99', p(cmd_lat, 99) * ms, 'ms',
                        baseline='bare UDP loopback one-way p99, same run',
                        baseline_value=p(base, 99) * ms, ratio_meaning='link / bare UDP',
                        goal='< 15 ms', met=p(cmd_lat, 99) < 15e-3),
        # cmd_vel is reliable depth 1 (STYLE.md): a starved executor keeps only the newest
        benchlib.figure('cmd_vel_commands_reaching_the_vehicle', len(cmd_lat) / n_cmd,
                        'fraction', goal='>= 0.95', met=len(cmd_lat) / n_cmd >= 0.95,
                        published=n_cmd),
        benchlib.figure('imu_capture_to_imu_data_p50', p(imu_lat, 50) * ms, 'ms',
                        baseline='stamped Imu through DDS in this process p50, same run',
                        baseline_value=p(dds_lat, 50) * ms, ratio_meaning='link / DDS alone',
                        goal='< 15 ms (batches of 4 at 200 Hz: 7.5 ms mean wait)',
                        met=p(imu_lat, 50) < 15e-3),
        benchlib.figure('imu_capture_to_imu_data_p99', p(imu_lat, 99) * ms, 'ms',
                        baseline='stamped Imu through DDS in this process p99, same run',
                        baseline_value=p(dds_lat, 99) * ms, ratio_meaning='link / DDS alone',
                        goal='< 40 ms', met=p(imu_lat, 99) < 40e-3),
        benchlib.figure('imu_data_rate', len(imu_lat) / wall, 'Hz', goal='>= 190 (200 sent)',
                        met=len(imu_lat) / wall >= 190),
        benchlib.figure('vehicle_link_cpu_at_200hz_imu_100hz_cmd', cpu_link * 100, '% of a core',
                        baseline='bare rclpy node: same 100 Hz cmd_vel in, 200 Hz Imu out',
                        baseline_value=cpu_bare * 100, ratio_meaning='vehicle_link / bare',
                        goal='< 30 %', met=cpu_link < 0.30),
    ]
    benchlib.write_result('vehicle_link', figs, quick=args.quick, load_average=os.getloadavg(),
                          duration_s=wall, commands_matched=len(cmd_lat),
                          imu_messages=len(imu_lat), dds_baseline_messages=len(dds_lat))
    return 0


if __name__ == '__main__':
    sys.exit(main())
