"""The e-stop obeys every publisher, ~/reset works from another process, mismatches are loud.

Real processes over DDS on loopback: the controller console script (as `ros2 run` / launch runs
it), operator tools in their own processes (`nodes.estop_pub`: the three QoS choices of
`ros2 topic pub`; `nodes.trigger_call`: `ros2 service call`; `nodes.qos_peer`: a driver or tool
with a chosen QoS). The test process feeds state/odom and listens to cmd_vel and /diagnostics.
Stop latency = the stamp of the first zero cmd_vel (the controller's own decision time) minus
the publisher's CLOCK_REALTIME just before its publish: a loaded test process receiving late does
not count against the controller.
"""
from __future__ import annotations

import os
from pathlib import Path
import statistics

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from process_support import Proc, python_module, script
import pytest
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from std_srvs.srv import Trigger

TESTS_DIR = Path(__file__).resolve().parent
CONTROL_RATE_HZ = 100.0
STOP_BOUND_S = 1.0 / CONTROL_RATE_HZ + 0.020      # one control period + 20 ms (issue 10)
KINDS = ('reliable', 'best_effort', 'latched')
LATENCIES: dict[str, list[float]] = {}


def _tool_env() -> dict:
    return {'PYTHONPATH': os.pathsep.join([str(TESTS_DIR), os.environ.get('PYTHONPATH', '')])}


class Probe:
    """state/odom feeder (50 Hz, moving at 0.1 m/s on r = 0.3 m) and cmd_vel/diagnostics log."""

    def __init__(self, ros_graph):
        self.node = ros_graph.create_node('estop_probe', namespace='/gr')
        self.cmds: list[tuple[int, float, float]] = []
        self.diags: list[DiagnosticStatus] = []
        self.pub = self.node.create_publisher(Odometry, 'state/odom', qos_profile_sensor_data)
        self.node.create_subscription(
            TwistStamped, 'cmd_vel', self._on_cmd,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.diags.extend(m.status), 100)
        self.node.create_timer(0.02, self._feed)
        self.reset = self.node.create_client(Trigger, '/gr/controller/reset')

    def _feed(self) -> None:
        m = Odometry()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.header.frame_id = 'membrane'
        m.pose.pose.position.x = 0.3
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = 0.7071068, 0.7071068
        m.twist.twist.linear.x = 0.1
        self.pub.publish(m)

    def _on_cmd(self, m: TwistStamped) -> None:
        self.cmds.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                          m.twist.linear.x, m.twist.angular.z))

    def driving(self) -> bool:
        return len(self.cmds) > 5 and all(c[1] > 0.01 for c in self.cmds[-3:])

    def first_zero_after(self, t_ns: int):
        for c in list(self.cmds):
            if c[0] >= t_ns and c[1] == 0.0 and c[2] == 0.0:
                return c
        return None

    def status(self, name: str) -> DiagnosticStatus | None:
        found = [s for s in list(self.diags) if s.name == name]
        return found[-1] if found else None


def _controller(ros_domain_id, tmp_path, name='controller', extra=()):
    return Proc(script('gr_robot_control', 'controller') + [
        '--ros-args', '-r', '__ns:=/gr', '-p', 'spacetime:=flat',
        '-p', f'control_rate_hz:={CONTROL_RATE_HZ}', *extra],
        ros_domain_id, tmp_path / 'logs', name)


def _sent_ns(pub: Proc, n: int) -> int:
    wait_for(lambda: pub.stdout().count('sent true') >= n, 10.0, what=f'publish {n}')
    return int([ln for ln in pub.stdout().splitlines() if ln.startswith('sent true')][n - 1]
               .split()[2])


def _no_qos_noise(proc: Proc) -> None:
    err = proc.stderr()
    assert 'incompatible QoS' not in err, err[-2000:]
    assert 'QoS mismatch' not in err, err[-2000:]
    assert 'Traceback' not in err, err[-2000:]


@pytest.mark.slow
def test_estop_from_every_publisher_kind_stops_within_a_period_and_a_late_joiner_starts_stopped(
        ros_graph, ros_domain_id, tmp_path):
    probe = Probe(ros_graph)
    # (no e-stop settle hold: nothing is latched yet; the late joiner below keeps the default)
    ctrl = _controller(ros_domain_id, tmp_path, extra=['-p', 'estop_settle_s:=0.0'])
    procs = [ctrl]
    try:
        ros_graph.wait_for(probe.driving, 60.0, 'the controller driving')
        latched_pub = None
        for kind in KINDS:
            pub = Proc(python_module('nodes.estop_pub') + [kind, '/gr/estop'], ros_domain_id,
                       tmp_path / 'logs', f'estop_{kind}', env=_tool_env(), stdin_pipe=True)
            procs.append(pub)
            wait_for(lambda: 'ready' in pub.stdout(), 30.0, what=f'{kind} publisher matched')
            lat = LATENCIES.setdefault(kind, [])
            for trial in range(3):
                ros_graph.wait_for(probe.driving, 10.0, f'{kind}: driving before trial {trial}')
                pub.write_line('true')
                sent = _sent_ns(pub, trial + 1)
                ros_graph.wait_for(lambda: probe.first_zero_after(sent) is not None, 5.0,
                                   f'{kind}: a zero cmd_vel after the e-stop')
                first = probe.first_zero_after(sent)
                lat.append((first[0] - sent) * 1e-9)
                # latched: every later command is zero, and a false does not release it
                pub.write_line('false')
                n = len(probe.cmds)
                ros_graph.wait_for(lambda: len(probe.cmds) > n + 20, 5.0, 'commands while stopped')
                assert all(c[1] == 0.0 and c[2] == 0.0 for c in probe.cmds if c[0] >= first[0])
                # ~/reset: from another process (ros2 service call) once, then in-process
                if kind == 'reliable' and trial == 0:
                    call = Proc(python_module('nodes.trigger_call') + ['/gr/controller/reset'],
                                ros_domain_id, tmp_path / 'logs', 'reset_call', env=_tool_env())
                    assert call.wait_exit(30.0) == 0, call.describe()
                    assert 'success=True message=cleared: e-stop engaged' in call.stdout()
                    call.stop()
                else:
                    fut = probe.reset.call_async(Trigger.Request())
                    ros_graph.wait_for(fut.done, 10.0, '~/reset answered')
                    assert fut.result().message == 'cleared: e-stop engaged'
            if kind == 'latched':
                latched_pub = pub
                pub.write_line('true')           # leave a latched true standing
                _sent_ns(pub, 4)
            else:
                assert pub.stop() == 0, pub.describe()
        _no_qos_noise(ctrl)
        print('stop latency per publisher kind [s]:',
              {k: [round(v, 4) for v in vs] for k, vs in LATENCIES.items()})
        for kind, lat in LATENCIES.items():
            assert max(lat) < 0.5, (kind, lat)                    # it stopped, every time
            assert statistics.median(lat) <= STOP_BOUND_S, (kind, lat)
        # a controller that joins after the latched true comes up stopped
        assert ctrl.stop() == 0, ctrl.describe()
        probe.cmds.clear()
        late = _controller(ros_domain_id, tmp_path, 'controller_late')
        procs.append(late)
        ros_graph.wait_for(lambda: len(probe.cmds) > 30, 60.0, 'the late controller commanding')
        assert all(c[1] == 0.0 and c[2] == 0.0 for c in probe.cmds), probe.cmds[:5]
        ros_graph.wait_for(lambda: (probe.status('controller') is not None and
                                    'e-stop' in probe.status('controller').message), 10.0,
                           'diagnostics: latched by the e-stop')
        assert probe.status('controller').level == DiagnosticStatus.ERROR
        assert latched_pub.stop() == 0
        assert late.stop() == 0, late.describe()
        _no_qos_noise(late)
    finally:
        for p in procs:
            p.stop()


@pytest.mark.slow
def test_qos_mismatches_are_errors_naming_topic_policy_and_fix_until_resolved(
        ros_graph, ros_domain_id, tmp_path):
    probe = Probe(ros_graph)
    ctrl = _controller(ros_domain_id, tmp_path, extra=['-p', 'use_qos_deadline:=true'])
    # a driver publishing state/odom with default QoS (no deadline) to a controller that opted
    # into one, and a tool subscribing cmd_vel latched: both are real mismatches
    peer_pub = Proc(python_module('nodes.qos_peer') + [
        'pub', 'nav_msgs/Odometry', '/gr/other/odom', 'reliable', 'volatile'],
        ros_domain_id, tmp_path / 'logs', 'peer_pub', env=_tool_env())
    peer_sub = Proc(python_module('nodes.qos_peer') + [
        'sub', 'geometry_msgs/TwistStamped', '/gr/cmd_vel', 'reliable', 'transient_local'],
        ros_domain_id, tmp_path / 'logs', 'peer_sub', env=_tool_env())
    procs = [ctrl, peer_pub, peer_sub]
    try:
        # the probe's own state/odom publisher offers no deadline: the controller says so
        wait_for(lambda: 'QoS mismatch on /gr/state/odom' in ctrl.stderr(), 60.0,
                 what='the deadline mismatch reported')
        wait_for(lambda: 'QoS mismatch on /gr/cmd_vel' in ctrl.stderr(), 30.0,
                 what='the durability mismatch reported')
        lines = ctrl.stderr().splitlines()
        dl = [ln for ln in lines if 'QoS mismatch on /gr/state/odom' in ln][0]
        assert dl.startswith('[ERROR]') and 'DEADLINE' in dl and 'use_qos_deadline:=false' in dl
        assert '/estop_probe' in dl and 'deadline 0.2 s' in dl
        du = [ln for ln in lines if 'QoS mismatch on /gr/cmd_vel' in ln][0]
        assert du.startswith('[ERROR]') and 'DURABILITY' in du and '/qos_peer_sub' in du
        assert 'Fix: publish transient_local' in du
        ros_graph.wait_for(lambda: (probe.status('gr/controller qos') is not None and
                                    probe.status('gr/controller qos').level ==
                                    DiagnosticStatus.ERROR and 'cmd_vel' in
                                    probe.status('gr/controller qos').message), 10.0,
                           'diagnostics carrying the mismatch')
        # the matched peer publisher (another topic) is no fault; the mismatch stays reported
        assert peer_pub.stop() == 0 and peer_sub.stop() == 0
        probe.diags.clear()
        ros_graph.wait_for(lambda: (probe.status('gr/controller qos') is not None and
                                    'cmd_vel' not in probe.status('gr/controller qos').message),
                           10.0, 'the cmd_vel mismatch resolved')
        st = probe.status('gr/controller qos')
        assert st.level == DiagnosticStatus.ERROR and 'state/odom' in st.message   # still there
        wait_for(lambda: 'QoS mismatch on /gr/cmd_vel with /qos_peer_sub resolved' in
                 ctrl.stderr(), 5.0, what='the resolution logged')
        assert ctrl.stop() == 0 and 'Traceback' not in ctrl.stderr()
    finally:
        for p in procs:
            p.stop()
