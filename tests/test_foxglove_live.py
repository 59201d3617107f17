"""The live view, seen by a real Foxglove client: `gr-bringup sim --foxglove`, `gr-bag play`.

The client is the npm Foxglove WebSocket client (`@foxglove/ws-protocol` over `ws`, CDR by
`@foxglove/rosmsg2-serialization`), run by node from tests/foxglove_client/client.mjs; its
packages are installed from the committed package-lock.json by `npm ci` (session fixture, into
the git-ignored tests/foxglove_client/node_modules). The recorded bag is read back with the
independent mcap-ros2-support reader.
"""
from __future__ import annotations

import fcntl
import json
import math
import os
from pathlib import Path
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from ros_harness import DomainLease, ros_env

HERE = Path(__file__).resolve().parent
CLIENT_DIR = HERE / 'foxglove_client'
NS = '/gr'
START = ['--plant', 'initial_x_m=0.3', 'initial_yaw_rad=1.5708', 'initial_v_mps=0.15']
PORT_RE = re.compile(r'Foxglove WebSocket server on ws://127\.0\.0\.1:(\d+)')


@pytest.fixture(scope='session')
def node_client():
    """`node` + the npm client packages, installed from the lock file (npm ci) when missing or
    older than package-lock.json."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        pytest.skip('node/npm not installed: the Foxglove client tests need Node.js (v20)')
    stamp = CLIENT_DIR / 'node_modules' / '.package-lock.json'
    lock = CLIENT_DIR / 'package-lock.json'
    with open(CLIENT_DIR.parent.parent / '.gr-setup.lock', 'a') as guard:
        fcntl.flock(guard, fcntl.LOCK_EX)     # one npm ci at a time per checkout
        if not stamp.exists() or stamp.stat().st_mtime < lock.stat().st_mtime:
            r = subprocess.run([npm, 'ci', '--no-audit', '--no-fund', '--loglevel=error'],
                               cwd=CLIENT_DIR, capture_output=True, text=True, timeout=300)
            assert r.returncode == 0, f'npm ci failed:\n{r.stdout}\n{r.stderr}'
    return node


class Client:
    """One run of client.mjs (a subprocess) with a JSON plan; its JSON-lines events."""

    def __init__(self, node: str, plan: dict):
        self.proc = subprocess.Popen([node, str(CLIENT_DIR / 'client.mjs'), json.dumps(plan)],
                                     cwd=CLIENT_DIR, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)

    def result(self, timeout_s: float = 60.0) -> list[dict]:
        out, err = self.proc.communicate(timeout=timeout_s)
        assert self.proc.returncode == 0, f'client failed ({self.proc.returncode}):\n{err}'
        return [json.loads(line) for line in out.splitlines() if line.startswith('{')]


def events(evs: list[dict], kind: str) -> list[dict]:
    return [e for e in evs if e['event'] == kind]


def messages(evs: list[dict], topic: str) -> list[dict]:
    return [e['msg'] for e in evs if e['event'] == 'message' and e['topic'] == topic]


_GRAPHS: list = []


@pytest.fixture(autouse=True)
def _no_graph_left():
    """A test that failed before stopping its graph leaves no process running."""
    yield
    for g in _GRAPHS:
        g.kill()
    _GRAPHS.clear()


class Graph:
    """`gr-bringup sim --foxglove ...` (or any CLI module) in its own process on a domain."""

    def __init__(self, domain_id: int, log: Path, module: str, args: list[str]):
        _GRAPHS.append(self)
        self.log = log
        self._f = open(log, 'wb')
        self.proc = subprocess.Popen([sys.executable, '-m', module, *args],
                                     env=ros_env(domain_id), stdout=self._f,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True)

    def text(self) -> str:
        if not self._f.closed:
            self._f.flush()
        return self.log.read_text(errors='replace')

    def port(self, timeout_s: float = 60.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = PORT_RE.search(self.text())
            if m:
                return int(m.group(1))
            assert self.proc.poll() is None, f'exited early:\n{self.text()[-3000:]}'
            time.sleep(0.1)
        raise AssertionError(f'no Foxglove server line within {timeout_s} s:\n{self.text()}')

    def stop(self, timeout_s: float = 60.0) -> int:
        """Ctrl-C once the clients are done (exit code): the graph runs as long as the test
        needs, however long the server process took to start on a busy machine."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, 9)
            self.proc.wait(timeout=10)

    def wait(self, timeout_s: float = 90.0) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, 9)
                self.proc.wait(timeout=10)
            self._f.close()


def bringup(domain_id: int, tmp: Path, *extra: str, duration_s: float = 90.0,
            rtf: float = 2.0) -> Graph:
    """The graph runs until the test stops it (Graph.stop), at most duration_s wall."""
    return Graph(domain_id, tmp / 'bringup.log', 'gr_bringup.cli.bringup',
                 ['sim', '--spacetime', 'schwarzschild_isotropic', '--foxglove',
                  '--foxglove-port', '0', '--real-time-factor', str(rtf),
                  '--duration-s', str(duration_s), *START, *extra])


def bag_odom(bag_dir: Path) -> dict[tuple[int, int], tuple[float, float]]:
    """(stamp sec, nanosec) → (x, y) of every recorded state/odom, by mcap-ros2-support."""
    out = {}
    for path in sorted(bag_dir.glob('*.mcap')):
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[f'{NS}/state/odom']):
                p = msg.pose.pose.position
                out[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = (p.x, p.y)
    return out


def _installed_msg(type_name: str) -> str:
    pkg, _, name = type_name.split('/')
    for prefix in os.environ.get('AMENT_PREFIX_PATH', sys.prefix).split(os.pathsep):
        p = Path(prefix) / 'share' / pkg / 'msg' / f'{name}.msg'
        if p.is_file():
            return p.read_text()
    raise AssertionError(f'{type_name} not installed')


@pytest.fixture(scope='module')
def sim_run(node_client, tmp_path_factory):
    """One recorded sim with the server; a client watches it for 6 s (publishing off)."""
    lease = DomainLease()
    tmp = tmp_path_factory.mktemp('foxglove_sim')
    g = None
    try:
        g = bringup(lease.domain_id, tmp, '--record', '--record-dir', str(tmp / 'bags'))
        port = g.port()
        time.sleep(2.0)   # discovery: every topic advertised
        evs = Client(node_client, {
            'url': f'ws://127.0.0.1:{port}', 'duration_s': 6,
            'subscribe': [f'{NS}/state/odom', f'{NS}/viz/markers', f'{NS}/spacetime', '/clock',
                          '/diagnostics'],
            'dump': [f'{NS}/state/odom', f'{NS}/viz/markers', f'{NS}/spacetime',
                     '/diagnostics'],
            'get_parameters': [],
            'set_parameters': [{'name': f'{NS}/controller.r_soft_m', 'value': 0.95},
                               {'name': f'{NS}/controller.control_rate_hz', 'value': -5.0}],
            # a new spacetime, through the controller's validation: the markers are re-sent
            'set_parameters_at': [{'at_s': 3.5, 'parameters': [
                {'name': f'{NS}/controller.spacetime', 'value': 'flat'}]}],
            'publish': [{'topic': f'{NS}/estop', 'schemaName': 'std_msgs/msg/Bool',
                         'message': {'data': True}}],
        }).result()
        code = g.stop()
        assert code == 0, g.text()[-3000:]
        bags = sorted((tmp / 'bags').glob('rosbag2_*'))
        assert bags, f'no bag recorded:\n{g.text()[-2000:]}'
        yield {'events': evs, 'bag': bags[0], 'log': g.text(), 'domain_id': lease.domain_id,
               'tmp': tmp}
    finally:
        if g is not None:
            g.kill()
        lease.release()


def test_client_sees_every_topic_as_cdr_with_ros2msg_schemas(sim_run):
    evs = sim_run['events']
    info = events(evs, 'serverInfo')[0]
    assert 'time' in info['capabilities'] and 'parameters' in info['capabilities']
    assert 'clientPublish' not in info['capabilities']   # off unless asked for
    chans = {c['topic']: c for e in events(evs, 'advertise') for c in e['channels']}
    expected = {f'{NS}/mocap/pose': 'geometry_msgs/msg/PoseStamped',
                f'{NS}/state/odom': 'nav_msgs/msg/Odometry',
                f'{NS}/cmd_vel': 'geometry_msgs/msg/TwistStamped',
                f'{NS}/spacetime': 'std_msgs/msg/String',
                f'{NS}/sim/ground_truth': 'nav_msgs/msg/Odometry',
                f'{NS}/viz/markers': 'visualization_msgs/msg/MarkerArray',
                '/clock': 'rosgraph_msgs/msg/Clock',
                '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    for topic, type_name in expected.items():
        assert topic in chans, f'{topic} not advertised; got {sorted(chans)}'
        c = chans[topic]
        assert (c['encoding'], c['schemaEncoding'], c['schemaName']) == \
            ('cdr', 'ros2msg', type_name)
        # the root definition verbatim, then its dependencies as rosbag2/foxglove_bridge do
        assert c['schema'].startswith(_installed_msg(type_name))
    assert '\nMSG: geometry_msgs/PoseWithCovariance\n' in chans[f'{NS}/state/odom']['schema']
    assert not events(evs, 'error'), events(evs, 'error')


def test_client_decodes_odom_and_positions_match_the_recorded_bag(sim_run):
    got = messages(sim_run['events'], f'{NS}/state/odom')
    assert len(got) > 50, f'only {len(got)} state/odom messages decoded'
    bag = bag_odom(sim_run['bag'])
    matched = 0
    for m in got:
        key = (m['header']['stamp']['sec'], m['header']['stamp']['nanosec'])
        if key not in bag:
            continue
        p = m['pose']['pose']['position']
        assert (p['x'], p['y']) == bag[key]    # the same CDR bytes: bit-identical doubles
        matched += 1
    assert matched >= 0.95 * len(got), f'{matched} of {len(got)} stamps found in the bag'
    r = [math.hypot(m['pose']['pose']['position']['x'], m['pose']['pose']['position']['y'])
         for m in got]
    assert 0.1 < min(r) and max(r) < 1.1     # the orbit, not zeros


def _by_ns(array: dict) -> dict:
    out = {}
    for m in array['markers']:
        out.setdefault(m['ns'], []).append(m)
    return out


def test_latched_markers_draw_geodesic_membrane_and_band(sim_run):
    arrays = messages(sim_run['events'], f'{NS}/viz/markers')
    assert arrays, 'no viz/markers: the latched array must reach a late client'
    ms = arrays[0]['markers']
    by_ns = _by_ns(arrays[0])
    assert ms[0]['action'] == 3                        # DELETEALL, then the new drawing
    assert by_ns['membrane'][0]['type'] == 11 and by_ns['membrane'][0]['points'] > 100
    assert all(m['frame_id'] == 'membrane' for m in ms)
    geo = by_ns['geodesic'][0]
    assert geo['type'] == 4 and geo['points'] > 100
    first = geo['first']     # starts where the run started (0.3 m, 0)
    assert math.hypot(first['x'] - 0.3, first['y']) < 0.02
    assert len(by_ns['band']) >= 1
    assert messages(sim_run['events'], f'{NS}/spacetime'), 'latched spacetime not re-sent'


def test_markers_are_redrawn_when_the_spacetime_changes(sim_run):
    vals = {e['id']: {p['name']: p.get('value') for p in e['parameters']}
            for e in events(sim_run['events'], 'parameterValues') if e['id']}
    assert vals['set_at0'][f'{NS}/controller.spacetime'] == 'flat'
    arrays = messages(sim_run['events'], f'{NS}/viz/markers')
    # schwarzschild_isotropic: a short band near the centre; flat: one realizable band [0, r_max]
    first, last = _by_ns(arrays[0]), _by_ns(arrays[-1])
    assert len(first['band']) > 1 and len(last['band']) == 1
    assert last['band'][0]['first']['x'] == 0.0
    geo = last['geodesic'][0]['first']       # the new geodesic starts where the robot was
    assert math.hypot(geo['x'] - 0.3, geo['y']) > 0.01
    spacetimes = [json.loads(m['data'])['name'] for m in messages(sim_run['events'],
                                                                  f'{NS}/spacetime')]
    assert spacetimes[0] == 'schwarzschild_isotropic' and spacetimes[-1] == 'flat'


def test_parameters_read_and_set_through_the_nodes_validation(sim_run):
    vals = {e['id']: {p['name']: p.get('value') for p in e['parameters']}
            for e in events(sim_run['events'], 'parameterValues') if e['id']}
    assert vals['get1'][f'{NS}/controller.spacetime'] == 'schwarzschild_isotropic'
    assert vals['get1'][f'{NS}/plant.real_time_factor'] == 2.0
    assert vals['set1'][f'{NS}/controller.r_soft_m'] == 0.95          # accepted
    assert vals['set1'][f'{NS}/controller.control_rate_hz'] == 100.0  # rejected: unchanged
    assert 'control_rate_hz' in sim_run['log'] and 'rejected' in sim_run['log']


def test_clock_time_and_diagnostics_are_served(sim_run):
    summary = events(sim_run['events'], 'summary')[0]
    assert summary['counts'].get('__time', 0) > 20      # server time broadcasts
    assert summary['counts'].get('/clock', 0) > 20
    diags = messages(sim_run['events'], '/diagnostics')
    assert any(s['name'] == 'controller' for d in diags for s in d['status'])


def test_client_cannot_publish_unless_asked_for(sim_run):
    # the client tried to publish an e-stop; with publishing off the robot kept driving
    assert 'e-stop engaged' not in sim_run['log']
    assert 'a client publishes to' not in sim_run['log']


def test_bag_play_serves_the_replay_with_the_same_positions(sim_run, node_client):
    lease = DomainLease()
    try:
        g = Graph(lease.domain_id, sim_run['tmp'] / 'play.log', 'gr_recording.cli.bag',
                  ['play', str(sim_run['bag']), '--foxglove', '--foxglove-port', '0',
                   '--delay', '4', '--rate', '2'])
        port = g.port(timeout_s=30.0)
        evs = Client(node_client, {'url': f'ws://127.0.0.1:{port}', 'duration_s': 8,
                                   'subscribe': [f'{NS}/state/odom'],
                                   'dump': [f'{NS}/state/odom']}).result()
        assert g.wait(60.0) == 0, g.text()[-3000:]
    finally:
        lease.release()
    got = messages(evs, f'{NS}/state/odom')
    assert len(got) > 50, f'{len(got)} replayed state/odom messages:\n{g.text()[-2000:]}'
    bag = bag_odom(sim_run['bag'])
    for m in got:
        key = (m['header']['stamp']['sec'], m['header']['stamp']['nanosec'])
        p = m['pose']['pose']['position']
        assert bag[key] == (p['x'], p['y'])


def _garbage_connections(port: int) -> None:
    """A client that connects and leaves, one that sends garbage instead of a handshake, and
    one that completes no frame."""
    for payload in (b'', b'\x00\xffgarbage\r\n\r\n', b'GET / HTTP/1.1\r\nHost: x\r\n'
                    b'Upgrade: websocket\r\nConnection: Upgrade\r\n'
                    b'Sec-WebSocket-Key: AAAAAAAAAAAAAAAAAAAAAA==\r\n'
                    b'Sec-WebSocket-Version: 13\r\n'
                    b'Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n\x82\xff\x00'):
        with socket.create_connection(('127.0.0.1', port), timeout=2.0) as s:
            if payload:
                s.sendall(payload)
            time.sleep(0.1)


def _estop_reaches_a_volatile_publisher(domain_id: int) -> bool:
    """Whether the controller has an estop subscription a volatile publisher matches (issue 10;
    before it, the controller subscribes transient local only)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = rclpy.create_node('estop_qos_probe', context=ctx)
        deadline = time.monotonic() + 5.0
        infos = []
        while time.monotonic() < deadline and not infos:
            infos = node.get_subscriptions_info_by_topic(f'{NS}/estop')
            time.sleep(0.1)
        node.destroy_node()
        return any(i.qos_profile.durability == DurabilityPolicy.VOLATILE for i in infos)
    finally:
        rclpy.try_shutdown(context=ctx)


def test_estop_from_a_client_stops_the_robot_and_garbage_changes_nothing(
        ros_domain_id, node_client, tmp_path):
    g = bringup(ros_domain_id, tmp_path, '--foxglove-client-publish')
    port = g.port()
    time.sleep(2.0)
    volatile_ok = _estop_reaches_a_volatile_publisher(ros_domain_id)
    _garbage_connections(port)
    evs = Client(node_client, {
        'url': f'ws://127.0.0.1:{port}', 'duration_s': 7,
        'subscribe': [f'{NS}/cmd_vel', '/diagnostics'],
        'dump': [f'{NS}/cmd_vel', '/diagnostics'],
        'publish': [
            # garbage CDR on a Bool channel, and a type nobody has: dropped, counted
            {'topic': f'{NS}/estop', 'schemaName': 'std_msgs/msg/Bool', 'garbage': True,
             'at_s': 0.5},
            {'topic': f'{NS}/nothing', 'schemaName': 'nope_msgs/msg/Nope', 'garbage': True,
             'at_s': 0.5},
            {'topic': f'{NS}/estop', 'schemaName': 'std_msgs/msg/Bool',
             'message': {'data': True}, 'at_s': 3.0, 'repeat': 3}],
    }).result()
    assert g.stop() == 0, g.text()[-3000:]
    log = g.text()
    published = [e for e in events(evs, 'published') if not e['garbage']]
    assert published, evs[-3:]
    t_estop = published[0]['server_time'] * 1e-9      # sim time of the publish (server clock)
    cmds = [(m['header']['stamp']['sec'] + 1e-9 * m['header']['stamp']['nanosec'],
             m['twist']['linear']['x']) for m in messages(evs, f'{NS}/cmd_vel')]
    before = [v for t, v in cmds if t < t_estop - 0.2]
    # driving: the prescribed v(r) of the spacetime at the start radius (~0.05 m/s here), not 0
    assert before and max(before) > 0.02, 'the robot did not drive before the e-stop'
    assert 'client message dropped' in log, 'garbage CDR was not dropped and counted'
    assert 'client advertise dropped' in log, 'an unknown type was not refused'
    # the garbage changed nothing: commands kept flowing at the control rate until the e-stop
    stamps = sorted(t for t, _ in cmds if t < t_estop - 0.2)
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert max(gaps) < 0.1, f'command gap {max(gaps):.3f} s during garbage'
    after = [v for t, v in cmds if t > t_estop + 1.0]
    assert after, 'no commands after the e-stop'
    if not volatile_ok and 'e-stop engaged' not in log:
        pytest.xfail('the controller subscribes estop transient-local only (issue 10 not merged):'
                     ' the volatile publisher of a Foxglove client (as of foxglove_bridge) cannot'
                     ' reach it')
    assert 'e-stop engaged' in log
    assert max(abs(v) for v in after) == 0.0, 'the robot still drives after the client e-stop'
    diags = [s for d in messages(evs, '/diagnostics') for s in d['status']
             if s['name'] == 'controller']
    assert any('e-stop' in s['message'] for s in diags)


def test_stalled_client_loses_its_own_messages_and_never_slows_the_graph(
        ros_domain_id, node_client, tmp_path):
    # every message (no per-topic rate limit): the most a client can be sent
    g = bringup(ros_domain_id, tmp_path, '--foxglove-max-rate-hz', '0', rtf=4.0)
    port = g.port()
    time.sleep(2.0)
    url = f'ws://127.0.0.1:{port}'
    # stops reading at 1 s (while it keeps re-subscribing the ~180 kB latched markers, which the
    # server re-sends), reads again at 11 s: the kernel buffers and its send queue overflow
    stalled = Client(node_client, {'url': url, 'subscribe': '*', 'duration_s': 13,
                                   'stall_after_s': 1.0, 'resume_after_s': 11.0,
                                   'flood': {'topic': f'{NS}/viz/markers', 'every_s': 0.1}})
    healthy = Client(node_client, {'url': url, 'duration_s': 13, 'subscribe': ['/clock'],
                                   'dump': ['/clock']})
    evs = healthy.result()
    stalled_evs = stalled.result()
    assert g.stop() == 0, g.text()[-3000:]
    t_stall = events(stalled_evs, 'stalled')[0]['wall_ms'] * 1e-3
    t_resume = events(stalled_evs, 'resumed')[0]['wall_ms'] * 1e-3
    assert t_resume - t_stall > 8.0
    rx = [(e['wall_ms'] * 1e-3, e['msg']['clock']['sec'] + 1e-9 * e['msg']['clock']['nanosec'])
          for e in evs if e['event'] == 'message' and e['topic'] == '/clock']
    clock = [c for _, c in rx]
    assert len(clock) > 100, f'healthy client got {len(clock)} /clock messages'
    # the sim kept its pace during the whole stall (a blocked graph stops the lockstep sim
    # clock itself): the healthy client never waited long for a tick, and the sim advanced
    # during the stall at a rate comparable to the rest of the run (bounds a busy CPU keeps)
    gaps = [b[0] - a[0] for a, b in zip(rx, rx[1:])]
    assert max(gaps) < 3.0, f'healthy client waited {max(gaps):.1f} s for a /clock tick'
    inside = [(w, c) for w, c in rx if t_stall + 1.0 <= w <= t_resume]
    outside = [(w, c) for w, c in rx if w < t_stall or w > t_resume]
    rate_in = (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])
    rate_all = (rx[-1][1] - rx[0][1]) / (rx[-1][0] - rx[0][0])
    assert rate_in > 0.3 * rate_all, (rate_in, rate_all, len(outside))
    # the stalled client lost (its own) messages, the healthy one got them in order, once
    got = events(stalled_evs, 'summary')[0]['counts'].get('/clock', 0)
    assert got < 0.9 * len(clock), f'stalled client got {got} of {len(clock)} /clock'
    ticks = [round(c * 1e3) for c in clock]
    assert len(set(ticks)) == len(ticks) and ticks == sorted(ticks)


LAYOUT = HERE.parent / 'config' / 'foxglove' / 'gr_robot.json'
PANEL_TYPES = {'3D', 'Plot', 'RawMessages', 'DiagnosticSummary', 'Parameters', 'Publish'}


def _layout_leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {'first', 'second', 'direction', 'splitPercentage'}, node
    assert node['direction'] in ('row', 'column')
    return _layout_leaves(node['first']) + _layout_leaves(node['second'])


def _layout_paths(layout: dict) -> list[str]:
    """Every message path (topic + fields) a panel of the layout reads."""
    c = layout['configById']
    paths = [p['value'] for k, v in c.items() if k.startswith('Plot!') for p in v['paths']]
    paths += [v['topicPath'] for k, v in c.items() if k.startswith('RawMessages!')]
    paths += [t for k, v in c.items() if k.startswith('3D!') for t in v['topics']]
    paths += [v['topicToRender'] for k, v in c.items() if k.startswith('DiagnosticSummary!')]
    return paths


def _resolve(path: str) -> tuple[str, str]:
    """'/gr/state/odom.pose.pose.position.x' → (topic, type of that field), through the
    installed message classes (a path the app could not resolve fails here)."""
    import importlib
    from gr_bringup.core.graph import TOPICS
    topic, *fields = path.split('.')
    types = {f'{NS}/{t}' if not t.startswith('/') else t: ty.split(' ')[0]
             for t, ty, _a, _b in TOPICS}
    assert topic in types, f'{topic} is not a topic of the graph'
    pkg, name = types[topic].split('/')
    cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
    ftype = f'{pkg}/{name}'
    for f in fields:
        fields_of = cls.get_fields_and_field_types()
        assert f in fields_of, f'{path}: no field {f} in {cls.__name__}'
        ftype = fields_of[f]
        if '/' in ftype:
            p2, n2 = ftype.split('/')
            cls = getattr(importlib.import_module(f'{p2}.msg'), n2)
    return topic, ftype


def test_layout_is_a_valid_foxglove_layout_of_our_topics():
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) >= {'configById', 'layout', 'globalVariables', 'userNodes'}
    leaves = _layout_leaves(layout['layout'])
    assert sorted(leaves) == sorted(layout['configById']), 'panels and mosaic leaves differ'
    assert {k.split('!')[0] for k in leaves} <= PANEL_TYPES
    for path in _layout_paths(layout):
        _resolve(path)
    three_d = layout['configById']['3D!membrane']
    assert three_d['followTf'] == 'membrane'            # the frame of the markers and odometry
    assert three_d['topics'][f'{NS}/viz/markers']['visible']
    for k, v in layout['configById'].items():
        if k.startswith('Plot!'):      # every plotted type has a header: plot by its stamp
            assert all(p['timestampMethod'] == 'headerStamp' for p in v['paths'])
    pub = layout['configById']['Publish!estop']
    assert (pub['topicName'], pub['datatype']) == (f'{NS}/estop', 'std_msgs/msg/Bool')
    assert json.loads(pub['value']) == {'data': True}


def test_every_topic_of_the_layout_is_served(sim_run):
    chans = {c['topic']: c for e in events(sim_run['events'], 'advertise')
             for c in e['channels']}
    layout = json.loads(LAYOUT.read_text())
    for path in _layout_paths(layout):
        topic = path.split('.')[0]
        assert topic in chans, f'the layout shows {topic}; the server does not serve it'


def test_standalone_server_serves_parameters_of_other_processes(node_process, node_client):
    ctrl = node_process('gr_robot_control.nodes.controller',
                        ros_args=['-r', '__ns:=/gr', '-p', 'spacetime:=flat'])
    server = node_process('gr_live_view.nodes.foxglove_server',
                          ros_args=['-r', '__ns:=/gr', '-p', 'port:=0'])
    deadline = time.monotonic() + 30.0
    while not PORT_RE.search(server.stderr() + server.stdout()):
        assert time.monotonic() < deadline and server.alive(), server.describe()
        time.sleep(0.1)
    port = int(PORT_RE.search(server.stderr() + server.stdout()).group(1))
    while 'controller: spacetime' not in ctrl.stderr() + ctrl.stdout():
        assert time.monotonic() < deadline and ctrl.alive(), ctrl.describe()
        time.sleep(0.1)
    time.sleep(3.0)        # the server discovers the controller's parameter services
    plan = {'url': f'ws://127.0.0.1:{port}', 'duration_s': 4,
            'get_parameters': [f'{NS}/controller.spacetime', f'{NS}/controller.r_soft_m'],
            'set_parameters': [{'name': f'{NS}/controller.r_soft_m', 'value': 0.9},
                               {'name': f'{NS}/controller.control_rate_hz', 'value': -5.0}]}
    evs = Client(node_client, plan).result()
    vals = {e['id']: {p['name']: p.get('value') for p in e['parameters']}
            for e in events(evs, 'parameterValues') if e['id']}
    assert vals['get1'] == {f'{NS}/controller.spacetime': 'flat',
                            f'{NS}/controller.r_soft_m': 1.0}
    assert vals['set1'] == {f'{NS}/controller.r_soft_m': 0.9,            # accepted
                            f'{NS}/controller.control_rate_hz': 100.0}   # rejected by the node
    assert ctrl.alive()
