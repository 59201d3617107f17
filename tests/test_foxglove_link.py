"""The Foxglove server's child process (nodes/foxglove_link.py): it dies with its parent on every
signal pattern, SIGKILL of the parent included, and in gr-demo's fast mode (nodes without
parameter services) it still serves the nodes' parameters through their own validation. A
stopped child (SIGSTOP) never holds up the control loop, and the latched topics' newest
messages reach it once it reads again.

Real processes: `gr-bringup sim --foxglove` in its own process group, the child found in /proc
by its parent pid; the npm Foxglove client for the parameters.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import sys
import textwrap
import time

from process_support import apply_pattern, gr_command, Proc
import pytest
from test_foxglove_live import Client, events, messages, node_client, NS, PORT_RE  # noqa: F401

HERE = Path(__file__).resolve().parent
START = ['--plant', 'initial_x_m=0.3', 'initial_yaw_rad=1.5708', 'initial_v_mps=0.15']
EXIT_BOUND_S = 4.0       # the parent's own budget is 2 s (test_signal_shutdown); + the child


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            stat = Path(f'/proc/{d}/stat').read_text()
            cmd = Path(f'/proc/{d}/cmdline').read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(')', 1)[1].split()[1]) == pid and b'foxglove_server' in cmd:
            out.append(int(d))
    return out


def _gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
        except OSError:
            return True
        if state == 'Z':
            return True     # exited (its new parent, init, reaps it)
        time.sleep(0.02)
    return False


def _wait_port(proc: Proc, timeout_s: float = 60.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = PORT_RE.search(proc.stderr() + proc.stdout())
        if m:
            return int(m.group(1))
        assert proc.alive(), proc.describe()
        time.sleep(0.1)
    raise AssertionError(f'no server line within {timeout_s} s:\n{proc.describe()}')


@pytest.mark.parametrize('pattern', ['sigkill', 'sigint_twice', 'timeout_int', 'sigterm'])
def test_server_process_ends_with_gr_bringup(ros_domain_id, tmp_path, pattern):
    proc = Proc(gr_command('gr-bringup') + [
        'sim', '--spacetime', 'flat', '--foxglove', '--foxglove-port', '0', *START],
        ros_domain_id, tmp_path, 'bringup', timeout_s=600.0 if pattern == 'timeout_int' else None)
    child: list[int] = []
    try:
        _wait_port(proc)
        parent = proc.pid
        if pattern == 'timeout_int':     # the graph is timeout's child
            kids = [int(p) for p in Path(f'/proc/{proc.pid}/task/{proc.pid}/children')
                    .read_text().split()]
            parent = kids[0]
        child = _children(parent)
        assert len(child) == 1, f'server processes of {parent}: {child}'
        if pattern == 'sigkill':
            os.kill(parent, signal.SIGKILL)
            assert proc.wait_exit(10.0) is not None
        else:
            t0 = apply_pattern(proc, pattern)
            code = proc.wait_exit(30.0)
            assert code == 0, proc.describe()
            assert proc.exited_s - t0 < EXIT_BOUND_S, proc.exited_s - t0
            assert 'Traceback' not in proc.stderr(), proc.describe()
        assert _gone(child[0], 5.0), f'the server process outlived gr-bringup ({pattern})'
    finally:
        proc.stop()
        for pid in child:
            try:
                os.kill(pid, signal.SIGKILL)    # (only if the test failed: it is gone)
            except ProcessLookupError:
                pass


FAST_MODE = textwrap.dedent("""
    import sys, time
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    from gr_live_view.nodes.hosting import serve
    opts = GraphOptions(spacetime='flat', namespace='gr', real_time_factor=2.0,
                        plant={'initial_x_m': 0.3, 'initial_v_mps': 0.1}, markers=True)
    b = Bringup(opts, parameter_services=False, executor='events')
    b.handle_signals()
    try:
        b.start()
        link = serve(b, port=0)
        print(f'link on {link.port}', flush=True)
        b.spin_until(None, float(sys.argv[1]))
    finally:
        b.shutdown()
""")


def test_fast_mode_nodes_parameters_are_served_with_their_validation(
        ros_domain_id, tmp_path, node_client):  # noqa: F811 - the fixture
    proc = Proc([sys.executable, '-c', FAST_MODE, '14'], ros_domain_id, tmp_path, 'fast')
    try:
        port = _wait_port(proc)
        time.sleep(3.0)     # the server discovers the hosted parameter services
        evs = Client(node_client, {
            'url': f'ws://127.0.0.1:{port}', 'duration_s': 4,
            'get_parameters': [f'{NS}/controller.spacetime', f'{NS}/plant.real_time_factor'],
            'set_parameters': [{'name': f'{NS}/controller.r_soft_m', 'value': 0.9},
                               {'name': f'{NS}/controller.control_rate_hz', 'value': -5.0}],
        }).result()
        assert proc.wait_exit(60.0) == 0, proc.describe()
    finally:
        proc.stop()
    vals = {e['id']: {p['name']: p.get('value') for p in e['parameters']}
            for e in events(evs, 'parameterValues') if e['id']}
    assert vals['get1'] == {f'{NS}/controller.spacetime': 'flat',
                            f'{NS}/plant.real_time_factor': 2.0}, vals
    assert vals['set1'] == {f'{NS}/controller.r_soft_m': 0.9,            # accepted
                            f'{NS}/controller.control_rate_hz': 100.0}   # rejected by the node
    assert 'rejected' in proc.stderr() + proc.stdout()


def test_a_stopped_server_process_never_holds_up_the_control_loop(
        ros_domain_id, monkeypatch, node_client):  # noqa: F811 - the fixture
    """SIGSTOP the server child while the link sends every message (max_rate_hz 0) through a
    small pipe and buffer: the link drops what the child cannot take, the sim keeps its pace and
    the controller its commands; SIGCONT: the buffer drains, the stream is whole (the child
    still serves a client the state)."""
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    from gr_live_view.nodes import foxglove_link
    from gr_live_view.nodes.hosting import serve
    monkeypatch.setattr(foxglove_link, 'PIPE_BYTES', 64 * 1024)
    monkeypatch.setattr(foxglove_link, 'PENDING_MAX', 64 * 1024)
    rtf = 2.0
    b = Bringup(GraphOptions(spacetime='flat', namespace='gr', real_time_factor=rtf,
                             plant={'initial_x_m': 0.3, 'initial_v_mps': 0.1}),
                parameter_services=False)
    try:
        nodes = b.start()
        plant, ctrl = nodes['plant'], nodes['controller']
        link = serve(b, port=0, max_rate_hz=0.0)
        port = link.port
        b.spin_until(None, 2.0)               # every topic tapped and flowing
        assert link.sent > 0
        dropped = link.dropped       # (0 unless the niced child fell behind already)
        os.kill(link.pid, signal.SIGSTOP)
        try:
            t_sim, n_cmd, t_wall = plant.sim.t_s, ctrl.commands, time.monotonic()
            b.spin_until(None, 4.0)
            wall = time.monotonic() - t_wall
            sim_s, cmds = plant.sim.t_s - t_sim, ctrl.commands - n_cmd
        finally:
            os.kill(link.pid, signal.SIGCONT)
        assert link.dropped > dropped, 'the pipe never filled: the test proves nothing'
        # the pace and the commands of an unserved run (x2, 100 Hz control), within slack for
        # a loaded machine; a blocked loop would have stood still
        assert sim_s >= 0.6 * rtf * wall, (sim_s, wall)
        assert cmds >= 0.6 * 100.0 * sim_s, (cmds, sim_s)
        b.spin_until(lambda: link.pending_bytes == 0, 10.0)
        assert link.pending_bytes == 0 and link.proc.poll() is None
        client = Client(node_client, {'url': f'ws://127.0.0.1:{port}', 'subscribe': '*',
                                      'duration_s': 2.5})
        b.spin_until(lambda: client.proc.poll() is not None, 30.0)
        counts = events(client.result(), 'summary')[0]['counts']
        assert counts.get(f'{NS}/state/odom', 0) > 10, counts
    finally:
        b.shutdown()


def test_a_latched_topic_keeps_its_newest_message_through_a_stalled_server_process(
        ros_domain_id, monkeypatch, node_client):  # noqa: F811 - the fixture
    """SIGSTOP the server child, then publish latched messages until the link's buffer refuses
    them: the newest one is held, not dropped, and once the child reads again it is what a
    client that subscribes later gets (the markers and spacetime after a stall). Fails if the
    refused latched messages are dropped: the child then keeps an older one."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    from gr_live_view.nodes import foxglove_link
    from gr_live_view.nodes.hosting import serve
    monkeypatch.setattr(foxglove_link, 'PIPE_BYTES', 64 * 1024)
    monkeypatch.setattr(foxglove_link, 'PENDING_MAX', 64 * 1024)
    b = Bringup(GraphOptions(spacetime='flat', namespace='gr', real_time_factor=1.0,
                             plant={'initial_x_m': 0.3, 'initial_v_mps': 0.1}),
                parameter_services=False)
    topic = f'{NS}/latched_note'
    try:
        b.start()
        src = rclpy.create_node('latched_source', namespace='gr', context=b.context)
        b.add_node(src)
        pub = src.create_publisher(String, 'latched_note', QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
            reliability=ReliabilityPolicy.RELIABLE))
        pub.publish(String(data='before'))
        link = serve(b, port=0)
        port = link.port
        b.spin_until(None, 2.0)               # every topic tapped and flowing
        pad = 'x' * 40000                     # 8 of them: well over 2 × PENDING_MAX
        os.kill(link.pid, signal.SIGSTOP)
        try:
            dropped = link.dropped
            for i in range(8):
                pub.publish(String(data=f'{i} {pad}'))
                b.spin_until(None, 0.1)
            pub.publish(String(data=f'newest {pad}'))
            b.spin_until(None, 0.5)
            assert link.dropped > dropped, 'nothing refused: the test proves nothing'
        finally:
            os.kill(link.pid, signal.SIGCONT)
        b.spin_until(lambda: link.pending_bytes == 0, 10.0)
        assert link.pending_bytes == 0 and link.proc.poll() is None
        b.spin_until(None, 0.5)               # the child takes the last frames in
        client = Client(node_client, {'url': f'ws://127.0.0.1:{port}', 'subscribe': [topic],
                                      'dump': [topic], 'truncate_strings_at': 40,
                                      'duration_s': 2.0})
        b.spin_until(lambda: client.proc.poll() is not None, 30.0)
        got = messages(client.result(), topic)
        assert got, 'the latched topic never reached the client'
        assert got[-1]['data'].split()[0] == 'newest', [m['data'][:10] for m in got]
    finally:
        b.shutdown()
