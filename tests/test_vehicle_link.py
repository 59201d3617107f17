"""vehicle_link against the emulated vehicle (the real firmware modules on the plant's physics)
over real loopback UDP and a real pty serial pair, with real DDS: commands reach the wheels,
imu/data is stamped at capture, and every safety path stops the motors."""
import csv
import json
import math
import signal
import socket
import statistics
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from gr_robot_control.core import vehicle_link as vl
from gr_robot_control.core.vehicle_emulator import EmulatedVehicle
from gr_robot_control.nodes.vehicle_link import VehicleLink
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from sensor_msgs.msg import BatteryState, Imu, JointState
from std_msgs.msg import Bool

CMD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def free_port(address='127.0.0.1') -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((address, 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def emulators():
    started = []

    def make(**kwargs):
        emu = EmulatedVehicle(port=0, **kwargs)
        started.append(emu)
        return emu.start()
    yield make
    for emu in started:
        emu.stop()


def link_params(emu, **extra):
    if emu.transport == 'serial':
        p = {'transport': 'serial', 'serial_port': emu.pty_path}
    else:
        p = {'vehicle_port': emu.address[1], 'local_port': 0}
    p.update(extra)
    return [Parameter(k, value=v) for k, v in p.items()]


class Probe:
    """cmd_vel publisher and subscribers to everything vehicle_link publishes."""

    def __init__(self, graph):
        self.node = graph.create_node('vl_probe', namespace='/gr')
        self.imu, self.joints, self.odom, self.battery, self.diag = [], [], [], [], []
        n = self.node
        n.create_subscription(Imu, 'imu/data', self.imu.append, qos_profile_sensor_data)
        n.create_subscription(JointState, 'joint_states', self.joints.append, 10)
        n.create_subscription(Odometry, 'wheel/odom', self.odom.append, 10)
        n.create_subscription(BatteryState, 'battery', self.battery.append, 10)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.pub = n.create_publisher(TwistStamped, 'cmd_vel', CMD_QOS)
        self.v_mps = 0.0
        self.timer = n.create_timer(0.02, self._send)

    def _on_diag(self, msg):
        self.diag += [s for s in msg.status if s.name == 'vehicle_link']

    def _send(self):
        m = TwistStamped()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.twist.linear.x = self.v_mps
        self.pub.publish(m)


def start_link(ros_graph, emu, **params):
    node = ros_graph.add_node(VehicleLink(context=ros_graph.context, namespace='/gr',
                                          parameter_overrides=link_params(emu, **params)))
    ros_graph.wait_for(lambda: node.session.connected, 15.0, 'the handshake')
    return node


def wheels(emu):
    return emu.wheel_speeds_radps()


@pytest.mark.parametrize('transport', ['udp', 'serial'])
def test_udp_and_serial_links_behave_the_same(ros_graph, emulators, transport):
    emu = emulators(transport=transport)
    probe = Probe(ros_graph)
    node = start_link(ros_graph, emu)
    ident = node.session.identity
    assert (ident.name, ident.imu_model, ident.watchdog_ms) == ('lab_vehicle', 1, 200)
    probe.v_mps = 0.16                                  # 10 rad/s on 16 mm wheels
    ros_graph.wait_for(lambda: min(wheels(emu)) > 9.5, 10.0, 'the wheels at 10 rad/s')
    ros_graph.wait_for(lambda: probe.joints and probe.joints[-1].velocity[0] > 9.0
                       and probe.odom and probe.battery and len(probe.imu) > 100, 10.0,
                       'wheel state, odometry, battery and imu/data')
    assert max(wheels(emu)) < 11.0                       # settled, no runaway
    v_odom = statistics.mean(m.twist.twist.linear.x for m in probe.odom[-10:])
    assert v_odom == pytest.approx(0.16, abs=0.01)
    assert list(probe.joints[-1].name) == ['left_wheel_joint', 'right_wheel_joint']
    imu = probe.imu[-1]
    assert imu.linear_acceleration.z == pytest.approx(9.80665, abs=0.05)
    assert imu.linear_acceleration_covariance[0] == pytest.approx(0.05 ** 2)
    assert imu.orientation_covariance[0] == -1.0
    assert probe.battery[-1].voltage == pytest.approx(4.0, abs=0.01)
    # an e-stop from a volatile, best-effort publisher (ros2 topic pub, Foxglove) is obeyed
    estop = probe.node.create_publisher(
        Bool, 'estop', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    ros_graph.wait_for(lambda: estop.get_subscription_count() > 0, 5.0, 'e-stop discovery')
    estop.publish(Bool(data=True))
    ros_graph.wait_for(lambda: max(abs(w) for w in wheels(emu)) < 0.3, 5.0, 'the stop')
    assert node.gate.latched_reason == 'e-stop engaged'
    assert emu.vehicle.host_stop                          # the vehicle saw the STOP flag
    v = node.diagnostics_values()
    assert v['connected'] and v['bad_frames'] == 0 and v['lost'] == 0 or transport == 'udp'


def test_clock_offset_and_imu_stamps_under_5_ms_one_way_jitter(ros_graph, tmp_path):
    """The emulator in its own process (as the vehicle is its own computer), 5 ms of uniform
    one-way jitter on both directions and an 80 ppm crystal error."""
    capture = tmp_path / 'capture.csv'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'gr_robot_control.cli.vehicle_emulator', '--port', '0',
         '--drift-ppm', '80', '--jitter-ms', '5', '--capture-log', str(capture)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(proc.stdout.readline())
        c = ready['clock']

        def host_ns_of(t_us):
            return (c['boot_mono_ns'] + c['wall_minus_mono_ns']
                    + (t_us + c['boot_ticks_us']) * 1000 / (1.0 + c['drift']))
        probe = Probe(ros_graph)
        node = ros_graph.add_node(VehicleLink(
            context=ros_graph.context, namespace='/gr', parameter_overrides=[
                Parameter('vehicle_port', value=ready['udp'][1]),
                Parameter('local_port', value=0), Parameter('echo_rate_hz', value=20.0)]))
        ros_graph.wait_for(lambda: node.session.clock.synced, 15.0, 'clock sync')
        time.sleep(8.0)
        errors_ms = []
        for _ in range(5):
            # the latest IMU sample's vehicle stamp, mapped by the node vs the truth
            t_us, _ = node.imu_stamp_log[-1]
            with node.lock:
                est = node.session.clock.to_host_ns(t_us)
            errors_ms.append((est - host_ns_of(t_us)) * 1e-6)
            bound_ms = node.session.clock.half_width_ns * 1e-6
            time.sleep(0.2)
        # 1 ms whenever some echoes crossed without the machine's own delays; on a host so
        # loaded that none did (seen: 100+ ms RTTs at load 16), within the model's own bound
        assert max(abs(e) for e in errors_ms) < max(1.0, bound_ms + 0.5), (errors_ms, bound_ms)
        stamps = list(node.imu_stamp_log)[-600:]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(10.0)
    # every imu/data stamp against the instant the emulated chip was read
    with open(capture) as f:
        captured = {int(r['t_us']): int(r['host_ns']) for r in csv.DictReader(f)}
    pairs = [(stamp, captured[t_us]) for t_us, stamp in stamps if t_us in captured]
    assert len(pairs) > 300
    dev_ms = sorted(abs(a - b) * 1e-6 for a, b in pairs)
    assert dev_ms[int(0.99 * len(dev_ms))] < max(2.0, bound_ms + 1.0), (dev_ms[-5:], bound_ms)
    published = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in probe.imu}
    assert published & {s for _, s in stamps}             # those stamps went out


def test_link_loss_stops_the_motors_within_the_watchdog(ros_graph, emulators):
    emu = emulators()
    probe = Probe(ros_graph)
    start_link(ros_graph, emu, watchdog_ms=150)
    assert emu.vehicle.watchdog_us == 150_000               # the HELLO's request applied
    probe.v_mps = 0.16
    ros_graph.wait_for(lambda: min(wheels(emu)) > 9.0, 10.0, 'driving')
    trips = emu.vehicle.watchdog_trips
    emu.inbound.blocked = True                               # WiFi gone: nothing arrives
    ros_graph.wait_for(lambda: emu.vehicle.watchdog_trips > trips, 5.0, 'the watchdog')
    fw = emu.vehicle
    late_us = fw.last_trip_us - fw.sp_us                      # by the vehicle's own clock
    assert 150_000 < late_us <= 150_000 + 30_000
    assert emu.duty == [0.0, 0.0]
    ros_graph.wait_for(lambda: max(abs(w) for w in wheels(emu)) < 0.5, 2.0, 'wheels at rest')


def test_the_vehicle_stops_when_the_node_is_killed(ros_graph, emulators, node_process):
    emu = emulators()
    port = free_port()
    proc = node_process('gr_robot_control.nodes.vehicle_link', ros_args=[
        '-r', '__ns:=/gr', '-p', f'vehicle_port:={emu.address[1]}', '-p',
        f'local_port:={port}', '-p', 'watchdog_ms:=200'])
    probe = Probe(ros_graph)
    probe.v_mps = 0.16
    wait_for(lambda: min(wheels(emu)) > 9.0, 30.0, what='the node driving the vehicle')
    trips = emu.vehicle.watchdog_trips
    proc.kill()                                               # SIGKILL: no goodbye STOP
    wait_for(lambda: emu.vehicle.watchdog_trips > trips, 5.0, what='the watchdog')
    fw = emu.vehicle
    assert 200_000 < fw.last_trip_us - fw.sp_us <= 230_000
    wait_for(lambda: max(abs(w) for w in wheels(emu)) < 0.5, 2.0, what='wheels at rest')


def test_reconnects_after_a_vehicle_reboot(ros_graph, emulators):
    emu = emulators()
    probe = Probe(ros_graph)
    node = start_link(ros_graph, emu)
    probe.v_mps = 0.16
    ros_graph.wait_for(lambda: min(wheels(emu)) > 9.0, 10.0, 'driving')
    old = node.session.identity.boot_id
    emu.reboot()
    ros_graph.wait_for(lambda: node.session.stats.reboots == 1 and node.session.connected
                       and node.session.identity.boot_id != old, 10.0, 'the reconnection')
    n = len(probe.imu)
    ros_graph.wait_for(lambda: min(wheels(emu)) > 9.0 and len(probe.imu) > n + 100
                       and node.session.clock.synced, 10.0, 'driving and imu/data again')
    now_ns = time.time_ns()
    last = probe.imu[-1].header.stamp
    assert abs(last.sec * 1e9 + last.nanosec - now_ns) < 0.2e9   # new boot's clock mapped
    assert node.session.stats.connects >= 2      # (a loaded host may also lose it briefly)


def test_low_battery_stops_the_robot_and_says_so(ros_graph, emulators):
    emu = emulators()
    probe = Probe(ros_graph)
    node = start_link(ros_graph, emu)
    probe.v_mps = 0.16
    ros_graph.wait_for(lambda: min(wheels(emu)) > 9.0, 10.0, 'driving')
    emu.battery_v = 3.2                                   # below low_v 3.3, above critical
    ros_graph.wait_for(lambda: emu.vehicle.low_battery, 5.0, 'the vehicle low-battery stop')
    ros_graph.wait_for(lambda: max(abs(w) for w in wheels(emu)) < 0.5, 3.0, 'the stop')
    assert node.gate.latched_reason.startswith('battery low: 3.')
    ros_graph.wait_for(lambda: probe.battery and probe.battery[-1].voltage < 3.3
                       and probe.diag and probe.diag[-1].level == b'\x02', 5.0,
                       'battery and diagnostics ERROR')
    assert probe.diag[-1].message.startswith('battery low')
    time.sleep(0.3)                                       # commands keep coming: still stopped
    assert max(abs(w) for w in wheels(emu)) < 0.5


def test_a_second_sender_on_another_loopback_address_is_ignored(ros_graph, emulators):
    emu = emulators()
    probe = Probe(ros_graph)
    node = start_link(ros_graph, emu)
    port = node.transport.local[1]
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rogue.bind(('127.0.0.2', 0))
    try:
        fake = [vl.encode(vl.Identity(node.session.nonce, 0xBAD, 0, 'x', 'rogue', 1, 200,
                                      1.0, 0.1, 0.1, 1.0, 200, 3.3, 1), 1),
                vl.encode(vl.ImuBatch((vl.ImuSample(0, (99.0, 99.0, 99.0),
                                                    (9.0, 9.0, 9.0)),)), 2),
                vl.encode(vl.Telemetry(0, 0, 0, 0, 0, 0, 0, 2.0, 4, 0, 0, 0), 3)]
        for _ in range(20):
            for f in fake:
                rogue.sendto(f, ('127.0.0.1', port))
            # and toward the vehicle: a setpoint from a host it was not configured for
            rogue.sendto(vl.encode(vl.Setpoint(0, 0, 25.0, 25.0, 0), 4), emu.address)
            time.sleep(0.01)
        ros_graph.wait_for(lambda: node.transport.ignored >= 60, 5.0, 'the drops')
        time.sleep(0.2)
    finally:
        rogue.close()
    assert node.session.identity.boot_id == emu.vehicle.boot_id
    assert node.session.stats.reboots == 0 and not node.gate.latched_reason
    assert all(m.linear_acceleration.x < 50 for m in probe.imu)
    assert max(abs(w) for w in wheels(emu)) < 0.5             # the vehicle did not move


def test_bad_frames_from_the_vehicle_are_dropped_and_counted(ros_graph, emulators):
    emu = emulators()
    probe = Probe(ros_graph)
    node = start_link(ros_graph, emu)
    dest = node.transport.local
    good = vl.encode(vl.Heartbeat(1, 0, 0), 999)
    bad = [good[:7], good[:-1] + bytes([good[-1] ^ 0xFF]), good[:2] + b'\x09' + good[3:],
           b'\x00' * 40, good + b'\x00']
    for _ in range(10):
        for b in bad:
            emu.sock.sendto(b, dest)                          # from the vehicle's own address
    ros_graph.wait_for(lambda: node.session.stats.bad_total >= 50, 5.0, 'the drop counters')
    st = node.session.stats.bad
    assert st['short'] == 10 and st['crc'] == 10 and st['version'] == 10
    assert st['magic'] == 10 and st['length'] == 10
    n = len(probe.imu)
    ros_graph.wait_for(lambda: len(probe.imu) > n + 50 and node.session.connected, 5.0,
                       'the link unaffected')
    assert math.isfinite(probe.imu[-1].linear_acceleration.z)
