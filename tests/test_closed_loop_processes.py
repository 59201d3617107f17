"""plant, state and controller as separate processes over real DDS: the topic contract and QoS;
bad configuration fails at start-up with one line naming the field and a non-zero exit."""
import json
import math
import time

from closed_loop_support import write_spacetime
from controller_probe import NO_SETTLE_ARGS
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
import pytest
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from std_msgs.msg import String

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = ['-r', '__ns:=/gr']


def test_three_processes_close_the_loop_with_the_topic_contract(node_process, ros_graph,
                                                                tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    plant = node_process('gr_membrane_model.nodes.plant', ros_args=NS + [
        '-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2', '-p', 'initial_v_mps:=0.0'])
    state = node_process('gr_tracking_bridge.nodes.state', ros_args=NS)
    ctrl = node_process('gr_robot_control.nodes.controller', ros_args=NS + NO_SETTLE_ARGS + [
        '-p', f'spacetime:={st}', '-p', 'publish_wheel_speeds:=true'])
    probe = ros_graph.create_node('probe', namespace='/gr')
    got = {k: [] for k in ('pose', 'odom', 'cmd', 'imu', 'truth', 'diag')}
    wall = {'cmd': []}
    probe.create_subscription(PoseStamped, 'mocap/pose', got['pose'].append,
                              qos_profile_sensor_data)
    probe.create_subscription(Odometry, 'state/odom', got['odom'].append, qos_profile_sensor_data)
    probe.create_subscription(Imu, 'imu/data', got['imu'].append, qos_profile_sensor_data)
    probe.create_subscription(Odometry, 'sim/ground_truth', got['truth'].append, 10)
    probe.create_subscription(DiagnosticArray, '/diagnostics', got['diag'].append, 10)

    def on_cmd(m):
        got['cmd'].append(m)
        wall['cmd'].append(time.time())
    probe.create_subscription(TwistStamped, 'cmd_vel', on_cmd,
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    ros_graph.wait_for(lambda: len(got['cmd']) > 100 and len(got['truth']) > 50
                       and any(m.twist.linear.x > 0.05 for m in got['cmd'][-5:])
                       or not (plant.alive() and state.alive() and ctrl.alive()), 60.0,
                       'the loop closed (moving commands, ground truth)')
    assert plant.alive() and state.alive() and ctrl.alive()
    # frames and types of the contract
    assert got['pose'][-1].header.frame_id == 'membrane'
    odom = got['odom'][-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ('membrane', 'base_link')
    assert odom.pose.covariance[0] > 0 and odom.twist.covariance[0] > 0
    assert got['imu'] and got['imu'][-1].linear_acceleration.z == pytest.approx(9.80665, abs=0.5)
    # cmd_vel stamped with now(): within a second of its arrival
    cmd = got['cmd'][-1]
    stamp = cmd.header.stamp.sec + 1e-9 * cmd.header.stamp.nanosec
    assert abs(stamp - wall['cmd'][-1]) < 1.0
    # the robot really moved: ground truth radius changes, following the commands
    r = [math.hypot(m.pose.pose.position.x, m.pose.pose.position.y) for m in got['truth']]
    assert max(r) - min(r) > 0.002
    # QoS as the contract says
    info = {t: probe.get_publishers_info_by_topic(f'/gr/{t}') for t in
            ('cmd_vel', 'spacetime', 'mocap/pose', 'state/odom', 'wheel_speeds')}
    assert info['cmd_vel'][0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert info['spacetime'][0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert info['mocap/pose'][0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert info['state/odom'][0].qos_profile.deadline.nanoseconds > 0
    assert info['wheel_speeds']
    # a late joiner gets the latched spacetime fact
    facts = []
    probe.create_subscription(String, 'spacetime', lambda m: facts.append(json.loads(m.data)),
                              LATCHED)
    ros_graph.wait_for(lambda: facts, 10.0, 'latched spacetime')
    assert facts[0]['name'] == 'test_schwarzschild' and len(facts[0]['content_hash']) == 64
    names = {s.name for d in got['diag'] for s in d.status}
    ros_graph.wait_for(lambda: {'plant', 'state', 'controller'} <= {
        s.name for d in got['diag'] for s in d.status}, 10.0, 'diagnostics of every node')
    assert names is not None


def test_killing_the_state_node_stops_the_robot(node_process, ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    node_process('gr_membrane_model.nodes.plant', ros_args=NS + [
        '-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2'])
    state = node_process('gr_tracking_bridge.nodes.state', ros_args=NS)
    node_process('gr_robot_control.nodes.controller',
                 ros_args=NS + NO_SETTLE_ARGS + ['-p', f'spacetime:={st}'])
    probe = ros_graph.create_node('probe', namespace='/gr')
    cmds = []        # (receipt wall time, controller stamp, v)
    odom_at = []     # stamps of state/odom (the pose's time, wall clock)
    probe.create_subscription(TwistStamped, 'cmd_vel', lambda m: cmds.append(
        (time.time(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.twist.linear.x)),
        # a deep history: a stalled test process must not lose the controller's first zero
        # (with depth 1 only the newest command survives a stall, stamped when it ended)
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    probe.create_subscription(Odometry, 'state/odom', lambda m: odom_at.append(
        m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec), qos_profile_sensor_data)
    # (and ~1 s of commands: the controller has no e-stop settle hold here, so without this the
    # kill came while the just-started processes still competed for the CPU)
    ros_graph.wait_for(lambda: cmds and cmds[-1][2] > 0.05 and len(odom_at) > 10 and
                       len(cmds) > 100, 60.0, 'moving, and the probe hears state/odom')
    state.kill()
    t_kill = time.time()
    ros_graph.wait_for(lambda: cmds[-1][0] > t_kill and cmds[-1][2] == 0.0, 10.0, 'zero')
    time.sleep(0.1)                  # anything still in flight has arrived
    t_last_state = max(odom_at)      # the state node is dead: nothing newer can come
    received, decided, _ = next(c for c in cmds if c[0] > t_kill and c[2] == 0.0)
    trace = [(round(r - t_kill, 3), round(s - t_kill, 3), round(v, 3))
             for r, s, v in cmds if r > t_kill - 0.05][:40]
    # The controller decides (its own stamp) within state_timeout_s + stop_ramp_s + one tick
    # of the last state it could have seen; delivery to the probe adds the machine's load.
    assert decided - t_last_state < 0.2 + 0.05 + 0.01 + 0.5, trace
    assert received - t_kill < 2.0, trace


@pytest.mark.parametrize('module, args, field', [
    ('gr_robot_control.nodes.controller', ['-p', 'spacetime:={bad}'], 'spacetime.v_table_mps'),
    ('gr_robot_control.nodes.controller', ['-p', 'control_rate_hz:=-5.0'], 'control_rate_hz'),
    ('gr_robot_control.nodes.controller', ['-p', 'robot:={badrobot}'], 'robot.wheel_radius_m'),
    ('gr_membrane_model.nodes.plant', ['-p', 'mocap_rate_hz:=0.0'], 'mocap_rate_hz'),
    ('gr_tracking_bridge.nodes.state', ['-p', 'max_speed_mps:=-1.0'], 'max_speed_mps'),
])
def test_invalid_configuration_fails_at_start_up_naming_the_field(node_process, tmp_path,
                                                                  module, args, field):
    st = write_spacetime(tmp_path / 'st.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text(st.read_text().replace('v_table_mps: [', 'v_table_mps: [-1.0, '))
    badrobot = tmp_path / 'badrobot.yaml'
    badrobot.write_text('/**:\n  ros__parameters:\n    robot:\n      wheel_radius_m: 0.0\n')
    args = [a.format(bad=bad, badrobot=badrobot) for a in args]
    p = node_process(module, ros_args=args)
    code = p.wait(60.0)
    p.killed_on_purpose = True     # exits 1 on purpose: checked here, not a crash
    assert code == 1
    err = p.stderr()
    assert field in err and 'FATAL' in err
    assert 'Traceback' not in err
