"""Recorder behaviours: late topics and publishers, sim time, bad configuration."""
from __future__ import annotations

import subprocess
import sys
import time

from gr_recording.core.bag.cdr import parse_string_message
from gr_recording.core.bag.reader import BagReader
from gr_recording.nodes.recorder import Recorder
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import ros_env
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


def _stop(ros_graph, rec):
    ros_graph.executor.remove_node(rec)
    ros_graph.nodes.remove(rec)
    rec.destroy_node()


def _publish_until(ros_graph, pub, text, rec, topic):
    """Publish `text` until the recorder has written one message of it (discovery is async)."""
    def seen():
        pub.publish(String(data=text))
        return any(t == topic and d == text for t, d in rec.seen)
    ros_graph.wait_for(seen, 15.0, f'{text} recorded')


def test_late_topics_and_late_best_effort_publishers_are_recorded(ros_graph, tmp_path):
    rec = Recorder(context=ros_graph.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('bag_name', value='late'),
        Parameter('regex', value='^/late/'), Parameter('discovery_period_s', value=0.1)])
    rec.seen = []
    handle = rec._handle

    def spy(w, item):
        handle(w, item)
        if item[0] == 'msg':
            rec.seen.append((item[1], parse_string_message(item[2])))
    rec._handle = spy
    ros_graph.add_node(rec)
    time.sleep(0.5)
    # a topic that did not exist when recording started
    a = ros_graph.create_node('late_a')
    pub_a = a.create_publisher(String, '/late/chatter', RELIABLE)
    _publish_until(ros_graph, pub_a, 'from reliable', rec, '/late/chatter')
    # a best-effort publisher joins the same topic later: the recorder must still hear it
    b = ros_graph.create_node('late_b')
    pub_b = b.create_publisher(String, '/late/chatter', BEST_EFFORT)
    _publish_until(ros_graph, pub_b, 'from best effort', rec, '/late/chatter')
    # and a second new topic
    pub_c = b.create_publisher(String, '/late/other', RELIABLE)
    _publish_until(ros_graph, pub_c, 'other', rec, '/late/other')
    ignored = b.create_publisher(String, '/not_selected', RELIABLE)
    ignored.publish(String(data='x'))
    _stop(ros_graph, rec)
    with BagReader(tmp_path / 'late') as r:
        assert set(r.topics) == {'/late/chatter', '/late/other'}
        texts = {parse_string_message(m.data) for m in r.messages()}
    assert {'from reliable', 'from best effort', 'other'} <= texts


def test_sim_time_log_times_follow_the_clock(ros_graph, tmp_path):
    node = ros_graph.create_node('sim_clock')
    clock = node.create_publisher(Clock, '/clock', 10)
    pub = node.create_publisher(String, '/sim/chatter', RELIABLE)
    rec = Recorder(context=ros_graph.context, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('output_dir', value=str(tmp_path)),
        Parameter('bag_name', value='sim'), Parameter('topics', value=['/sim/chatter']),
        Parameter('discovery_period_s', value=0.1)])
    ros_graph.add_node(rec)
    sim_s = 5000

    def tick():
        msg = Clock()
        msg.clock.sec = sim_s
        clock.publish(msg)
        return rec.get_clock().now().nanoseconds == sim_s * 10 ** 9
    ros_graph.wait_for(tick, 15.0, 'recorder on sim time')
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 15.0, 'recorder subscribed')
    time.sleep(0.3)
    for _ in range(5):
        pub.publish(String(data='tick'))
    ros_graph.wait_for(lambda: rec.written >= 5, 10.0, 'messages written')
    _stop(ros_graph, rec)
    with BagReader(tmp_path / 'sim') as r:
        logs = [m.log_time_ns for m in r.messages()]
    assert logs == [sim_s * 10 ** 9] * 5


def test_bad_configuration_exits_1_with_one_fatal_line(ros_domain_id, tmp_path):
    for arg, needle in (('compression:=brotli', 'compression must be one of'),
                        ('bag_name:=../escape', 'bag name must be a plain name'),
                        ('flush_period_s:=5.0', 'flush_period_s')):
        out = subprocess.run([sys.executable, '-m', 'gr_recording.nodes.recorder',
                              '--ros-args', '-p', f'output_dir:={tmp_path}', '-p', arg],
                             env=ros_env(ros_domain_id), capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 1, (arg, out.stderr)
        assert 'Traceback' not in out.stderr, out.stderr
        fatal = [line for line in out.stderr.splitlines() if 'FATAL' in line]
        assert len(fatal) == 1 and needle in fatal[0], out.stderr


def test_recorder_splits_by_duration_and_the_splits_read_as_one(ros_graph, tmp_path):
    from rosbags.highlevel import AnyReader
    node = ros_graph.create_node('talker')
    pub = node.create_publisher(String, '/split/chatter', RELIABLE)
    rec = Recorder(context=ros_graph.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('bag_name', value='split'),
        Parameter('topics', value=['/split/chatter']), Parameter('max_bag_duration_s', value=0.4),
        Parameter('discovery_period_s', value=0.1)])
    ros_graph.add_node(rec)
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 15.0, 'recorder subscribed')
    time.sleep(0.3)
    for i in range(60):
        pub.publish(String(data=str(i)))
        time.sleep(0.02)
    ros_graph.wait_for(lambda: rec.written >= 60, 10.0, 'messages written')
    _stop(ros_graph, rec)
    files = sorted((tmp_path / 'split').glob('split_*.mcap'))
    assert len(files) >= 3
    with BagReader(tmp_path / 'split') as r:
        assert [parse_string_message(m.data) for m in r.messages()] == [str(i) for i in range(60)]
    with AnyReader([tmp_path / 'split']) as reader:
        assert [reader.deserialize(raw, c.msgtype).data for c, _t, raw in reader.messages()] \
            == [str(i) for i in range(60)]


def test_a_burst_is_recorded_whole_and_in_order_by_draining_each_subscription(ros_graph,
                                                                              tmp_path):
    """5000 reliable messages published as fast as possible: the callback takes the backlog
    waiting in its subscription beyond its own message, and nothing is lost or reordered.
    (The subscription's history holds the whole burst: with keep-last DDS replaces unread
    samples beyond its depth, whoever takes them.)"""
    rec = Recorder(context=ros_graph.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('bag_name', value='burst'),
        Parameter('topics', value=['/burst']), Parameter('discovery_period_s', value=0.1),
        Parameter('subscription_depth', value=10_000)])
    ros_graph.add_node(rec)
    pub_node = ros_graph.create_node('burst_pub')
    pub = pub_node.create_publisher(String, '/burst', QoSProfile(
        depth=10_000, reliability=ReliabilityPolicy.RELIABLE))
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 15.0, 'recorder subscribed')
    time.sleep(0.3)
    n = 5000
    for i in range(n):
        pub.publish(String(data=str(i)))
    ros_graph.wait_for(lambda: rec.received >= n, 30.0, f'{n} messages received')
    assert rec.received == n
    drained = rec.drained
    _stop(ros_graph, rec)
    with BagReader(tmp_path / 'burst') as r:
        texts = [parse_string_message(m.data) for m in r.messages()]
    assert texts == [str(i) for i in range(n)]
    assert drained > 0
