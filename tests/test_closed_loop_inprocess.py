"""The graph in one process: accelerated orbits vs the offline prediction, flat ⇒ straight line,
and the controller's safety reactions over real DDS on loopback."""
import json
import math
import time

from closed_loop_support import write_flat, write_spacetime
from controller_probe import NO_SETTLE, RELIABLE1, StateProbe
from geometry_msgs.msg import TwistStamped
from gr_bringup.cli.bringup import Bringup
from gr_bringup.cli.demo import run_demo
from gr_bringup.core.graph import GraphOptions
from gr_membrane_model.core.truth import NOMINAL
from gr_robot_control.nodes.controller import ControllerNode
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.parameter import Parameter
from std_msgs.msg import Bool
from std_srvs.srv import Trigger


def test_accelerated_sim_orbits_match_the_offline_prediction(tmp_path):
    """≥ 3 orbits on the plant's sim clock: precession within 3 %, radial period within 1 %."""
    st = write_spacetime(tmp_path / 'st.yaml')
    summary = run_demo(tmp_path / 'run', spacetime=str(st), r0_m=0.3, heading_deg=70.0,
                       orbits=3, real_time_factor=8.0, quiet=True, timeout_s=120.0,
                       record=True)
    run = json.loads((tmp_path / 'run' / 'run.json').read_text())
    m, p = summary['measured'], summary['predicted']
    assert run['orbits'] >= 3
    assert run['controller_mode_at_end'] == 'run'
    assert run['real_time_factor'] > 1.0       # faster than real time
    assert m['precession_rad_per_orbit'] == pytest.approx(p['precession_rad_per_orbit'],
                                                          rel=0.03)
    assert m['radial_period_s'] == pytest.approx(p['radial_period_s'], rel=0.01)
    assert set(summary) == {'spacetime', 'initial', 'measured', 'predicted', 'membrane',
                            'state_source', 'truth', 'truth_file'}
    assert (summary['membrane'], summary['state_source']) == ('flat_floor', 'mocap')
    # no truth file: the perfect twin, recorded with its nominal values
    assert summary['truth'] == NOMINAL.as_dict() and summary['truth_file'] is None
    assert (tmp_path / 'run' / 'orbit.png').stat().st_size > 10_000
    rows = (tmp_path / 'run' / 'ground_truth.csv').read_text().splitlines()
    assert rows[0] == 't_s,x_m,y_m,z_m,yaw_rad,v_mps' and len(rows) > 1000
    # the recorded bag is analysed on its own (gr-analyze) as part of the run. Its prediction
    # starts from a state estimated from the bag, which this strong-field table (≈ 1 rad/orbit)
    # is sensitive to, so only the radial period is held to the closed-loop tolerance here;
    # tests/test_analysis_sim_bag.py holds the bag analysis to both.
    comparison = run['analysis']['comparison']
    assert comparison['radial_period_rel_error'] < 0.01, comparison
    assert (tmp_path / 'run' / 'analysis' / 'report.html').is_file()


def test_flat_spacetime_drives_a_straight_line(tmp_path, ros_domain_id):
    flat = write_flat(tmp_path / 'flat.yaml', v_mps=0.15)
    opts = GraphOptions(spacetime=str(flat), real_time_factor=4.0,
                        plant={'initial_x_m': 0.2, 'initial_y_m': -0.1, 'initial_yaw_rad': 0.5,
                               'initial_v_mps': 0.15, 'imu_rate_hz': 0.0})
    b = Bringup(opts, domain_id=ros_domain_id, parameter_services=False)
    try:
        nodes = b.start()
        pts = []
        probe = b.nodes['plant']

        def done():
            pts.append(probe.sim.y[:2].copy())
            return probe.sim.t_s >= 3.0
        assert b.spin_until(done, 60.0)
        assert nodes['controller'].commands > 100
    finally:
        b.shutdown()
    p = np.array(pts)
    d = p - np.array([0.2, -0.1])
    across = d[:, 0] * math.sin(0.5) - d[:, 1] * math.cos(0.5)
    assert np.max(np.abs(across)) < 1e-9
    along = d[-1, 0] * math.cos(0.5) + d[-1, 1] * math.sin(0.5)
    assert along == pytest.approx(0.15 * 3.0, rel=0.03)


@pytest.fixture
def controller(ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('state_timeout_s', value=0.2),
        Parameter('stop_ramp_s', value=0.0), Parameter('r_soft_m', value=0.8),
        Parameter('r_hard_m', value=0.9), Parameter(**NO_SETTLE)])
    ros_graph.add_node(node)
    probe = StateProbe(ros_graph)
    # driving steadily (0.3 s of commands) before a test disturbs it: with no e-stop settle
    # hold (NO_SETTLE) the first commands come while the graph is still starting up
    ros_graph.wait_for(lambda: probe.moving() and len(probe.cmds) > 30, 20.0,
                       'the controller driving')
    return node, probe


PERIOD = 0.01
MARGIN = 0.15     # loaded 2-core machine


def test_estop_gives_zero_within_one_period_and_latches_until_reset(controller, ros_graph):
    node, probe = controller
    t0 = time.time()
    probe.pub_estop.publish(Bool(data=True))
    ros_graph.wait_for(lambda: probe.first_zero_after(t0) is not None, 10.0, 'zero cmd')
    assert probe.first_zero_after(t0) - t0 <= PERIOD + MARGIN
    probe.pub_estop.publish(Bool(data=False))      # a later false does not clear it
    time.sleep(0.3)
    # every command since the first zero is zero (at least 10 of them: a loaded test process
    # may have received fewer than 10 in the 0.3 s, so the last 10 could predate the e-stop)
    first = probe.first_zero_after(t0)
    ros_graph.wait_for(lambda: len(probe.since(first)) >= 10, 10.0, 'commands while latched')
    assert all(v == 0.0 and w == 0.0 for _s, v, w in probe.since(first))
    cli = probe.node.create_client(Trigger, '/gr/controller/reset')
    assert cli.wait_for_service(timeout_sec=10.0)
    fut = cli.call_async(Trigger.Request())
    ros_graph.wait_for(fut.done, 10.0, 'reset response')
    assert fut.result().success and 'e-stop' in fut.result().message
    ros_graph.wait_for(probe.moving, 10.0, 'moving again after reset')


def test_stale_state_gives_zero_within_deadline_plus_one_period(controller, ros_graph):
    node, probe = controller
    probe.publishing = False
    time.sleep(0.02)
    t_last = probe.last_pub_s
    ros_graph.wait_for(lambda: probe.first_zero_after(t_last) is not None, 10.0, 'zero cmd')
    took = probe.first_zero_after(t_last) - t_last
    assert took <= 0.2 + PERIOD + MARGIN        # deadline + one control period
    time.sleep(0.2)
    # keeps publishing zero: every command since the first zero (≥ 5; a loaded test process
    # may have received fewer than 5 in the 0.2 s, so the last 5 could predate the stop)
    first = probe.first_zero_after(t_last)
    ros_graph.wait_for(lambda: len(probe.since(first)) >= 5, 10.0, 'commands while stale')
    assert all(v == 0.0 for _s, v, _w in probe.since(first))
    probe.publishing = True
    ros_graph.wait_for(probe.moving, 10.0, 'recovers on fresh state')


def test_hard_geofence_gives_zero_and_latches(controller, ros_graph):
    node, probe = controller
    t0 = time.time()
    probe.r_m = 0.95
    ros_graph.wait_for(lambda: probe.first_zero_after(t0) is not None, 10.0, 'zero cmd')
    assert probe.first_zero_after(t0) - t0 <= PERIOD + MARGIN
    assert 'hard geofence' in node.core.safety.latched_reason


def test_nan_state_is_dropped_and_gives_zero_within_deadline(controller, ros_graph):
    node, probe = controller
    t0 = time.time()
    probe.r_m = float('nan')
    ros_graph.wait_for(lambda: probe.first_zero_after(t0) is not None, 10.0, 'zero cmd')
    assert probe.first_zero_after(t0) - t0 <= 0.2 + PERIOD + MARGIN
    assert node.core.safety.dropped_inputs > 0


def test_spacetime_switch_is_validated_and_atomic(controller, ros_graph, tmp_path):
    node, probe = controller
    ros_graph.wait_for(lambda: probe.facts, 10.0, 'latched spacetime')
    first = probe.facts[-1]
    assert first['name'] == 'test_schwarzschild' and len(first['content_hash']) == 64
    # the fact carries the whole spacetime: the tables rebuilt from it are the same spacetime
    from gr_membrane_model.core.spacetime_file import tables_from_parameters
    carried = tables_from_parameters(first['parameters'], 'spacetime fact')
    assert carried.content_hash() == first['content_hash']
    bad = tmp_path / 'bad.yaml'
    text = (tmp_path / 'st.yaml').read_text()
    bad.write_text(text.replace('v_table_mps: [', 'v_table_mps: [-1.0, '))
    res = node.set_parameters([Parameter('spacetime', value=str(bad))])[0]
    assert not res.successful and 'spacetime.' in res.reason
    assert node.core.law.tables.name == 'test_schwarzschild'
    flat = write_flat(tmp_path / 'flat.yaml')
    assert node.set_parameters([Parameter('spacetime', value=str(flat))])[0].successful
    ros_graph.wait_for(lambda: probe.facts[-1]['name'] == 'test_flat', 10.0, 'new fact')
    assert probe.facts[-1]['content_hash'] != first['content_hash']
    ros_graph.wait_for(lambda: probe.cmds[-1][2] == 0.0, 10.0, 'k = 0 ⇒ ω = 0')


def test_parameter_change_out_of_range_is_rejected(controller):
    node, _probe = controller
    res = node.set_parameters([Parameter('r_soft_m', value=2.0)])[0]
    assert not res.successful and 'r_soft_m must be < r_hard_m' in res.reason
    assert isinstance(ParameterMsg(), ParameterMsg)


def test_tilt_source_reads_r_from_position_x_and_theta_from_yaw(ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('state_source', value='tilt'),
        Parameter(**NO_SETTLE)])
    ros_graph.add_node(node)
    probe = ros_graph.create_node('tilt_probe', namespace='/gr')
    pub = probe.create_publisher(Odometry, 'tilt/odom', 10)
    cmds = []
    probe.create_subscription(TwistStamped, 'cmd_vel', cmds.append, RELIABLE1)
    theta = [math.pi / 2]

    def publish():
        m = Odometry()
        m.header.stamp = probe.get_clock().now().to_msg()
        m.pose.pose.position.x = 0.3            # r, azimuth-free
        m.pose.pose.orientation.z = math.sin(theta[0] / 2)
        m.pose.pose.orientation.w = math.cos(theta[0] / 2)
        m.twist.twist.linear.x = 0.2
        pub.publish(m)
    probe.create_timer(0.01, publish)
    ros_graph.wait_for(lambda: cmds and cmds[-1].twist.angular.z > 0, 20.0, 'left turn')
    assert node.core.r_m == pytest.approx(0.3)
    theta[0] = -math.pi / 2
    ros_graph.wait_for(lambda: cmds[-1].twist.angular.z < 0, 10.0, 'right turn')
