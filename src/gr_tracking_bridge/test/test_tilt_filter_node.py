"""tilt_filter node over real DDS on loopback: Imu + cmd_vel in, tilt/odom and /diagnostics out."""
import math
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.imu_model import ImuNoise
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_tracking_bridge.core.tilt import offline as off
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from ros_harness import ros_env
from sensor_msgs.msg import Imu

RATE_HZ = 200.0
T0_S = 1000.0          # synthetic stamps: the filter runs on header time, not on arrival


def _stamp(msg_header, t_s):
    msg_header.stamp.sec = int(t_s)
    msg_header.stamp.nanosec = int(round((t_s - int(t_s)) * 1e9))


def _make_node(ros_graph, **overrides):
    from gr_tracking_bridge.nodes.tilt_filter import TiltFilter
    params = {'membrane_file': 'lab_spandex', 'initial_r_m': 0.5, **overrides}
    node = TiltFilter(context=ros_graph.context,
                      parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    return ros_graph.add_node(node)


@pytest.fixture(scope='module')
def circle_samples():
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    c = off.circle(mem, 0.5, 0.3, 3.5, RATE_HZ)
    traj = off.rest(c.x_m[0], c.y_m[0], c.heading_rad[0], 1.5, RATE_HZ).then(c)
    return traj, off.simulate_imu(mem, traj, ImuNoise(accel_bias_mps2=(0, 0, 0), seed=5))


def test_imu_and_cmd_vel_in_give_tilt_odom_out_on_the_orbit(ros_graph, circle_samples):
    traj, imu = circle_samples
    _make_node(ros_graph)
    io = ros_graph.create_node('tilt_test_io')
    pub_imu = io.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
    pub_cmd = io.create_publisher(TwistStamped, 'cmd_vel',
                                  QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    got: list[Odometry] = []
    diags: list[DiagnosticArray] = []
    io.create_subscription(Odometry, 'tilt/odom', got.append, qos_profile_sensor_data)
    io.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    ros_graph.wait_for(lambda: pub_imu.get_subscription_count() > 0
                       and pub_cmd.get_subscription_count() > 0, 10.0, 'tilt_filter subscriptions')
    for i in range(len(traj)):
        t = T0_S + traj.t_s[i]
        if i % 10 == 0:      # the controller's 20 Hz command stream
            cmd = TwistStamped()
            _stamp(cmd.header, t)
            cmd.twist.linear.x = float(traj.v_mps[i])
            cmd.twist.angular.z = float(traj.heading_rate_radps[i])
            pub_cmd.publish(cmd)
        m = Imu()
        _stamp(m.header, t)
        m.header.frame_id = 'imu_link'
        a, w = imu.linear_acceleration_mps2[i], imu.angular_velocity_radps[i]
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = map(float, a)
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, w)
        pub_imu.publish(m)
        time.sleep(0.002)
    t_last = T0_S + traj.t_s[-1]
    ros_graph.wait_for(lambda: got and abs(got[-1].header.stamp.sec
                                           + got[-1].header.stamp.nanosec * 1e-9 - t_last) < 0.05,
                       10.0, 'the last tilt/odom')
    last = got[-1]
    assert last.header.frame_id == 'membrane' and last.child_frame_id == 'base_link'
    r = last.pose.pose.position.x
    theta = 2 * math.atan2(last.pose.pose.orientation.z, last.pose.pose.orientation.w)
    assert r == pytest.approx(0.5, abs=0.02)
    assert last.pose.pose.position.y == 0.0
    assert math.degrees(theta) == pytest.approx(90.0, abs=5.0)     # CCW tangential
    cov = last.pose.covariance
    assert 0 < cov[0] < 0.02 ** 2 and cov[35] > 0 and cov[5] == cov[30]
    assert last.twist.twist.linear.x == pytest.approx(0.3, abs=0.02)
    ros_graph.wait_for(lambda: any(s.name == 'tilt_filter' for d in diags for s in d.status),
                       5.0, '/diagnostics')
    keys = {kv.key for d in diags for s in d.status for kv in s.values}
    assert {'samples', 'gaps', 'gated_2dof', 'gyro_bias_radps', 'nis_mean'} <= keys


def test_invalid_parameter_change_is_rejected_with_the_reason(ros_graph):
    node = _make_node(ros_graph)
    res = node.set_parameters([Parameter('speed_source', value='gps')])[0]
    assert not res.successful and 'speed_source must be one of' in res.reason
    res = node.set_parameters([Parameter('mount_rpy_rad', value=[0.0, 0.1])])[0]
    assert not res.successful and 'mount_rpy_rad must be 3 finite numbers' in res.reason
    assert node.params.speed_source == 'cmd_vel'
    res = node.set_parameters([Parameter('sigma_gamma_rad', value=0.01)])[0]
    assert res.successful and node.core.p.sigma_gamma_rad == 0.01


def test_non_finite_imu_samples_are_dropped_and_counted_not_raised(ros_graph):
    node = _make_node(ros_graph)
    io = ros_graph.create_node('tilt_test_bad')
    pub = io.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 10.0, 'subscription')
    for i in range(5):
        m = Imu()
        _stamp(m.header, T0_S + i * 0.005)
        m.linear_acceleration.z = float('nan')
        pub.publish(m)
        time.sleep(0.01)
    ros_graph.wait_for(lambda: node.core.counters.nonfinite >= 3, 5.0, 'dropped samples')
    assert node.callback_errors == 0


def test_missing_membrane_file_exits_1_with_one_fatal_line(ros_domain_id):
    proc = subprocess.run([sys.executable, '-m', 'gr_tracking_bridge.nodes.tilt_filter',
                           '--ros-args', '-p', 'membrane_file:=no_such_membrane'],
                          env=ros_env(ros_domain_id), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    err = proc.stderr
    assert '[FATAL] [tilt_filter]: invalid configuration' in err and 'no_such_membrane' in err
    assert 'Traceback' not in err


def test_node_starts_from_the_shipped_parameter_file_and_stops_cleanly(node_process, ros_graph):
    path = resolve_config('membranes', 'lab_spandex')        # noqa: F841 - must resolve
    from pathlib import Path
    params = Path(__file__).resolve().parents[1] / 'config' / 'tilt_filter.yaml'
    proc = node_process('gr_tracking_bridge.nodes.tilt_filter',
                        ros_args=['--params-file', str(params)])
    io = ros_graph.create_node('tilt_test_probe')
    pub = io.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0 or not proc.alive(), 30.0,
                       'the tilt_filter process to subscribe')
    assert proc.alive(), proc.stderr()


def test_speed_from_state_odom_when_configured(ros_graph, circle_samples):
    traj, imu = circle_samples
    node = _make_node(ros_graph, speed_source='odom', speed_filter_tau_s=0.0)
    io = ros_graph.create_node('tilt_test_odom')
    pub_imu = io.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
    pub_odom = io.create_publisher(Odometry, 'state/odom', qos_profile_sensor_data)
    got: list[Odometry] = []
    io.create_subscription(Odometry, 'tilt/odom', got.append, qos_profile_sensor_data)
    ros_graph.wait_for(lambda: pub_imu.get_subscription_count() > 0
                       and pub_odom.get_subscription_count() > 0, 10.0, 'subscriptions')
    n = int(5.0 * RATE_HZ)            # 1.5 s at rest, then 3.5 s of the orbit
    for i in range(n):
        t = T0_S + traj.t_s[i]
        if i % 4 == 0:
            od = Odometry()
            _stamp(od.header, t)
            od.twist.twist.linear.x = float(traj.v_mps[i])
            pub_odom.publish(od)
        m = Imu()
        _stamp(m.header, t)
        a, w = imu.linear_acceleration_mps2[i], imu.angular_velocity_radps[i]
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = map(float, a)
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, w)
        pub_imu.publish(m)
        time.sleep(0.002)
    ros_graph.wait_for(lambda: got and got[-1].twist.twist.linear.x > 0.25, 10.0,
                       'tilt/odom carrying the odometry speed')
    assert got[-1].twist.twist.linear.x == pytest.approx(0.3, abs=1e-6)
    assert got[-1].pose.pose.position.x == pytest.approx(0.5, abs=0.02)
    assert node.params.speed_source == 'odom'
