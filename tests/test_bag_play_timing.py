"""gr-bag play keeps the recorded order and timing within 5 ms (timing-bound: the serial phase)."""
from __future__ import annotations

import os

from bag_support import T0_NS, write_pose_bag
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock


def test_playback_keeps_order_and_timing_within_5_ms(ros_graph, node_process, tmp_path):
    rng = np.random.default_rng(0)
    gaps_ns = rng.uniform(5e6, 40e6, 120)          # irregular 5–40 ms gaps, ~2.7 s of data
    log_times = T0_NS + np.concatenate([[0], np.cumsum(gaps_ns)]).astype(np.int64)
    write_pose_bag(tmp_path / 'paced', log_times)
    received, clocks = [], []
    node = ros_graph.create_node('listener')
    node.create_subscription(
        PoseStamped, '/gr/mocap/pose',
        lambda data, info: received.append((data, info['received_timestamp'])),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
    node.create_subscription(Clock, '/clock', lambda m: clocks.append(
        m.clock.sec * 10 ** 9 + m.clock.nanosec), 10)
    # the machine is shared and loaded: a replay may be starved; one of three tries must hold
    results = []
    for attempt in range(3):
        received.clear()
        clocks.clear()
        player = node_process('gr_recording.cli.bag', name=f'play{attempt}', args=[
            'play', str(tmp_path / 'paced'), '--wait-for-subscribers', '30', '--delay', '0.5',
            '--clock', '50'])
        ros_graph.wait_for(lambda: len(received) == len(log_times) or not player.alive(), 30.0,
                           'every played message')
        assert player.wait(10) == 0, player.stderr()
        ros_graph.wait_for(lambda: len(received) == len(log_times), 5.0, 'the last messages')
        indices = [int(deserialize_message(d, PoseStamped).pose.position.x) for d, _ in received]
        assert indices == list(range(len(log_times)))
        recv = np.array([t for _, t in received], dtype=np.int64)
        offset = recv - log_times
        err_ms = np.abs(offset - np.median(offset)) / 1e6
        p95 = float(np.percentile(err_ms, 95))
        load = os.getloadavg()[0] / (os.cpu_count() or 1)
        results.append((p95, load))
        print(f'playback timing error: median {np.median(err_ms):.2f} ms, p95 {p95:.2f} ms, '
              f'max {err_ms.max():.2f} ms (load {load:.1f}/cpu); player: '
              f'{player.stderr().strip()[-120:]}')
        if p95 <= 5.0:
            break
    if p95 > 5.0 and all(load > 2.0 for _p, load in results):
        pytest.xfail(f'machine overloaded in every attempt (p95, load/cpu) = {results}')
    assert p95 <= 5.0, f'p95 {p95:.2f} ms in every attempt: {results}'
    assert np.median(err_ms) <= 2.0
    # --clock: /clock follows bag time during the replay
    assert len(clocks) >= 20 and clocks == sorted(clocks)
    assert log_times[0] <= clocks[0] and clocks[-1] <= log_times[-1] + 100_000_000
