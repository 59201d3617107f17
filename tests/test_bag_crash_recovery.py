"""SIGKILL of the recorder process mid-run loses at most 1 s of messages after recovery."""
from __future__ import annotations

import os
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped
from gr_recording.core.bag.reader import BagReader
from gr_recording.core.bag.recovery import is_unfinished
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader

RATE_HZ = 200.0


def _publish_until(pub, stop_after_s: float, sent: list) -> None:
    t0 = time.monotonic()
    i = len(sent)
    while time.monotonic() - t0 < stop_after_s:
        msg = PoseStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i, 10 ** 9)
        msg.pose.position.x = float(i)
        pub.publish(msg)
        sent.append(time.monotonic())
        i += 1
        time.sleep(1.0 / RATE_HZ)


def test_sigkill_loses_at_most_one_second_after_recovery(ros_graph, node_process, tmp_path):
    node = ros_graph.create_node('talker')
    pub = node.create_publisher(PoseStamped, '/gr/mocap/pose',
                                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    rec = node_process('gr_recording.nodes.recorder', ros_args=[
        '-p', f'output_dir:={tmp_path}', '-p', 'bag_name:=crash',
        '-p', 'flush_period_s:=0.5', '-p', 'discovery_period_s:=0.1'])
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 20.0, 'recorder subscribed')
    time.sleep(0.3)
    sent: list[float] = []
    _publish_until(pub, 3.0, sent)
    t_kill = time.monotonic()
    rec.kill()
    assert rec.returncode == -9
    bag = tmp_path / 'crash'
    assert is_unfinished(bag)
    out = subprocess.run([sys.executable, '-m', 'gr_recording.cli.bag', 'recover',
                          str(bag)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    with BagReader(bag) as r:
        got = list(r.messages(['/gr/mocap/pose']))
    with AnyReader([bag]) as reader:   # rosbags reads the recovered directory too
        conns = [c for c in reader.connections if c.topic == '/gr/mocap/pose']
        assert sum(1 for _ in reader.messages(connections=conns)) == len(got)
    from rclpy.serialization import deserialize_message
    indices = [int(deserialize_message(m.data, PoseStamped).pose.position.x) for m in got]
    assert indices == list(range(indices[0], indices[0] + len(indices))), 'gap inside the bag'
    assert indices[0] <= 5, 'messages after subscription were missed'
    last = indices[-1]
    lost_s = t_kill - sent[last]
    print(f'SIGKILL at 200 msg/s, flush every 0.5 s: {len(sent) - 1 - last} of {len(sent)} '
          f'messages lost = {lost_s:.3f} s')
    assert lost_s <= 1.0, f'lost {lost_s:.2f} s ({len(sent) - 1 - last} messages)'


def test_recorder_recovers_unfinished_bags_at_start(ros_graph, node_process, tmp_path):
    # an unfinished bag: a recorder killed before it ever closed
    node = ros_graph.create_node('talker')
    pub = node.create_publisher(PoseStamped, '/gr/mocap/pose', 10)
    rec = node_process('gr_recording.nodes.recorder', name='rec1', ros_args=[
        '-p', f'output_dir:={tmp_path}', '-p', 'bag_name:=first',
        '-p', 'flush_period_s:=0.1', '-p', 'discovery_period_s:=0.1'])
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 20.0, 'recorder subscribed')
    _publish_until(pub, 1.0, [])
    time.sleep(0.5)
    rec.kill()
    assert is_unfinished(tmp_path / 'first')
    rec2 = node_process('gr_recording.nodes.recorder', name='rec2', ros_args=[
        '-p', f'output_dir:={tmp_path}', '-p', 'bag_name:=second'])
    ros_graph.wait_for(lambda: (tmp_path / 'first' / 'metadata.yaml').exists(), 20.0,
                       'recovery at start')
    assert rec2.alive()
    with BagReader(tmp_path / 'first') as r:
        assert r.message_count > 50


def test_a_live_recording_is_never_taken_for_a_crashed_one(tmp_path):
    from rclpy.serialization import serialize_message

    from gr_recording.core.bag.errors import BagError
    from gr_recording.core.bag.recovery import find_unfinished, recover_bag
    from gr_recording.core.bag.writer import BagWriter
    w = BagWriter(tmp_path / 'live')
    w.add_topic('/gr/mocap/pose', 'geometry_msgs/msg/PoseStamped')
    w.write('/gr/mocap/pose', serialize_message(PoseStamped()), 1, 1)
    w.flush()
    assert find_unfinished(tmp_path) == []
    with pytest.raises(BagError, match='being recorded right now'):
        recover_bag(tmp_path / 'live')
    os.close(w._lock_fd)          # what the kernel does when the recorder dies
    assert find_unfinished(tmp_path) == [tmp_path / 'live']
    assert recover_bag(tmp_path / 'live').message_count == 1
