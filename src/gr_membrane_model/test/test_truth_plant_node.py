"""The plant node reads its `truth` and `driver_robot` files: the simulated world differs from
the files, its IMU is mounted as the truth says, and a bad truth file stops it at start-up."""
from __future__ import annotations

import subprocess
import sys

from gr_membrane_model.core.imu_model import mount_rotation
from gr_membrane_model.core.truth import load_truth_named
from gr_membrane_model.nodes.plant import Plant
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_harness import ros_env
from sensor_msgs.msg import Imu
import yaml


def _plant(ros_graph, **params):
    node = Plant(context=ros_graph.context,
                 parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    return ros_graph.add_node(node)


def test_truth_and_driver_robot_reach_the_simulated_world(ros_graph, tmp_path):
    cal = tmp_path / 'calibrated.yaml'
    cal.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'robot': {
        'wheel_separation_m': 0.0816, 'wheel_radius_m': 0.016,
        'wheel_radius_left_m': 0.016128, 'wheel_radius_right_m': 0.01592}}}}))
    plant = _plant(ros_graph, truth='lab_tolerances', membrane='lab_spandex',
                   driver_robot=str(cal), imu_rate_hz=0.0)
    sim = plant.sim
    assert sim.truth_model == load_truth_named('lab_tolerances')
    assert sim.membrane.k_coefficient == pytest.approx(0.7 * 0.93, rel=1e-12)
    assert sim.wheels.motor_time_constant_s == pytest.approx(0.03 * 1.3, rel=1e-12)
    assert (sim.believed_wheels.radius_left_m, sim.believed_wheels.radius_right_m) == (
        0.016128, 0.01592)
    assert sim.true_wheel_radii_m == pytest.approx((0.016 * 1.008, 0.016 * 0.995), rel=1e-12)
    res = plant.set_parameters([Parameter('truth', value='')])
    assert not res[0].successful                     # read-only: the world is fixed at start


def test_the_published_imu_sits_at_the_true_mount(ros_graph, tmp_path):
    truth = tmp_path / 'mount.yaml'
    truth.write_text('truth:\n  imu_mount_rpy_rad: [0.02, -0.03, 0.1]\n')
    _plant(ros_graph, truth=str(truth), imu_rate_hz=50.0)    # flat floor, at rest
    io = ros_graph.create_node('truth_imu_probe')
    got = []
    io.create_subscription(Imu, 'imu/data', got.append, qos_profile_sensor_data)
    ros_graph.wait_for(lambda: len(got) >= 3, 20.0, 'imu/data')
    a = got[-1].linear_acceleration
    want = mount_rotation((0.02, -0.03, 0.1)).T @ np.array([0.0, 0.0, 9.80665])
    np.testing.assert_allclose([a.x, a.y, a.z], want, atol=1e-6)
    assert abs(a.x) > 0.2         # 0.03 rad of pitch: 0.29 m/s² (the mount is not ignored)


def test_a_bad_truth_file_exits_with_one_fatal_line_naming_key_and_value(ros_domain_id,
                                                                         tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('truth:\n  wheel_separation_scale: 3.0\n')
    proc = subprocess.run([sys.executable, '-m', 'gr_membrane_model.nodes.plant', '--ros-args',
                           '-p', f'truth:={bad}'], env=ros_env(ros_domain_id),
                          capture_output=True, text=True, timeout=60)
    err = proc.stderr + proc.stdout
    assert proc.returncode == 1, err
    assert f'{bad}: truth.wheel_separation_scale must be a factor in [0.5, 2.0], got 3.0' in err
    assert 'FATAL' in err and 'Traceback' not in err
    proc = subprocess.run([sys.executable, '-m', 'gr_membrane_model.nodes.plant', '--ros-args',
                           '-p', 'truth:=no_such_truth'], env=ros_env(ros_domain_id),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "no truth file 'no_such_truth'" in proc.stderr + proc.stdout
