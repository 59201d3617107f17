"""The live view's taps: the frames gr-bringup sends its server process, the per-topic rate
limit, and that the server process of gr-bringup subscribes to nothing (the graph's process taps).

Real parts: frames through a real pipe; rclpy publishers and taps on the test's domain; a fast-mode
Bringup with its real server child, inspected over DDS from this process.
"""
from __future__ import annotations

import io
import os
import sys
import threading
import time

from gr_live_view.core.live_view import FoxgloveConfig, LinkFrames, read_frames
from process_support import Proc
import pytest
from test_foxglove_link import _wait_port, FAST_MODE


def test_frames_cross_a_pipe_whole_and_in_order():
    big = bytes(range(256)) * 4096          # 1 MiB: more than a pipe holds at once
    frames = [LinkFrames.time(123), LinkFrames.advertise(7, '/gr/state/odom',
                                                         'nav_msgs/msg/Odometry', False),
              LinkFrames.message(7, 456, b'\x00\x01cdr'), LinkFrames.message(8, -1, big),
              LinkFrames.message(7, 789, b''), LinkFrames.unadvertise(7)]
    r, w = os.pipe()

    def write():
        with os.fdopen(w, 'wb') as f:
            f.write(b''.join(frames))
    t = threading.Thread(target=write)
    t.start()
    with os.fdopen(r, 'rb') as f:
        got = list(read_frames(f))
    t.join()
    assert got == [(b'T', 123),
                   (b'A', (7, {'topic': '/gr/state/odom', 'type': 'nav_msgs/msg/Odometry',
                               'latched': False})),
                   (b'M', (7, 456, b'\x00\x01cdr')), (b'M', (8, -1, big)), (b'M', (7, 789, b'')),
                   (b'U', 7)]


def test_a_stream_cut_inside_a_frame_ends_and_a_foreign_frame_raises():
    whole = LinkFrames.time(1) + LinkFrames.message(3, 2, b'abcdef')
    assert list(read_frames(io.BytesIO(whole[:-2]))) == [(b'T', 1)]     # writer gone mid-frame
    for bad, what in [(b'X\x00\x00\x00\x00', "b'X'"),
                      (b'T\x03\x00\x00\x00abc', "b'T' of 3 bytes"),
                      (b'A\x06\x00\x00\x00\x01\x00\x00\x00[]', 'is not a topic'),
                      (b'M\xff\xff\xff\xff', 'exceeds')]:
        with pytest.raises(ValueError, match=what.replace('(', r'\(')):
            list(read_frames(io.BytesIO(bad)))


def _link_over_a_full_pipe(monkeypatch, pending_max: int):
    """What FoxgloveLink._send works on, over a real pipe filled to the brim (a stalled child):
    nothing it queues can be written, so the queue shows what the child would get, in order."""
    from types import SimpleNamespace
    from gr_live_view.nodes import foxglove_link
    monkeypatch.setattr(foxglove_link, 'PENDING_MAX', pending_max)
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        while True:
            os.write(w, b'\0' * 65536)
    except BlockingIOError:
        pass
    link = SimpleNamespace(_pending=bytearray(), _held={}, sent=0, dropped=0, _fd=w,
                           _closed=False)
    return link, foxglove_link.FoxgloveLink._send, (r, w)


def test_a_stalled_child_never_gets_a_latched_message_after_a_newer_one(monkeypatch):
    """A latched topic's large message refused by a full queue, then a newer small one that fits,
    in one cycle: the newer one is queued and the older one is dropped, not held (held, it went
    out after the newer one the cycle after: a client then drew the stale markers)."""
    link, send, fds = _link_over_a_full_pipe(monkeypatch, pending_max=1000)
    try:
        send(link, [], [], [b'x' * 900])                        # the stream fills the queue
        send(link, [], [(1, b'A' * 1500), (1, b'B' * 10)], [])   # A refused, B fits
        send(link, [], [], [])                                   # the next cycle
        assert bytes(link._pending) == b'x' * 900 + b'B' * 10
        assert link._held == {} and link.dropped == 1 and link.sent == 2
        link._pending.clear()                                    # the child read it all
        send(link, [], [], [])
        assert bytes(link._pending) == b'', 'a stale latched message went out'
        # a refused one with nothing newer is held, and queued once there is room
        send(link, [], [], [b'x' * 900])
        send(link, [], [(2, b'C' * 1500)], [])
        assert link._held == {2: b'C' * 1500} and bytes(link._pending) == b'x' * 900
        link._pending.clear()
        send(link, [], [], [])
        assert bytes(link._pending) == b'C' * 1500 and link._held == {}
    finally:
        for fd in fds:
            os.close(fd)


def test_max_rate_hz_is_validated_by_name():
    with pytest.raises(ValueError, match='max_rate_hz'):
        FoxgloveConfig(max_rate_hz=-1.0)


@pytest.mark.parametrize('max_rate_hz', [20.0, 0.0])
def test_taps_take_the_newest_at_most_max_rate_or_every_message(ros_graph, max_rate_hz):
    from gr_live_view.nodes.topic_taps import TopicTaps
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import UInt32
    src = ros_graph.create_node('source')
    fast = src.create_publisher(UInt32, 'fast', QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    latched = src.create_publisher(UInt32, 'latched', QoSProfile(
        depth=5, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    owner = ros_graph.create_node('viewer')
    taps = TopicTaps(owner, max_rate_hz=max_rate_hz, depth=1000, exclude='^/rosout$')
    try:
        def tapped():
            taps.discover()
            return {'/fast', '/latched'} <= set(taps.taps)
        ros_graph.wait_for(tapped, 10.0, 'both topics tapped')
        assert taps.taps['/latched'].latched and not taps.taps['/fast'].latched
        assert '/rosout' not in taps.taps
        ros_graph.wait_for(lambda: fast.get_subscription_count() > 0, 10.0, 'tap matched')
        got, took_latched = [], []
        t_end = time.monotonic() + 1.5
        i = 0
        while time.monotonic() < t_end:         # ~400 Hz, taken every 5 ms (200 Hz)
            for _ in range(2):
                i += 1
                fast.publish(UInt32(data=i))
                time.sleep(0.00125)
            if i % 40 == 0:
                latched.publish(UInt32(data=i))
            got += [deserialize_message(d, UInt32).data for d in taps.take(taps.taps['/fast'])]
            took_latched += taps.take(taps.taps['/latched'])
        time.sleep(0.05)
        got += [deserialize_message(d, UInt32).data for d in taps.take(taps.taps['/fast'])]
        took_latched += taps.take(taps.taps['/latched'])
        assert got == sorted(got) and len(set(got)) == len(got)
        n_latched = i // 40
        assert len(took_latched) == n_latched, 'a latched topic: every message'
        if max_rate_hz:
            # 1.5 s at 20 Hz: at most 31 (the first at once), and the newest each time
            assert 20 <= len(got) <= 32, len(got)
            assert got[-1] == i
        else:
            assert len(got) >= 0.9 * i, f'{len(got)} of {i} taken'   # (best effort: ~all)
    finally:
        taps.destroy()


def test_a_quiet_tap_is_looked_at_less_often_and_its_next_message_still_comes(ros_graph):
    """A topic with nothing to take is looked at at most every IDLE_MAX_S after a few empty
    looks (each look costs the GIL the control loop needs); its next message is taken within
    IDLE_MAX_S of being sent, and a busy topic beside it keeps its rate."""
    from gr_live_view.nodes import topic_taps
    from gr_live_view.nodes.topic_taps import TopicTaps
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt32
    src = ros_graph.create_node('source')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    quiet, busy = (src.create_publisher(UInt32, name, qos) for name in ('quiet', 'busy'))
    owner = ros_graph.create_node('viewer')
    taps = TopicTaps(owner, max_rate_hz=50.0, exclude='^/rosout$')
    looks = {'/quiet': 0, '/busy': 0}
    try:
        def tapped():
            taps.discover()
            return {'/quiet', '/busy'} <= set(taps.taps)
        ros_graph.wait_for(tapped, 10.0, 'both topics tapped')
        ros_graph.wait_for(lambda: quiet.get_subscription_count() > 0
                           and busy.get_subscription_count() > 0, 10.0, 'taps matched')
        got = {'/quiet': [], '/busy': []}
        sent_at = None
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:       # the viewer's cycle: every 20 ms
            busy.publish(UInt32(data=1))
            if sent_at is None and time.monotonic() - t0 > 1.5:
                quiet.publish(UInt32(data=7))
                sent_at = time.monotonic()
            for topic, tap in taps.taps.items():
                if topic in looks:
                    before = tap.due_s
                    out = taps.take(tap)
                    if out or tap.due_s != before:
                        looks[topic] += 1
                    got[topic] += [(time.monotonic(), d) for d in out]
            time.sleep(0.02)
        # ~100 cycles: the quiet tap was looked at far less often (20 ms, doubling, to 250 ms)
        assert looks['/quiet'] <= 20, looks
        assert len(got['/busy']) >= 60, len(got['/busy'])
        assert len(got['/quiet']) == 1, got['/quiet']
        assert got['/quiet'][0][0] - sent_at <= topic_taps.IDLE_MAX_S + 0.05
    finally:
        taps.destroy()


def test_gr_bringup_server_process_subscribes_to_nothing(ros_domain_id, tmp_path):
    """The graph's process taps every topic; its server child only serves (fast mode)."""
    import rclpy
    from rclpy.context import Context
    proc = Proc([sys.executable, '-c', FAST_MODE, '12'], ros_domain_id, tmp_path, 'fast')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    node = rclpy.create_node('probe', context=ctx)
    try:
        _wait_port(proc)
        deadline = time.monotonic() + 15.0
        readers = []
        while time.monotonic() < deadline:
            readers = {i.node_name for i in node.get_subscriptions_info_by_topic('/gr/state/odom')}
            if 'foxglove_link_taps' in readers:
                break
            time.sleep(0.2)

        def servers():
            return [n for n, _ in node.get_node_names_and_namespaces()
                    if n.startswith('foxglove_server')]
        # the server child on the graph (discovery: seconds on a loaded machine; a run beside a
        # benchmark once took longer than a fixed 2 s), then its discovery period: by then it
        # would have subscribed
        while time.monotonic() < deadline + 15.0 and not servers():
            time.sleep(0.2)
        assert servers(), 'the server process is not on the graph'
        time.sleep(2.0)
        readers = {i.node_name for i in node.get_subscriptions_info_by_topic('/gr/state/odom')}
        assert 'foxglove_link_taps' in readers, readers
        assert not any(n.startswith('foxglove_server') for n in readers), readers
        assert proc.wait_exit(60.0) == 0, proc.describe()
    finally:
        proc.stop()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_qos_watch_checks_in_full_only_when_the_graph_changed(ros_graph):
    """A viewer's taps add a peer on every topic: each node's QoS check must not pay the
    endpoint queries every second of an unchanged graph, and must still see a new peer."""
    from gr_common.ros.qos_guard import FULL_CHECK_EVERY, QosWatch
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import UInt32
    node = ros_graph.create_node('watched')
    node.create_publisher(UInt32, 'counted', QoSProfile(depth=1))     # volatile
    watch = QosWatch(node, period_s=3600.0, diagnostics=False)       # checked by hand
    assert watch.check() == [] and watch.checks == 1
    watch.check()
    assert watch.skipped == 1 and watch.checks == 1, 'an unchanged graph was checked in full'
    peer = ros_graph.create_node('latched_peer')
    peer.create_subscription(UInt32, 'counted', lambda m: None, QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))       # cannot match
    ros_graph.wait_for(lambda: node.count_subscribers('/counted') == 1, 10.0, 'peer seen')
    for _ in range(5):     # a new peer: checked at once (its name may take a check or two)
        found = watch.check()
        if found:
            break
        time.sleep(0.3)
    assert [(m.topic, m.policy) for m in found] == [('/counted', 'DURABILITY')], found
    full = watch.checks
    for _ in range(FULL_CHECK_EVERY):
        watch.check()       # active mismatch: every check in full
    assert watch.checks == full + FULL_CHECK_EVERY
