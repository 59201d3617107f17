"""E-stop latency per publisher kind and shutdown time per signal pattern (issue 10).

    python benchmarks/bench_safety.py [--quick]   → benchmarks/results/safety.json

E-stop latency: a separate `nodes.estop_pub` process (reliable volatile, best effort volatile,
reliable latched) publishes `true`; latency = the stamp of the controller's first zero cmd_vel
minus the publisher's CLOCK_REALTIME just before its publish (100 Hz controller process, state
fed by this process). Baseline, same run: an echo process (a trivial rclpy node republishing
each Bool as a TwistStamped stamped now()) behind the same reliable publisher — the transport
floor. Goal: median ≤ one control period + 20 ms.

Shutdown time: the controller and the recorder console scripts, signalled in their own process
group (SIGINT; SIGINT twice 30 ms apart; SIGTERM), first signal → exit, polled every 2 ms.
Baseline, same run: a trivial rclpy talker (rclpy.spin, rclpy's own handler) on one SIGINT.
Goal: ≤ 2 s.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import statistics
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / 'tests'))

import benchlib  # noqa: E402
from process_support import Proc, python_module, script  # noqa: E402
from ros_harness import DomainLease, InProcessGraph, wait_for  # noqa: E402

CONTROL_RATE_HZ = 100.0
TOOLS_ENV = {'PYTHONPATH': os.pathsep.join([str(ROOT / 'tests'),
                                            os.environ.get('PYTHONPATH', '')])}


def echo_main() -> int:
    """The baseline relay: estop Bool → cmd_vel TwistStamped stamped now()."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool
    rclpy.init()
    node = rclpy.create_node('echo', namespace='/gr')
    pub = node.create_publisher(TwistStamped, 'cmd_vel',
                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))

    def on(_msg):
        m = TwistStamped()
        m.header.stamp = node.get_clock().now().to_msg()
        pub.publish(m)
    node.create_subscription(Bool, 'estop', on, qos_profile_sensor_data)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    return 0


class Probe:
    def __init__(self, graph):
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import Trigger
        self.Trigger = Trigger
        self.Odometry = Odometry
        self.node = graph.create_node('bench_probe', namespace='/gr')
        self.cmds: list[tuple[int, float]] = []
        self.pub = self.node.create_publisher(Odometry, 'state/odom', qos_profile_sensor_data)
        self.node.create_subscription(
            TwistStamped, 'cmd_vel',
            lambda m: self.cmds.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                        m.twist.linear.x)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_timer(0.02, self._feed)
        self.reset = self.node.create_client(Trigger, '/gr/controller/reset')

    def _feed(self):
        m = self.Odometry()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.pose.pose.position.x = 0.3
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = 0.7071068, 0.7071068
        m.twist.twist.linear.x = 0.1
        self.pub.publish(m)

    def first_zero_after(self, t_ns: int):
        return next((c for c in list(self.cmds) if c[0] >= t_ns and c[1] == 0.0), None)


def _sent(pub: Proc, n: int) -> int:
    wait_for(lambda: pub.stdout().count('sent true') >= n, 10.0, what='publish')
    return int([ln for ln in pub.stdout().splitlines() if ln.startswith('sent true')][n - 1]
               .split()[2])


def estop_latencies(domain: int, logs: Path, trials: int) -> tuple[dict, list]:
    graph = InProcessGraph(domain)
    probe = Probe(graph)
    procs = []
    out: dict[str, list[float]] = {}
    try:
        ctrl = Proc(script('gr_robot_control', 'controller') + [
            '--ros-args', '-r', '__ns:=/gr', '-p', 'spacetime:=flat',
            '-p', f'control_rate_hz:={CONTROL_RATE_HZ}'], domain, logs, 'controller')
        procs.append(ctrl)
        wait_for(lambda: len(probe.cmds) > 5 and probe.cmds[-1][1] > 0.01, 60.0,
                 what='controller driving')
        for kind in ('reliable', 'best_effort', 'latched'):
            pub = Proc(python_module('nodes.estop_pub') + [kind, '/gr/estop'], domain, logs,
                       f'pub_{kind}', env=TOOLS_ENV, stdin_pipe=True)
            procs.append(pub)
            wait_for(lambda: 'ready' in pub.stdout(), 30.0, what='publisher matched')
            for i in range(trials):
                wait_for(lambda: probe.cmds[-1][1] > 0.01, 10.0, what='driving')
                pub.write_line('true')
                t = _sent(pub, i + 1)
                wait_for(lambda: probe.first_zero_after(t) is not None, 5.0, what='zero')
                out.setdefault(kind, []).append((probe.first_zero_after(t)[0] - t) * 1e-9)
                fut = probe.reset.call_async(probe.Trigger.Request())
                wait_for(fut.done, 10.0, what='reset')
            pub.stop()
        ctrl.stop()
        # baseline: the same reliable publisher into a trivial relay
        probe.cmds.clear()
        echo = Proc([sys.executable, str(Path(__file__).resolve()), '--echo'], domain, logs,
                    'echo')
        procs.append(echo)
        pub = Proc(python_module('nodes.estop_pub') + ['reliable', '/gr/estop'], domain, logs,
                   'pub_echo', env=TOOLS_ENV, stdin_pipe=True)
        procs.append(pub)
        wait_for(lambda: 'ready' in pub.stdout(), 30.0, what='echo matched')
        wait_for(lambda: probe.node.count_publishers('/gr/cmd_vel') >= 1, 30.0,
                 what='echo publishing to the probe')
        time.sleep(0.5)
        base = []
        for i in range(trials):
            pub.write_line('true')
            t = _sent(pub, i + 1)
            wait_for(lambda: probe.first_zero_after(t) is not None, 5.0, what='echo')
            base.append((probe.first_zero_after(t)[0] - t) * 1e-9)
            time.sleep(0.2)
        return out, base
    finally:
        for p in procs:
            p.stop()
        graph.shutdown()


def shutdown_time(cmd: list[str], domain: int, logs: Path, name: str, pattern: str,
                  ready: str) -> float:
    p = Proc(cmd, domain, logs, name)
    try:
        wait_for(lambda: ready in p.stderr() + p.stdout(), 60.0, what=f'{name} ready')
        time.sleep(0.5)
        t0 = time.monotonic()
        p.signal(signal.SIGTERM if pattern == 'sigterm' else signal.SIGINT)
        if pattern == 'sigint_twice':
            time.sleep(0.03)
            p.signal(signal.SIGINT)
        code = p.wait_exit(10.0, poll_s=0.002)
        assert code in (0, -signal.SIGINT), (name, pattern, code, p.stderr()[-2000:])
        return p.exited_s - t0
    finally:
        p.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo:
        return echo_main()
    trials = 2 if a.quick else 5
    lease = DomainLease()
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    logs = Path(tempfile.mkdtemp(prefix='bench_safety_'))
    load0 = os.getloadavg()
    lat, base = estop_latencies(lease.domain_id, logs, trials)
    bound = 1.0 / CONTROL_RATE_HZ + 0.020
    figures = []
    for kind, values in lat.items():
        med = statistics.median(values)
        figures.append(benchlib.figure(
            f'e-stop latency, {kind.replace("_", " ")} publisher (separate process) → first '
            'zero cmd_vel, median', med * 1e3, 'ms', baseline='echo relay (transport floor)',
            baseline_value=statistics.median(base) * 1e3,
            goal=f'<= one control period + 20 ms = {bound * 1e3:.0f} ms', met=med <= bound,
            samples_ms=[round(v * 1e3, 2) for v in values]))
    rec_dir = logs / 'rec'
    commands = {
        'controller': (script('gr_robot_control', 'controller') + [
            '--ros-args', '-r', '__ns:=/b', '-p', 'spacetime:=flat'], 'controller: spacetime'),
        'recorder': (script('gr_recording', 'recorder') + [
            '--ros-args', '-r', '__ns:=/b', '-p', f'output_dir:={rec_dir}'], 'recording to'),
    }
    talker = ([sys.executable, '-m', 'nodes.twist_talker'], '')
    base_t = []
    for i in range(trials):
        p = Proc(talker[0], lease.domain_id, logs, f'talker{i}', env=TOOLS_ENV)
        try:
            time.sleep(3.0)
            t0 = time.monotonic()
            p.signal(signal.SIGINT)
            p.wait_exit(10.0, poll_s=0.002)
            base_t.append(p.exited_s - t0)
        finally:
            p.stop()
    base_med = statistics.median(base_t)
    for name, (cmd, ready) in commands.items():
        for pattern in ('sigint', 'sigint_twice', 'sigterm'):
            values = [shutdown_time(cmd, lease.domain_id, logs, f'{name}_{pattern}_{i}',
                                    pattern, ready) for i in range(trials)]
            med = statistics.median(values)
            figures.append(benchlib.figure(
                f'shutdown time, {name} console script, {pattern}, first signal → exit, median',
                med, 's', baseline='trivial rclpy talker, one SIGINT (rclpy handler)',
                baseline_value=base_med, goal='<= 2 s', met=med <= 2.0,
                samples_s=[round(v, 3) for v in values]))
    benchlib.write_result('safety', figures, trials=trials,
                          load_average_start=load0, load_average_end=os.getloadavg())
    lease.release()
    return 0


if __name__ == '__main__':
    sys.exit(main())
