"""gr-analyze on a recorded sim bag reproduces the offline prediction within the closed-loop
tolerances (3 % precession, 1 % radial period).

The sim bag is synthesised here: P1's vehicle law (RK45 on the spacetime tables) published as
Odometry through real DDS and recorded by the Recorder; the prediction it is compared with is
the geodesic of the stored metric (DOP853) — two different models and integrators.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

from gr_membrane_model.core.dynamics import simulate_vehicle
from gr_membrane_model.core.spacetime_file import dump_spacetime, tables_from_parameters
from gr_membrane_model.core.spacetime_gen import generate_parameters
from gr_recording.cli.analyze import main as analyze_main
from gr_recording.core.analysis import analyze_bags
from gr_recording.core.bag.cdr import parse_pose
from gr_recording.nodes.recorder import Recorder
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import String

RATE_HZ = 50.0
T_END_S = 27.0
PHI0 = 0.7          # start away from the x axis: the prediction must be rotated into place
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture
def spacetime(tmp_path, monkeypatch):
    params = generate_parameters('schwarzschild_isotropic', {'r_s_m': 0.0031}, 0.05, 0.2,
                                 name='test_strong_field')
    d = tmp_path / 'config' / 'spacetimes'
    d.mkdir(parents=True)
    (d / 'test_strong_field.yaml').write_text(dump_spacetime(params))
    monkeypatch.setenv('GR_CONFIG_DIR', str(tmp_path / 'config'))
    return tables_from_parameters(params)


def _odometry(t_s, x, y, yaw):
    m = Odometry()
    m.header.frame_id, m.child_frame_id = 'membrane', 'base_link'
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(round((1000.0 + t_s) * 1e9)), 10 ** 9)
    m.pose.pose.position.x, m.pose.pose.position.y = float(x), float(y)
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return m


def _record_sim_run(ros_graph, tmp_path, tables, name='sim_run', publish_spacetime=True,
                    t_end_s=T_END_S):
    res = simulate_vehicle(tables, 0.15, math.radians(90.0), t_end_s=t_end_s, method='RK45',
                           rtol=1e-9, t_eval=np.arange(0.0, t_end_s, 1.0 / RATE_HZ))
    c, s = math.cos(PHI0), math.sin(PHI0)
    x, y = c * res.x_m - s * res.y_m, s * res.x_m + c * res.y_m
    yaw = res.extra['psi_rad'] + PHI0
    node = ros_graph.create_node('sim', namespace='/gr')
    pub = node.create_publisher(Odometry, 'sim/ground_truth',
                                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    if publish_spacetime:
        st = node.create_publisher(String, 'spacetime', LATCHED)
        st.publish(String(data=json.dumps({'name': tables.name,
                                           'content_hash': tables.content_hash()})))
    rec = Recorder(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('bag_name', value=name),
        Parameter('topics', value=['sim/ground_truth', 'spacetime']),
        Parameter('discovery_period_s', value=0.1)])
    ros_graph.add_node(rec)
    ros_graph.wait_for(lambda: pub.get_subscription_count() > 0, 10.0, 'recorder subscribed')
    for i in range(res.t.size):
        pub.publish(_odometry(res.t[i], x[i], y[i], yaw[i]))
        if i % 20 == 19:
            time.sleep(0.01)
    want = res.t.size + (1 if publish_spacetime else 0)
    ros_graph.wait_for(lambda: rec.written >= want, 20.0, 'every sample recorded')
    ros_graph.executor.remove_node(rec)
    ros_graph.nodes.remove(rec)
    rec.destroy_node()
    return tmp_path / name, res


@pytest.mark.slow
def test_gr_analyze_reproduces_the_prediction_within_closed_loop_tolerances(
        ros_graph, tmp_path, spacetime):
    bag, res = _record_sim_run(ros_graph, tmp_path, spacetime)
    out = subprocess.run([sys.executable, '-m', 'gr_recording.cli.analyze', str(bag),
                          '--out', str(tmp_path / 'report')], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / 'report' / 'report.json').read_text())
    run = report['runs'][0]
    assert run['trajectory_topic'] == '/gr/sim/ground_truth'
    assert run['spacetime']['name'] == 'test_strong_field'
    assert run['prediction_model'] == 'geodesic'
    m, p, c = report['measured'], report['predicted'], report['comparison']
    assert m['n_orbits'] >= 4 and len(m['per_orbit']['precession_rad']) == m['n_orbits']
    assert abs(run['initial_state']['r0_m'] - 0.15) < 1e-3
    assert abs(run['initial_state']['heading_rad'] - math.pi / 2) < 1e-2
    assert c['precession_rel_error'] <= 0.03, (m['precession_rad_per_orbit'],
                                               p['precession_rad_per_orbit'])
    assert c['radial_period_rel_error'] <= 0.01
    assert c['within_tolerances'] is True
    # strong field: the precession is far from zero, so 3 % is a real test
    assert p['precession_rad_per_orbit'] > 0.3
    assert m['eccentricity'] == pytest.approx(p['eccentricity'], rel=0.02)
    for f in ('report.html', 'precession_vs_inv_latus.png', 'kepler.png',
              'sim_run_overlay.png', 'sim_run_residual.png'):
        assert (tmp_path / 'report' / f).stat().st_size > 1000, f
    assert 'data:image/png;base64,' in (tmp_path / 'report' / 'report.html').read_text()

    # several bags → one report across runs
    report2 = analyze_bags([bag, bag], tmp_path / 'two')
    assert len(report2['runs']) == 2 and 'measured' not in report2
    assert set(report2['figures']) == {'precession_vs_inv_latus', 'kepler'}


def test_analysis_errors_are_one_clear_line(ros_graph, tmp_path, spacetime, capsys):
    bag, _res = _record_sim_run(ros_graph, tmp_path, spacetime, name='no_st',
                                publish_spacetime=False, t_end_s=3.0)

    out = subprocess.run([sys.executable, '-m', 'gr_recording.cli.analyze', str(bag),
                          '--out', str(tmp_path / 'r')], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 1 and out.stderr.count('\n') == 1, out.stderr
    assert out.stderr.startswith('gr-analyze: error:') and 'no spacetime' in out.stderr
    assert 'Traceback' not in out.stderr
    for args, code, needle in (([str(bag), '--spacetime', 'test_strong_field'], 0, ''),
                               ([str(bag), '--topic', 'state/odom'], 1, 'no pose/odometry topic'),
                               ([str(tmp_path / 'nope')], 1, 'no such bag')):
        capsys.readouterr()
        assert analyze_main([*args, '--out', str(tmp_path / 'r')]) == code, args
        err = capsys.readouterr().err
        assert needle in err and err.count('\n') == (1 if code else 0), err


def test_pose_parser_agrees_with_rclpy_serialisation():
    rng = np.random.default_rng(0)
    for i in range(50):
        m = _odometry(rng.uniform(0, 100), *rng.normal(size=3))
        m.header.frame_id = 'f' * int(rng.integers(0, 9))
        m.child_frame_id = 'c' * int(rng.integers(0, 9))
        stamp, x, y, _qx, _qy, qz, qw = parse_pose(serialize_message(m), 'nav_msgs/msg/Odometry')
        assert stamp == m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
        assert (x, y, qz, qw) == (m.pose.pose.position.x, m.pose.pose.position.y,
                                  m.pose.pose.orientation.z, m.pose.pose.orientation.w)
        from geometry_msgs.msg import PoseStamped
        ps = PoseStamped(header=m.header, pose=m.pose.pose)
        assert parse_pose(serialize_message(ps), 'geometry_msgs/msg/PoseStamped')[1:3] == (x, y)


def test_comparison_starts_once_the_vehicle_holds_its_programmed_speed(spacetime):
    from gr_recording.core.analysis import Trajectory, settled_time_s
    r = 0.1
    v = spacetime.v_mps(r)
    t = np.arange(0.0, 5.0, 0.01)
    speed = np.minimum(t / 1.0, 1.0) * v            # from rest to v(r) in 1 s
    phi = np.cumsum(speed) * 0.01 / r
    traj = Trajectory('/gr/state/odom', 'nav_msgs/msg/Odometry', 0, t, r * np.cos(phi),
                      r * np.sin(phi), phi + math.pi / 2)
    assert 0.95 <= settled_time_s(traj, spacetime) <= 1.1
    steady = Trajectory('/x', 'nav_msgs/msg/Odometry', 0, t, r * np.cos(t * v / r),
                        r * np.sin(t * v / r), t * 0)
    assert settled_time_s(steady, spacetime) == 0.0
