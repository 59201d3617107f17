"""natnet_bridge under a hostile or corrupt stream from the configured Motive address.

A loopback UDP socket plays Motive: it answers the bridge's connect with SERVERINFO, then streams
frames whose bodies carry ever new ids (what bit errors or a hostile sender produce). The bridge
must keep publishing the vehicle and must not grow publishers/counters per unknown body without
bound (`natnet_bridge.MAX_BODIES`), and it must say so in its counters. Frames from any other
source address never reach it (tested at the client level in tests/test_fuzz_natnet.py and by
N's test_natnet_client.py).
"""
from __future__ import annotations

import socket

from geometry_msgs.msg import PoseStamped
from gr_tracking_bridge.core.natnet import encoder as enc
from gr_tracking_bridge.core.natnet import protocol as p
from gr_tracking_bridge.nodes.natnet_bridge import MAX_BODIES, NatNetBridge
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

VERSION = (4, 1)


def test_random_body_ids_do_not_grow_the_bridge_without_bound(ros_graph):
    motive = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    motive.bind(('127.0.0.1', 0))
    motive.settimeout(10.0)
    node = NatNetBridge(context=ros_graph.context, parameter_overrides=[
        Parameter('server_address', value='127.0.0.1'),
        Parameter('local_interface', value='127.0.0.1'),
        Parameter('transport', value='unicast'),
        Parameter('command_port', value=motive.getsockname()[1]),
        Parameter('echo_period_s', value=0.0)])
    ros_graph.add_node(node)
    poses = []
    ros_graph.create_node('probe').create_subscription(
        PoseStamped, 'mocap/pose', poses.append, qos_profile_sensor_data)
    try:
        # the bridge's NAT_CONNECT tells us its command socket; answer as Motive would
        data, bridge_addr = motive.recvfrom(p.RECV_BUFFER_BYTES)
        assert p.HEADER.unpack_from(data)[0] == p.NAT_CONNECT
        motive.sendto(enc.encode_server_info(VERSION), bridge_addr)
        motive.sendto(enc.encode_modeldef([enc.BodyDef('robot', 1)], VERSION), bridge_addr)
        ros_graph.wait_for(lambda: node.client.names_by_id.get(1) == 'robot', 10.0)
        n_frames, per_frame = 40, 100
        for f in range(n_frames):
            bodies = [enc.rigid_body(1, (0.1, 0.0, 0.2))] + [
                enc.rigid_body(1000 + f * per_frame + i, (0.5, 0.1 * i, 0.0))
                for i in range(per_frame)]
            motive.sendto(enc.encode_frame(f + 1, bodies, VERSION), bridge_addr)
            ros_graph.wait_for(lambda: node.client.stats.frames >= f + 1, 10.0)
        ros_graph.wait_for(lambda: len(poses) >= 1, 10.0)
        assert len(node._body_pubs) <= MAX_BODIES
        assert len(node.last_valid) + len(node.lost) <= MAX_BODIES + 1
        assert node.ignored_bodies >= n_frames * per_frame - MAX_BODIES
        assert 'robot' in node.last_valid
        assert node.published >= n_frames           # the vehicle on every frame
        assert node.client.stats.callback_errors == 0
    finally:
        motive.close()
