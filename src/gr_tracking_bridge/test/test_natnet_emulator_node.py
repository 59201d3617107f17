"""Hardware-mode rehearsal: sim/ground_truth → natnet_emulator → UDP → bridge → mocap/pose."""
from __future__ import annotations

import math

from geometry_msgs.msg import PoseStamped
from gr_tracking_bridge.nodes.natnet_bridge import NatNetBridge
from gr_tracking_bridge.nodes.natnet_emulator import NatNetEmulatorNode
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.mark.parametrize('up_axis,version', [('y', '4.1'), ('z', '3.0')])
def test_ground_truth_comes_back_unchanged_on_mocap_pose(ros_graph, up_axis, version):
    emu = ros_graph.add_node(NatNetEmulatorNode(
        context=ros_graph.context,
        parameter_overrides=_params(command_port=0, up_axis=up_axis, version=version,
                                    rate_hz=100.0)))
    ros_graph.add_node(NatNetBridge(
        context=ros_graph.context,
        parameter_overrides=_params(command_port=emu.emulator.command_port, up_axis=up_axis,
                                    transport='unicast', keepalive_s=0.2)))
    probe = ros_graph.create_node('natnet_rehearsal_probe')
    got = []
    probe.create_subscription(PoseStamped, 'mocap/pose', got.append, qos_profile_sensor_data)
    pub = probe.create_publisher(Odometry, 'sim/ground_truth', qos_profile_sensor_data)
    yaw = 0.8
    odom = Odometry()
    odom.header.frame_id = 'membrane'
    odom.pose.pose.position.x, odom.pose.pose.position.y, odom.pose.pose.position.z = (
        0.42, -0.17, -0.03)
    odom.pose.pose.orientation.z = math.sin(yaw / 2)
    odom.pose.pose.orientation.w = math.cos(yaw / 2)

    def fed():
        pub.publish(odom)
        return len(got) >= 3
    ros_graph.wait_for(fed, 20.0, 'rehearsal poses')
    p, o = got[-1].pose.position, got[-1].pose.orientation
    assert (p.x, p.y, p.z) == pytest.approx((0.42, -0.17, -0.03), abs=1e-6)
    assert (o.x, o.y, o.z, o.w) == pytest.approx((0, 0, math.sin(yaw / 2), math.cos(yaw / 2)),
                                                 abs=1e-6)
    assert got[-1].header.frame_id == 'membrane'
