"""A real DDS session recorded by the Recorder node and read back by independent readers."""
from __future__ import annotations

import json
import math
from pathlib import Path

from geometry_msgs.msg import PoseStamped, TwistStamped
from gr_recording.core.bag import metadata as md
from gr_recording.core.bag.reader import BagReader
from gr_recording.nodes.recorder import Recorder
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Imu
from std_msgs.msg import String

N = 20
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
COMMAND = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def _messages(i: int):
    pose = PoseStamped()
    pose.header.frame_id = 'membrane'
    pose.header.stamp.sec, pose.header.stamp.nanosec = 100 + i, 5000 * i
    pose.pose.position.x, pose.pose.position.y = 0.1 * i, -0.01 * i
    pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.1 * i), math.cos(0.1 * i)
    imu = Imu()
    imu.header.frame_id = 'imu'
    imu.linear_acceleration.z = 9.81 + 0.001 * i
    imu.angular_velocity.x = -0.5 * i
    imu.orientation_covariance = [float(i + k) for k in range(9)]
    cmd = TwistStamped()
    cmd.twist.linear.x, cmd.twist.angular.z = 0.2, 0.03 * i
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = 'membrane', 'base_link'
    odom.pose.pose.position.x = 1.5 * i
    odom.pose.covariance = [0.001 * k for k in range(36)]
    odom.twist.twist.linear.x = 0.225
    return {'mocap/pose': pose, 'imu/data': imu, 'cmd_vel': cmd, 'state/odom': odom}


def _fields(msg, prefix=''):
    """Flat {path: value} of a message, from rclpy classes or rosbags/mcap_ros2 objects."""
    out = {}
    names = msg.get_fields_and_field_types().keys() if hasattr(
        msg, 'get_fields_and_field_types') else [
        n for n in (getattr(msg, '__slots__', None) or vars(msg))
        if not n.startswith('_')]
    for name in names:
        name = name.lstrip('_')
        value = getattr(msg, name)
        if hasattr(value, '__slots__') or hasattr(value, '__dict__') and not isinstance(
                value, (str, bytes)):
            if not hasattr(value, '__len__'):
                out.update(_fields(value, f'{prefix}{name}.'))
                continue
        if hasattr(value, 'tolist'):
            value = value.tolist()
        if isinstance(value, (list, tuple)):
            value = [float(v) for v in value]
        out[f'{prefix}{name}'] = value
    return out


@pytest.fixture
def recorded(ros_graph, tmp_path):
    node = ros_graph.create_node('talker', namespace='/gr')
    pubs = {'mocap/pose': node.create_publisher(PoseStamped, 'mocap/pose',
                                                qos_profile_sensor_data),
            'imu/data': node.create_publisher(Imu, 'imu/data', qos_profile_sensor_data),
            'cmd_vel': node.create_publisher(TwistStamped, 'cmd_vel', COMMAND),
            'state/odom': node.create_publisher(Odometry, 'state/odom', 10)}
    spacetime = node.create_publisher(String, 'spacetime', LATCHED)
    doc = json.dumps({'name': 'schwarzschild_isotropic', 'content_hash': 'abc'})
    spacetime.publish(String(data=doc))   # latched before the recorder exists
    rec = Recorder(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('bag_name', value='run1'),
        Parameter('topics', value=list(pubs) + ['spacetime']),
        Parameter('discovery_period_s', value=0.1)])
    ros_graph.add_node(rec)
    ros_graph.wait_for(lambda: len(rec._subs) == 5, 10.0, 'recorder subscriptions')
    ros_graph.wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                       10.0, 'matched subscriptions')
    ros_graph.wait_for(lambda: rec.received >= 1, 10.0, 'the latched spacetime')
    sent = []
    for i in range(N):
        msgs = _messages(i)
        for topic, msg in msgs.items():
            pubs[topic].publish(msg)
        sent.append(msgs)
        import time
        time.sleep(0.01)
    ros_graph.wait_for(lambda: rec.written >= 4 * N + 1, 10.0, 'every message written')
    ros_graph.executor.remove_node(rec)
    ros_graph.nodes.remove(rec)
    rec.destroy_node()
    return tmp_path / 'run1', sent, doc


def test_session_reads_back_equal_through_rosbags_and_mcap_ros2(recorded):
    bag, sent, doc = recorded
    expect = {f'/gr/{t}': [_fields(m[t]) for m in sent] for t in sent[0]}
    # rosbags: directory, no default typestore → schema text and RIHS01 hash are checked
    got: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            got.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    assert got['/gr/spacetime'][0].data == doc
    for topic, values in expect.items():
        assert [_fields(m) for m in got[topic]] == values, topic
    # rosbags on the bare .mcap (no metadata.yaml: profile, schemas and channel QoS alone)
    with AnyReader([bag / 'run1_0.mcap']) as reader:
        bare = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _t, raw in reader.messages()]
    assert [_fields(m) for t, m in bare if t == '/gr/imu/data'] == expect['/gr/imu/data']
    # mcap_ros2's own decoder, file by file
    got2: dict[str, list] = {}
    for f in sorted(bag.glob('*.mcap')):
        for m in read_ros2_messages(str(f)):
            got2.setdefault(m.channel.topic, []).append(m.ros_msg)
    for topic, values in expect.items():
        assert [_fields(m) for m in got2[topic]] == values, topic
    assert got2['/gr/spacetime'][0].data == doc


def test_recorded_bag_has_the_jazzy_layout(recorded):
    bag, _sent, _doc = recorded
    meta = md.read_metadata(bag)   # strict: every key rosbag2 Jazzy requires
    assert meta['message_count'] == 4 * N + 1
    assert meta['custom_data']['gr_robot.spacetime_name'] == 'schwarzschild_isotropic'
    with BagReader(bag) as r:
        topics = r.topics
        for t in topics.values():
            assert t.type_description_hash.startswith('RIHS01_')
            assert t.schema_encoding == 'ros2msg'
        pose = topics['/gr/mocap/pose']
        assert pose.offered_qos_profiles[0]['reliability'] == 'best_effort'
        assert topics['/gr/spacetime'].offered_qos_profiles[0]['durability'] == \
            'transient_local'
        assert b'\nMSG: std_msgs/Header\n' in pose.schema_data
        assert r.info()['chunk_compression'] == ['zstd']
        log_times = [m.log_time_ns for m in r.messages()]
        assert log_times == sorted(log_times)
    yaml_topics = {e['topic_metadata']['name']: e['topic_metadata']
                   for e in meta['topics_with_message_count']}
    assert yaml_topics['/gr/mocap/pose']['offered_qos_profiles'] == pose.offered_qos_profiles
    assert Path(bag / 'run1_0.mcap').is_file()
