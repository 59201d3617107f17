"""Closed-loop control graph: pose→cmd latency, CPU per node, in-process sim real-time factor.

    python benchmarks/bench_control.py [--quick]

1. Latency, pose → state → controller → cmd_vel, three DDS hops, every node its own process:
   this script publishes mocap/pose at 240 Hz (r = 0.3 m) and flips the heading θ between ±90°
   every 100 ms; the latency of one flip is the arrival of the first cmd_vel whose ω has the new
   sign minus the publish time of the first flipped pose (it includes the controller's timer
   phase, 0–10 ms at 100 Hz). Baseline in the same run: the same pose stream through an echo
   pair (two trivial rclpy nodes, separate processes, republishing on arrival: three hops).
2. CPU per node: plant, state and controller as separate processes closing the loop at
   240 Hz mocap / 100 Hz control for a while; user+system CPU from /proc per process, as % of
   one core. Baseline: the echo pair's CPU at the same 240 Hz stream.
3. The in-process sim (gr-bringup's Bringup, lockstep): sim seconds per wall second at the
   default 240 Hz mocap / 100 Hz control and at the demo's 50 Hz / 50 Hz. Baseline: real time.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / 'tests'))

import benchlib  # noqa: E402

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', '78')


def echo_main(topic_in: str, topic_out: str) -> int:
    """A trivial rclpy node: republish every PoseStamped on arrival."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import qos_profile_sensor_data
    rclpy.init()
    node = rclpy.create_node('echo_' + topic_out.replace('/', '_'))
    pub = node.create_publisher(PoseStamped, topic_out, qos_profile_sensor_data)
    node.create_subscription(PoseStamped, topic_in, pub.publish, qos_profile_sensor_data)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _cpu_s(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Procs:
    def __init__(self):
        self.procs = {}

    def start(self, name, cmd):
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        self.procs[name] = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL, start_new_session=True)

    def node(self, name, module, *ros_args):
        self.start(name, [sys.executable, '-m', module, '--ros-args', '-r', '__ns:=/bench',
                          *ros_args])

    def cpu(self):
        return {n: _cpu_s(p.pid) for n, p in self.procs.items() if p.poll() is None}

    def stop(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        self.procs.clear()


class FlipSource:
    """Publishes mocap/pose at 240 Hz with θ flipping; records flip times and replies."""

    def __init__(self, node, out_topic, reply_topic, reply_type):
        from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
        from geometry_msgs.msg import PoseStamped
        self.node = node
        self.PoseStamped = PoseStamped
        self.pub = node.create_publisher(PoseStamped, out_topic, qos_profile_sensor_data)
        qos = (QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
               if reply_type.__name__ == 'TwistStamped' else qos_profile_sensor_data)
        node.create_subscription(reply_type, reply_topic, self._on_reply, qos)
        self.sign = 1.0
        self.flip_t = None
        self.latencies = []
        self.i = 0

    def tick(self):
        self.i += 1
        if self.i % 24 == 0:            # every 100 ms at 240 Hz
            self.sign = -self.sign
            self.flip_t = time.perf_counter()
        m = self.PoseStamped()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.header.frame_id = 'membrane'
        m.pose.position.x = 0.3
        yaw = self.sign * math.pi / 2
        m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        self.pub.publish(m)

    def _on_reply(self, msg):
        if self.flip_t is None:
            return
        if hasattr(msg, 'twist'):
            s = math.copysign(1.0, msg.twist.angular.z) if msg.twist.angular.z else 0.0
        else:
            s = math.copysign(1.0, msg.pose.orientation.z)
        if s == self.sign:
            self.latencies.append(time.perf_counter() - self.flip_t)
            self.flip_t = None


def _spin_source(source, seconds, context_node):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor()
    ex.add_node(context_node)
    period = 1.0 / 240
    t_next = time.perf_counter()
    t_end = t_next + seconds
    while time.perf_counter() < t_end and rclpy.ok():
        now = time.perf_counter()
        if now >= t_next:
            source.tick()
            t_next += period
            if t_next < now:
                t_next = now + period
        ex.spin_once(timeout_sec=max(0.0, min(period, t_next - time.perf_counter())))
    ex.remove_node(context_node)


def latency_phase(seconds: float, st_path: str) -> dict:
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    out = {}
    rclpy.init()
    try:
        # the graph: state and controller processes
        procs = Procs()
        procs.node('state', 'gr_tracking_bridge.nodes.state')
        procs.node('controller', 'gr_robot_control.nodes.controller', '-p',
                   f'spacetime:={st_path}', '-p', 'state_timeout_s:=0.5')
        node = rclpy.create_node('bench_source', namespace='/bench')
        src = FlipSource(node, 'mocap/pose', 'cmd_vel', TwistStamped)
        _spin_source(src, 8.0, node)                 # discovery and warm-up
        src.latencies.clear()
        c0 = procs.cpu()
        _spin_source(src, seconds, node)
        c1 = procs.cpu()
        out['graph'] = list(src.latencies)
        out['graph_cpu'] = {n: 100.0 * (c1[n] - c0[n]) / seconds for n in c1 if n in c0}
        procs.stop()
        node.destroy_node()
        # baseline: echo pair, same stream, three hops
        procs = Procs()
        me = [sys.executable, str(Path(__file__).resolve()), '--echo']
        procs.start('echo_a', me + ['/bench/mocap/pose', '/bench/echo_a'])
        procs.start('echo_b', me + ['/bench/echo_a', '/bench/echo_b'])
        node = rclpy.create_node('bench_source_echo', namespace='/bench')
        src = FlipSource(node, 'mocap/pose', '/bench/echo_b', PoseStamped)
        _spin_source(src, 8.0, node)
        src.latencies.clear()
        c0 = procs.cpu()
        _spin_source(src, seconds, node)
        c1 = procs.cpu()
        out['echo'] = list(src.latencies)
        out['echo_cpu'] = {n: 100.0 * (c1[n] - c0[n]) / seconds for n in c1 if n in c0}
        procs.stop()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return out


def cpu_phase(seconds: float, st_path: str) -> dict:
    procs = Procs()
    procs.node('plant', 'gr_membrane_model.nodes.plant', '-p', 'initial_x_m:=0.3',
               '-p', 'initial_yaw_rad:=1.2', '-p', 'initial_v_mps:=0.2')
    procs.node('state', 'gr_tracking_bridge.nodes.state')
    procs.node('controller', 'gr_robot_control.nodes.controller', '-p', f'spacetime:={st_path}')
    try:
        time.sleep(8.0)
        c0 = procs.cpu()
        time.sleep(seconds)
        c1 = procs.cpu()
    finally:
        procs.stop()
    return {n: 100.0 * (c1[n] - c0[n]) / seconds for n in c1 if n in c0}


def rtf_phase(sim_seconds: float, st_path: str, mocap_hz: float, control_hz: float) -> float:
    from gr_robot_control.cli.bringup import Bringup
    from gr_robot_control.core.graph import GraphOptions
    opts = GraphOptions(spacetime=st_path, real_time_factor=8.0, namespace='bench_rtf',
                        plant={'initial_x_m': 0.3, 'initial_yaw_rad': 1.2,
                               'initial_v_mps': 0.16, 'mocap_rate_hz': mocap_hz,
                               'imu_rate_hz': 0.0},
                        controller={'control_rate_hz': control_hz})
    b = Bringup(opts, parameter_services=False)   # the demo's fast in-process mode
    try:
        nodes = b.start()
        plant = nodes['plant']
        b.spin_until(lambda: nodes['controller'].commands > 0, 30.0)
        t0_sim, t0 = plant.sim.t_s, time.perf_counter()
        b.spin_until(lambda: plant.sim.t_s - t0_sim >= sim_seconds, 300.0)
        return (plant.sim.t_s - t0_sim) / (time.perf_counter() - t0)
    finally:
        b.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--echo', nargs=2, metavar=('IN', 'OUT'), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo:
        return echo_main(*a.echo)
    from closed_loop_support import write_spacetime
    seconds = 10.0 if a.quick else 30.0
    st_path = str(write_spacetime(Path(tempfile.mkdtemp()) / 'bench_st.yaml'))
    lat = latency_phase(seconds, st_path)
    cpu = cpu_phase(seconds, st_path)
    rtf_default = rtf_phase(10.0 if a.quick else 30.0, st_path, 240.0, 100.0)
    rtf_demo = rtf_phase(10.0 if a.quick else 30.0, st_path, 50.0, 50.0)
    p = benchlib.percentile
    g, e = [x * 1e3 for x in lat['graph']], [x * 1e3 for x in lat['echo']]
    echo_cpu = sum(lat['echo_cpu'].values()) / max(1, len(lat['echo_cpu']))
    figures = [
        benchlib.figure('pose→cmd latency p50 (3 processes, 240 Hz, 100 Hz control)',
                        p(g, 50), 'ms', baseline='echo pair (2 trivial rclpy nodes), 3 hops',
                        baseline_value=p(e, 50), samples=len(g)),
        benchlib.figure('pose→cmd latency p99', p(g, 99), 'ms', baseline='echo pair p99',
                        baseline_value=p(e, 99), samples=len(g)),
    ]
    for name in ('plant', 'state', 'controller'):
        figures.append(benchlib.figure(
            f'CPU of the {name} process (closed loop, 240 Hz mocap)', cpu.get(name, float('nan')),
            '% of one core', baseline='one echo node at 240 Hz', baseline_value=echo_cpu))
    figures += [
        benchlib.figure('in-process sim real-time factor (240 Hz mocap, 100 Hz control)',
                        rtf_default, 'sim s / wall s', baseline='real time', baseline_value=1.0,
                        goal='> 1', met=rtf_default > 1.0),
        benchlib.figure('in-process sim real-time factor (demo: 50 Hz mocap, 50 Hz control)',
                        rtf_demo, 'sim s / wall s', baseline='real time', baseline_value=1.0,
                        goal='≥ 2.7 (5 orbits of 59 s in ≤ 2 min)', met=rtf_demo >= 2.7),
    ]
    benchlib.write_result('control', figures, latency_ms={'graph': g, 'echo': e},
                          cpu_percent={'closed_loop': cpu, 'latency_graph': lat['graph_cpu'],
                                       'echo': lat['echo_cpu']},
                          load_average=os.getloadavg())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
