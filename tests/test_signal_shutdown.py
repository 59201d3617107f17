"""Every node executable, gr-bringup and gr-demo end with exit code 0, no traceback, within 2 s,
on each signal pattern a lab sends; every recorder finishes its bag.

Per pattern, real console-script processes, each in its own process group as launch starts
them: the seven node executables of both graphs (plant, state, tilt_filter, controller,
recorder, natnet_emulator serving 127.0.0.1 and natnet_bridge reading it) on the test's domain,
`gr-bringup sim --record` and `gr-demo --record` on domains of their own (each runs its own
plant and /clock). The test process publishes a counter the recorder records. Then the pattern
goes to every process at once; `timeout_int` is real GNU `timeout -s INT` around each command
(its child first, then its whole group), expired by the SIGALRM of its own timer. Shutdown
time = the first signal to the exit seen (polled every 5 ms). Bags are read back by rosbags.
"""
from __future__ import annotations

import json
import re
import socket
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from process_support import apply_pattern, bag_report, gr_command, PATTERNS, Proc, script
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import DomainLease, wait_for
from std_msgs.msg import Int64

SHUTDOWN_BOUND_S = 2.0
TIMEOUT_S = 600.0           # GNU timeout's duration (expired early by SIGALRM)
COUNTER_HZ = 100.0
RESULTS: dict[str, dict[str, float]] = {}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _node_commands(tmp_path, port: int) -> dict[str, list[str]]:
    ns = ['-r', '__ns:=/n']
    return {
        'plant': script('gr_membrane_model', 'plant') + [
            '--ros-args', *ns, '-p', 'mocap_rate_hz:=50.0', '-p', 'imu_rate_hz:=50.0',
            '-p', 'ground_truth_rate_hz:=50.0'],
        'state': script('gr_tracking_bridge', 'state') + ['--ros-args', *ns],
        'tilt_filter': script('gr_tracking_bridge', 'tilt_filter') + ['--ros-args', *ns],
        'controller': script('gr_robot_control', 'controller') + [
            '--ros-args', *ns, '-p', 'spacetime:=flat', '-p', 'control_rate_hz:=50.0',
            '-p', 'estop_settle_s:=0.0'],
        'recorder': script('gr_recording', 'recorder') + [
            '--ros-args', *ns, '-p', f'output_dir:={tmp_path / "rec"}', '-p', 'bag_name:=bag',
            '-p', 'flush_period_s:=0.5'],
        'natnet_emulator': script('gr_tracking_bridge', 'natnet_emulator') + [
            '--ros-args', *ns, '-p', 'bind_address:=127.0.0.1', '-p', f'command_port:={port}',
            '-p', 'transport:=unicast', '-p', 'rate_hz:=60.0'],
        'natnet_bridge': script('gr_tracking_bridge', 'natnet_bridge') + [
            '--ros-args', *ns, '-p', 'server_address:=127.0.0.1',
            '-p', 'local_interface:=127.0.0.1', '-p', 'transport:=unicast',
            '-p', f'command_port:={port}', '-p', 'keepalive_s:=0.2'],
    }


def _check_finished_bag(bag_dir, proc: Proc) -> dict:
    assert (bag_dir / 'metadata.yaml').is_file(), f'{bag_dir}: no metadata.yaml\n' + \
        proc.describe()
    assert not (bag_dir / '.recording.lock').exists(), f'{bag_dir}: lock left behind'
    rep = bag_report(bag_dir)
    total = sum(rep['topics'].values())
    assert total == rep['metadata']['rosbag2_bagfile_information']['message_count'] > 0
    closed = re.search(r'closed \S+: (\d+) messages received, (\d+) written, (\d+) dropped',
                       proc.stderr() + proc.stdout())
    assert closed, proc.describe()
    received, written, dropped = map(int, closed.groups())
    assert received == written == total and dropped == 0, closed.group(0)
    return rep


# 'sigint' alone is the first half of 'sigint_then_sigterm' (SIGTERM only if the process still
# runs 5 s later, and every process must be gone within 2 s): the same signals, one run less
@pytest.mark.slow
@pytest.mark.parametrize('pattern', [p for p in PATTERNS if p != 'sigint'])
def test_every_executable_exits_0_without_traceback_within_2_s_and_bags_finish(
        pattern, ros_graph, ros_domain_id, tmp_path):
    logs = tmp_path / 'logs'
    timeout_s = TIMEOUT_S if pattern == 'timeout_int' else None
    leases = [DomainLease(), DomainLease()]
    procs: dict[str, Proc] = {}
    sent: list[tuple[int, float]] = []
    try:
        port = _free_udp_port()
        for name, cmd in _node_commands(tmp_path, port).items():
            procs[name] = Proc(cmd, ros_domain_id, logs, name, timeout_s=timeout_s)
        procs['gr-bringup'] = Proc(gr_command('gr-bringup') + [
            'sim', '--spacetime', 'flat', '--record', '--record-dir', str(tmp_path / 'bringup'),
            '--plant', 'mocap_rate_hz=50.0', 'imu_rate_hz=0.0'],
            leases[0].domain_id, logs, 'gr-bringup', timeout_s=timeout_s)
        procs['gr-demo'] = Proc(gr_command('gr-demo') + [
            '--out', str(tmp_path / 'demo'), '--orbits', '1', '--real-time-factor', '2',
            '--record'], leases[1].domain_id, logs, 'gr-demo', timeout_s=timeout_s)
        # the counter the recorder must record, every message of it up to the signal
        node = ros_graph.create_node('counter', namespace='/n')
        pub = node.create_publisher(Int64, 'counter',
                                    QoSProfile(depth=1000,
                                               reliability=ReliabilityPolicy.RELIABLE))
        diags: set[str] = set()
        node.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: diags.update(s.name for s in m.status), 100)
        # the standalone controller commands once it has state (no e-stop settle hold here,
        # estop_settle_s 0): wait for it to command
        cmd_vel_seen: list[float] = []
        node.create_subscription(TwistStamped, 'cmd_vel',
                                 lambda _m: cmd_vel_seen.append(time.monotonic()), 10)

        def tick():
            sent.append((len(sent), time.monotonic()))
            pub.publish(Int64(data=sent[-1][0]))
        node.create_timer(1.0 / COUNTER_HZ, tick)
        # ready: every node spins (its QoS watch reports), the recorder records the counter,
        # gr-bringup spins, gr-demo's graph (with its recorder) runs
        want = {f'n/{n} qos' for n in _node_commands(tmp_path, port)}
        wait_for(lambda: want <= diags or any(not p.alive() for p in procs.values()), 60.0,
                 what=f'every node spinning (missing {want - diags})')
        wait_for(lambda: 'recording /n/counter' in procs['recorder'].stderr(), 20.0,
                 what='the counter recorded')
        wait_for(lambda: 'gr-bringup sim:' in procs['gr-bringup'].stdout(), 30.0,
                 what='gr-bringup running')
        wait_for(lambda: 'recording to' in procs['gr-demo'].stderr() or
                 not procs['gr-demo'].alive(), 60.0, what='gr-demo running')
        wait_for(lambda: cmd_vel_seen or not procs['controller'].alive(), 30.0,
                 what='the controller commanding')
        # the recorder finds topics by polling the graph: wait until it records every topic
        # the bag is checked for below (a loaded CI run signalled before it had cmd_vel)
        wait_for(lambda: all(f'recording /n/{t} ' in procs['recorder'].stderr() for t in (
            'mocap/pose', 'state/odom', 'cmd_vel', 'spacetime')), 30.0,
            what='the recorder recording every topic the bag is checked for')
        time.sleep(1.0)      # let the demo's graph spin, the counter reach the bag
        crashed = [p.describe() for p in procs.values() if not p.alive()]
        assert not crashed, crashed
        # the pattern, to every process at once
        firsts: dict[str, float] = {}
        threads = [threading.Thread(target=lambda n=n, p=p: firsts.__setitem__(
            n, apply_pattern(p, pattern))) for n, p in procs.items()]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30.0)
        first_signal = min(firsts.values())
        for p in procs.values():
            p.wait_exit(15.0)
        times = {}
        problems = []
        for name, p in procs.items():
            code = p.proc.poll()
            err = p.stderr()
            if code is None:
                problems.append(f'{name} still running 15 s after {pattern}')
                continue
            times[name] = round(p.exited_s - firsts[name], 3)
            if code != 0:
                problems.append(f'{name} exited {code}\n{p.describe()}')
            if 'Traceback' in err or 'KeyboardInterrupt' in err:
                problems.append(f'{name} printed a traceback\n{p.describe()}')
            if times[name] > SHUTDOWN_BOUND_S:
                problems.append(f'{name} took {times[name]} s to exit')
        RESULTS[pattern] = times
        print(f'\nshutdown time [s] on {pattern}: {json.dumps(times)}')
        assert not problems, '\n'.join(problems)
        # the recorder node's bag: every counter message up to the signal, in order, no gap
        rep = _check_finished_bag(tmp_path / 'rec' / 'bag', procs['recorder'])
        got = [m.data for m in rep['decoded']['/n/counter']]
        # (from the first one after the recorder subscribed)
        assert got and got == list(range(got[0], got[0] + len(got))), \
            f'counter messages missing or out of order: {got[:3]}...{got[-3:]}, {len(got)}'
        before = [i for i, t in sent if t < first_signal - 0.3]
        assert before and got[-1] >= before[-1], (len(before), got[-1])
        for key in ('/n/mocap/pose', '/n/state/odom', '/n/cmd_vel', '/n/spacetime'):
            assert rep['topics'].get(key, 0) > 0, (key, rep['topics'])
        bags = list((tmp_path / 'bringup').glob('rosbag2_*'))
        assert len(bags) == 1, bags
        _check_finished_bag(bags[0], procs['gr-bringup'])
        bags = list((tmp_path / 'demo').glob('rosbag2_*'))
        assert len(bags) == 1, bags
        _check_finished_bag(bags[0], procs['gr-demo'])
    finally:
        for p in procs.values():
            p.stop(timeout_s=5.0)
        for lease in leases:
            lease.release()
