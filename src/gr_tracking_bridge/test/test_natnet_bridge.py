"""natnet_bridge end to end: emulator → UDP on 127.0.0.1 → bridge node → real DDS → test node."""
from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, encode_frame, rigid_body
from gr_tracking_bridge.nodes.natnet_bridge import NatNetBridge
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_harness import ros_env

# Motive Y-up: the vehicle 0.3 m along x, 0.05 m up, 0.2 m towards the viewer (+z in Y-up);
# yawed by 30° about Motive's up axis (y).
YAW = math.radians(30.0)
Q_Y_UP = (0.0, math.sin(YAW / 2), 0.0, math.cos(YAW / 2))
P_Y_UP = (0.3, 0.05, 0.2)


def _bodies(_t):
    return [rigid_body(1, P_Y_UP, Q_Y_UP, 0.0004),
            rigid_body(2, (1.0, 0.0, 0.0), (0, 0, 0, 1), 0.0002, tracking_valid=False),
            rigid_body(3, (0.0, 0.1, -0.5), (0, 0, 0, 1), 0.0003)]


BODIES = [BodyDef('robot', 1), BodyDef('lost one', 2), BodyDef('Wand 3', 3)]


class Sink:
    def __init__(self, graph, topics):
        self.node = graph.create_node('natnet_test_sink')
        self.msgs = {t: [] for t in topics}
        for t in topics:
            self.node.create_subscription(PoseStamped, t, self.msgs[t].append,
                                          qos_profile_sensor_data)
        self.diag = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, 10)


def _bridge(graph, port, **overrides):
    params = {'server_address': '127.0.0.1', 'local_interface': '127.0.0.1',
              'transport': 'unicast', 'command_port': port, 'up_axis': 'y',
              'vehicle_body': 'robot', 'keepalive_s': 0.2, 'diagnostics_period_s': 0.2,
              'staleness_timeout_s': 0.3}
    params.update(overrides)
    node = NatNetBridge(context=graph.context,
                        parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    graph.add_node(node)
    return node


@pytest.mark.parametrize('version', [(3, 1), (4, 1)])
def test_vehicle_pose_arrives_in_membrane_frame_converted_to_z_up(ros_graph, version):
    sink = Sink(ros_graph, ['mocap/pose', 'mocap/Wand_3/pose', 'mocap/lost_one/pose'])
    with NatNetEmulator(version, bodies=BODIES, trajectory=_bodies, rate_hz=100) as emu:
        bridge = _bridge(ros_graph, emu.command_port)
        ros_graph.wait_for(lambda: len(sink.msgs['mocap/pose']) >= 5
                           and len(sink.msgs['mocap/Wand_3/pose']) >= 5, 15.0, 'poses')
        msg = sink.msgs['mocap/pose'][-1]
        assert msg.header.frame_id == 'membrane'
        p, o = msg.pose.position, msg.pose.orientation
        # Y-up (x, y, z) → Z-up (x, −z, y)
        assert (p.x, p.y, p.z) == pytest.approx((0.3, -0.2, 0.05), abs=1e-6)
        # a yaw about Motive's up axis (y) is a yaw about ROS z
        assert (o.x, o.y, o.z, o.w) == pytest.approx(
            (0.0, 0.0, math.sin(YAW / 2), math.cos(YAW / 2)), abs=1e-6)
        stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert abs(stamp_s - bridge.get_clock().now().nanoseconds * 1e-9) < 5.0
        time.sleep(0.3)
        assert sink.msgs['mocap/lost_one/pose'] == []
        assert bridge.lost.get('lost one', 0) >= 5
        assert bridge.client.decoder.malformed == 0
        ros_graph.wait_for(lambda: any(
            'lost one' in kv.value for d in sink.diag for s in d.status for kv in s.values
            if kv.key == 'stale_bodies'), 10.0, 'staleness in diagnostics')


def test_packets_from_another_source_address_are_ignored(ros_graph):
    sink = Sink(ros_graph, ['mocap/pose'])
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_bodies, rate_hz=50) as emu:
        bridge = _bridge(ros_graph, emu.command_port)
        ros_graph.wait_for(lambda: len(sink.msgs['mocap/pose']) >= 3, 15.0, 'first poses')
        client_addr = bridge.client.command_socket_address
        impostor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        impostor.bind(('127.0.0.2', 0))           # still loopback, but not the server
        fake = encode_frame(10**6, [rigid_body(1, (9.0, 9.0, 9.0))], (4, 1))
        try:
            for _ in range(20):
                impostor.sendto(fake, client_addr)
                time.sleep(0.01)
        finally:
            impostor.close()
        ros_graph.wait_for(lambda: bridge.client.stats.rejected_source >= 20, 10.0, 'rejections')
        time.sleep(0.2)
        assert all(abs(m.pose.position.x - 0.3) < 1e-6 for m in sink.msgs['mocap/pose'])


def test_calibration_body_defines_the_membrane_origin_and_yaw(ros_graph):
    sink = Sink(ros_graph, ['mocap/pose'])
    yaw = math.radians(90.0)

    def bodies(_t):   # Z-up stream; the calibration body at (1, 2, 0.5), yawed 90°
        return [rigid_body(1, (1.0, 2.5, 0.6)),
                rigid_body(9, (1.0, 2.0, 0.5), (0, 0, math.sin(yaw / 2), math.cos(yaw / 2)))]
    with NatNetEmulator((4, 0), bodies=[BodyDef('robot', 1), BodyDef('centre', 9)],
                        trajectory=bodies, rate_hz=100) as emu:
        _bridge(ros_graph, emu.command_port, up_axis='z', calibration_body='centre',
                calibration_samples=5)
        ros_graph.wait_for(lambda: len(sink.msgs['mocap/pose']) >= 3, 15.0, 'calibrated poses')
        p = sink.msgs['mocap/pose'][-1].pose
        # 0.5 m along world +y is membrane +x when the membrane x points along world +y
        want = pytest.approx((0.5, 0.0, 0.1), abs=1e-6)
        assert (p.position.x, p.position.y, p.position.z) == want
        o = p.orientation
        assert (o.z, o.w) == pytest.approx((-math.sin(yaw / 2), math.cos(yaw / 2)), abs=1e-6)


def test_runtime_parameter_changes_are_validated(ros_graph):
    with NatNetEmulator((4, 1), bodies=BODIES, trajectory=_bodies, rate_hz=10) as emu:
        bridge = _bridge(ros_graph, emu.command_port)
        res = bridge.set_parameters([Parameter('membrane_yaw_rad', value=0.5)])
        assert res[0].successful and bridge.config.membrane_yaw_rad == 0.5
        res = bridge.set_parameters([Parameter('up_axis', value='x')])
        assert not res[0].successful and 'up_axis' in res[0].reason
        res = bridge.set_parameters([Parameter('command_port', value=1)])
        assert not res[0].successful and 'start-up' in res[0].reason


def test_bad_configuration_exits_with_one_fatal_line(ros_domain_id):
    # Not node_process: that fixture (rightly) fails a test whose node exits non-zero.
    proc = subprocess.run([sys.executable, '-m', 'gr_tracking_bridge.nodes.natnet_bridge',
                           '--ros-args', '-p', 'stamp_source:=gps'], env=ros_env(ros_domain_id),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    err = proc.stderr + proc.stdout
    assert 'stamp_source must be one of' in err
    assert 'Traceback' not in err
