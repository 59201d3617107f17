"""The closed-loop state node consumes natnet_bridge's mocap/pose unchanged."""
from __future__ import annotations

import math

from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, rigid_body
from gr_tracking_bridge.nodes.natnet_bridge import NatNetBridge
from gr_tracking_bridge.nodes.state import StateNode
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

R_M, OMEGA_RADPS = 0.5, 1.0


def _circle_y_up(t):
    """Counter-clockwise seen from above (ROS z), as Motive streams it with Up Axis = Y."""
    a = OMEGA_RADPS * t
    x, y = R_M * math.cos(a), R_M * math.sin(a)      # ROS Z-up
    heading = a + math.pi / 2
    q = (0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2))
    # Z-up → Y-up: (x, y, z) → (x, z, −y), (qx, qy, qz, qw) → (qx, qz, −qy, qw)
    return [rigid_body(1, (x, 0.02, -y), (q[0], q[2], -q[1], q[3]), 0.0002)]


def test_state_odom_follows_the_mocap_circle(ros_graph):
    got = []
    with NatNetEmulator((4, 1), bodies=[BodyDef('robot', 1)], trajectory=_circle_y_up,
                        rate_hz=100, latency_s=0.004) as emu:
        ros_graph.add_node(NatNetBridge(context=ros_graph.context, parameter_overrides=[
            Parameter('command_port', value=emu.command_port), Parameter('up_axis', value='y'),
            Parameter('stamp_source', value='receipt_minus_latency')]))
        ros_graph.add_node(StateNode(context=ros_graph.context))
        probe = ros_graph.create_node('natnet_state_probe')
        probe.create_subscription(Odometry, 'state/odom', got.append, qos_profile_sensor_data)
        ros_graph.wait_for(lambda: len(got) >= 150, 30.0, 'state/odom')
    odom = got[-1]
    p = odom.pose.pose.position
    assert odom.header.frame_id == 'membrane'
    assert math.hypot(p.x, p.y) == pytest.approx(R_M, abs=1e-4)
    assert abs(p.z - 0.02) < 1e-6
    speeds = [math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y) for m in got[-50:]]
    speeds.sort()
    # receipt jitter on a loaded machine enters the finite difference; the median holds
    assert abs(speeds[len(speeds) // 2] - R_M * OMEGA_RADPS) < 0.15
