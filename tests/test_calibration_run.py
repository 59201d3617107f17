"""The calibration run (issue 24 item 2): the routine player node in the sim graph, its stops,
and `gr-demo --calibrate` recovering a hidden truth from its own recording (real nodes over
DDS on loopback, the MCAP bag read back)."""
import json
import math
from pathlib import Path

from gr_bringup.cli.bringup import Bringup
from gr_bringup.cli.demo_calibrate import run_calibration
from gr_bringup.core.graph import describe, GraphOptions, options_from_launch
from gr_membrane_model.core.budget import calibration_sigma
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_robot_control.core.calibration_run import Phase
from gr_robot_control.core.robot import load_robot
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from std_msgs.msg import Bool, String

HIDDEN = Path(__file__).parent / 'data' / 'calibration_hidden_truth.yaml'
SHORT = {'speeds_mps': [0.15], 'spin_radps': [2.0], 'straight_m': 0.3, 'spin_turns': 1.0,
         'circle_radius_m': 0.2, 'circle_turns': 0.5}
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# every value the files carry; τ is the fit's nuisance (it absorbs the unmodelled mocap latency,
# compared with τ s_τ + L, which a lag only approximates: its pull is reported, not bounded)
BOUNDED = ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_radius_m',
           'wheel_separation_m', 'k_coefficient', 'membrane_depth_scale',
           'imu_mount_roll_rad', 'imu_mount_pitch_rad')


def test_calibration_run_replaces_the_controller_in_both_graphs():
    for mode in ('sim', 'hardware'):
        names = [n.name for n in describe(GraphOptions(mode=mode, calibration_run=True,
                                                       record=True))]
        assert 'controller' not in names and 'calibration_run' in names and 'recorder' in names
    spec = [n for n in describe(GraphOptions(calibration_run=True, calibration={
        'control_rate_hz': 50.0})) if n.name in ('plant', 'calibration_run')]
    assert spec[0].parameters['lockstep_rate_hz'] == 50.0       # the plant waits for its rate
    assert spec[1].parameters['trigger'] == 'state'
    base = {'spacetime': 'flat', 'robot': 'lab_vehicle', 'membrane': 'flat_floor',
            'namespace': 'gr', 'state_source': 'mocap', 'record': 'false'}
    assert options_from_launch('hardware', {**base, 'calibration_run': 'true'}).calibration_run
    with pytest.raises(ValueError, match='calibration_run must be true or false'):
        options_from_launch('sim', {**base, 'calibration_run': 'maybe'})


class Probe:
    """A node of the test on the graph's context: cmd_vel, estop/latched, status; e-stop out."""

    def __init__(self, bringup, namespace='gr'):
        from geometry_msgs.msg import TwistStamped
        from rclpy.node import Node
        self.node = Node('probe', context=bringup.context, namespace=namespace,
                         start_parameter_services=False)
        self.cmds, self.latched, self.status = [], [], []
        self.node.create_subscription(TwistStamped, 'cmd_vel', lambda m: self.cmds.append(
            (m.twist.linear.x, m.twist.angular.z)), 10)
        self.node.create_subscription(Bool, 'estop/latched',
                                      lambda m: self.latched.append(m.data), LATCHED)
        self.node.create_subscription(String, 'calibration/status',
                                      lambda m: self.status.append(json.loads(m.data)), LATCHED)
        self.estop = self.node.create_publisher(Bool, 'estop', 10)
        bringup.add_node(self.node)


def _graph(ros_domain_id, tmp_path, **calibration):
    opts = GraphOptions(calibration_run=True, real_time_factor=10.0, spacetime='flat',
                        record=False, truth=str(HIDDEN),
                        plant={'initial_x_m': 0.1, 'initial_y_m': -0.05, 'initial_yaw_rad': 0.4,
                               'mocap_rate_hz': 100.0, 'imu_rate_hz': 0.0, 'substeps': 2},
                        calibration={**SHORT, 'start_delay_s': 0.3, **calibration})
    return Bringup(opts, domain_id=ros_domain_id, parameter_services=False)


def test_the_player_drives_the_routine_from_where_the_robot_stands_and_ends_at_zero(
        ros_domain_id, tmp_path):
    b = _graph(ros_domain_id, tmp_path)
    try:
        nodes = b.start()
        probe = Probe(b)
        player, plant = nodes['calibration_run'], nodes['plant']
        assert b.spin_until(lambda: player.core.phase is Phase.DONE and
                            plant.sim.t_s > player.done_at_s + 1.0, 90.0)
        assert b.spin_until(lambda: probe.status and probe.status[-1]['phase'] == 'done', 5.0)
    finally:
        b.shutdown()
    core = player.core
    assert core.start_pose[:2] == pytest.approx((0.1, -0.05), abs=0.003)   # where it stood
    assert core.routine.duration_s == pytest.approx(35.3, abs=0.5)
    assert core.max_tracking_error_m < 0.02
    # the routine returns to its start: the true robot is back there, at rest
    assert math.hypot(plant.sim.y[0] - 0.1, plant.sim.y[1] + 0.05) < 0.01
    assert abs(plant.sim.y[3]) < 1e-4
    assert max(abs(v) for v, _ in probe.cmds) > 0.14                         # it drove
    assert probe.cmds[-5:] == [(0.0, 0.0)] * 5                               # ... and stopped
    assert probe.latched[-1] is False
    assert probe.status[-1]['progress'] == 1.0


def test_an_estop_latches_the_player_at_zero_and_a_release_does_not_restart_it(
        ros_domain_id, tmp_path):
    b = _graph(ros_domain_id, tmp_path)
    try:
        nodes = b.start()
        probe = Probe(b)
        player, plant = nodes['calibration_run'], nodes['plant']
        assert b.spin_until(lambda: player.core.phase is Phase.RUNNING and
                            plant.sim.t_s > player.core.start_t + 2.0, 60.0)
        probe.estop.publish(Bool(data=True))
        assert b.spin_until(lambda: probe.latched and probe.latched[-1], 10.0)
        assert player.core.phase is Phase.STOPPED and player.core.reason == 'e-stop engaged'
        probe.estop.publish(Bool(data=False))
        t_stop = plant.sim.t_s
        n = len(probe.cmds)
        assert b.spin_until(lambda: plant.sim.t_s > t_stop + 2.0, 30.0)
        assert player.core.phase is Phase.STOPPED
        assert set(probe.cmds[n:]) == {(0.0, 0.0)} and len(probe.cmds) > n + 50
        assert abs(plant.sim.y[3]) < 1e-3                                   # it stands
        assert probe.status[-1]['phase'] == 'stopped'
    finally:
        b.shutdown()


def test_a_state_beyond_the_geofence_stops_and_latches_the_player(ros_graph):
    """The player alone on the wall clock, fed by a test publisher: it starts once state/odom
    is fresh and latches at zero on the first pose beyond r_hard_m."""
    from geometry_msgs.msg import TwistStamped
    from gr_robot_control.nodes.calibration_run import CalibrationRunNode
    player = CalibrationRunNode(context=ros_graph.context, namespace='gr',
                                parameter_overrides=[
                                    Parameter('estop_settle_s', value=0.0),
                                    Parameter('start_delay_s', value=0.2),
                                    Parameter('r_hard_m', value=1.0),
                                    Parameter('control_rate_hz', value=50.0)])
    ros_graph.add_node(player)
    src = ros_graph.create_node('fake_state', namespace='gr')
    pub = src.create_publisher(Odometry, 'state/odom', 10)
    cmds = []
    src.create_subscription(TwistStamped, 'cmd_vel', lambda m: cmds.append(m.twist.linear.x), 10)
    r = [0.0]

    def publish():
        msg = Odometry()
        msg.header.stamp = src.get_clock().now().to_msg()
        msg.pose.pose.position.x = r[0]
        msg.pose.pose.orientation.w = 1.0
        pub.publish(msg)
    src.create_timer(0.01, publish)
    ros_graph.wait_for(lambda: player.core.phase is Phase.RUNNING, 10.0, 'the run to start')
    ros_graph.wait_for(lambda: any(v > 0.01 for v in cmds), 5.0, 'motion')
    r[0] = 1.2
    ros_graph.wait_for(lambda: player.core.phase is Phase.STOPPED, 5.0, 'the geofence')
    assert 'hard geofence: r=1.200 m > r_hard_m=1.0 m' in player.core.reason
    r[0] = 0.0
    n = len(cmds)
    wait_for(lambda: len(cmds) > n + 20, 5.0)
    assert set(cmds[n:]) == {0.0}


def _check_calibration(result, out):
    pulls = result['pulls']
    for name in BOUNDED:
        if name in result['values']:
            assert abs(pulls[name]) < 2.0, (name, result['values'][name], result['truth'][name])
    cal = out / 'calibrated'
    robot = load_robot(cal / 'robot.yaml')
    assert robot.wheel_radius_left_m == pytest.approx(result['values']['wheel_radius_left_m']
                                                      ['value'], rel=1e-6)
    assert robot.wheel_separation_sigma_m > 0
    data = json.loads((cal / 'calibration.json').read_text())
    assert set(data['truth']) >= {'wheel_radius_left_m', 'imu_mount_roll_rad'}
    mount = (cal / 'tilt_mount.yaml').read_text()
    assert 'mount_rpy_rad: [' in mount
    return robot


@pytest.mark.slow
@pytest.mark.accuracy        # make test-accuracy
def test_gr_demo_calibrate_recovers_a_hidden_truth_on_the_floor(ros_domain_id, tmp_path):
    result = run_calibration(tmp_path, str(HIDDEN), 'flat_floor', routine=SHORT,
                             domain_id=ros_domain_id, quiet=True)
    _check_calibration(result, tmp_path)
    assert result['files']['membrane'] is None and 'flat floor' in result['note']
    sig = calibration_sigma(tmp_path / 'calibrated' / 'robot.yaml')
    assert sig.origin['wheel_radius_left_rel'] == 'file'
    assert sig.wheel_radius_left_rel == pytest.approx(
        result['values']['wheel_radius_left_m']['relative_sigma'], rel=1e-3)


@pytest.mark.slow
@pytest.mark.accuracy        # make test-accuracy (150 s of routine on the membrane)
def test_gr_demo_calibrate_recovers_a_hidden_truth_on_the_lab_membrane(ros_domain_id, tmp_path):
    """The default routine (150 s) on lab_spandex, mocap noise 0.5 mm / 2 mrad: depth, radii,
    track, C and the mount within 2σ; 1e-3 on the speed scale and 2e-3 on C."""
    result = run_calibration(tmp_path, str(HIDDEN), 'lab_spandex', domain_id=ros_domain_id,
                             quiet=True)
    _check_calibration(result, tmp_path)
    v = result['values']
    assert v['wheel_radius_m']['relative_sigma'] < 1e-3
    assert v['k_coefficient']['relative_sigma'] < 2e-3
    mem = load_membrane(tmp_path / 'calibrated' / 'membrane.yaml')
    assert mem.k_coefficient == pytest.approx(v['k_coefficient']['value'], rel=1e-9)
    sig = calibration_sigma(tmp_path / 'calibrated' / 'robot.yaml', mem)
    assert sig.origin['k_coefficient_rel'] == 'file' and sig.origin['membrane_depth_rel'] == 'file'
    assert sig.k_coefficient_rel == pytest.approx(v['k_coefficient']['relative_sigma'], rel=1e-3)
    # the calibrated membrane is the believed one × the fitted depth
    base = load_membrane(Path(result['run']['membrane_file']))
    scale = v['membrane_depth_scale']['value']
    assert mem.z_m(0.5) / base.z_m(0.5) == pytest.approx(scale, rel=1e-9)
