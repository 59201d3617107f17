"""gr-calibrate on synthetic recordings with known answers (CSV and MCAP inputs)."""
import csv
import json
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.imu_model import ImuNoise
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_tracking_bridge.cli.calibrate import IMU_COLUMNS, main
from gr_tracking_bridge.core.tilt import offline as off
import numpy as np
import pytest
from scipy.integrate import solve_ivp

RATE_HZ = 200.0


@pytest.fixture(scope='module')
def membrane():
    return load_membrane(resolve_config('membranes', 'lab_spandex'))


def _write_csv(path, columns: dict):
    names = list(columns)
    n = len(columns[names[0]])
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow(['' if not np.isfinite(columns[k][i]) else repr(float(columns[k][i]))
                        for k in names])


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_membrane_fit_from_static_placements_recovers_the_profile(membrane, tmp_path, capsys):
    rng = np.random.default_rng(0)
    n = 300
    r = np.sqrt(rng.uniform(0.0, 1.15 ** 2, n))           # uniform over the area
    phi = rng.uniform(-math.pi, math.pi, n)
    marker_h = 0.06
    z = np.asarray(membrane.z_m(r)) + marker_h + rng.normal(0, 0.001, n)   # 1 mm mocap noise
    src = tmp_path / 'placements.csv'
    _write_csv(src, {'t_s': np.arange(n) * 2.0, 'x_m': r * np.cos(phi), 'y_m': r * np.sin(phi),
                     'z_m': z})
    out = tmp_path / 'fitted.yaml'
    assert main(['membrane', str(src), '--name', 'fitted', '-o', str(out),
                 '--marker-height-m', str(marker_h)]) == 0
    summary = _summary(capsys)
    assert summary['fit_points'] == n and summary['fit_residual_rms_m'] < 0.003
    fitted = load_membrane(out)
    assert fitted.name == 'fitted'
    grid = np.linspace(0.15, 1.1, 40)
    assert np.max(np.abs(fitted.z_m(grid) - membrane.z_m(grid))) < 0.004
    # heights alone give coarse slopes (differentiated 1 mm noise): RMS ≈ 0.4°, worst ≈ 2°
    err = np.degrees(fitted.gamma_rad(grid) - membrane.gamma_rad(grid))
    assert np.sqrt(np.mean(err ** 2)) < 0.7 and np.max(np.abs(err)) < 3.0


def test_membrane_fit_with_static_imu_slopes_gets_the_slope_within_0p3_deg(membrane, tmp_path,
                                                                           capsys):
    rng = np.random.default_rng(2)
    n = 300
    r = np.sqrt(rng.uniform(0.0, 1.15 ** 2, n))
    phi = rng.uniform(-math.pi, math.pi, n)
    heading = rng.uniform(-math.pi, math.pi, n)
    x, y = r * np.cos(phi), r * np.sin(phi)
    z = np.asarray(membrane.z_m(r)) + rng.normal(0, 0.001, n)
    zeros = np.zeros(n)
    imu = off.ImuSimulator(membrane, ImuNoise(seed=4)).sample_batch(x, y, heading, zeros, zeros,
                                                                    zeros)
    cols = {'t_s': np.arange(n) * 2.0, 'x_m': x, 'y_m': y, 'z_m': z}
    for j, c in enumerate(IMU_COLUMNS[:3]):
        cols[c] = imu.linear_acceleration_mps2[:, j]
    for j, c in enumerate(IMU_COLUMNS[3:]):
        cols[c] = imu.angular_velocity_radps[:, j]
    src = tmp_path / 'placements_imu.csv'
    _write_csv(src, cols)
    out = tmp_path / 'fitted_imu.yaml'
    assert main(['membrane', str(src), '--name', 'fitted_imu', '-o', str(out)]) == 0
    s = _summary(capsys)
    assert s['fit_slope_source'] == 'imu' and s['fit_gamma_residual_rms_rad'] < 0.01
    fitted = load_membrane(out)
    grid = np.linspace(0.15, 1.1, 40)
    err = np.degrees(fitted.gamma_rad(grid) - membrane.gamma_rad(grid))
    assert np.max(np.abs(err[grid > 0.25])) < 0.3 and np.max(np.abs(err)) < 1.0
    assert np.max(np.abs(fitted.z_m(grid) - membrane.z_m(grid))) < 0.004


def test_imu_mount_from_a_spin_in_place_csv(membrane, tmp_path, capsys):
    true_rpy = (0.02, -0.013, 0.0)
    spin = off.spin_in_place(0.9, 0.2, 1.2, 3 * 2 * math.pi + 0.4, RATE_HZ)
    imu = off.simulate_imu(membrane, spin, ImuNoise(seed=9), true_rpy)
    cols = {'t_s': spin.t_s}
    for j, c in enumerate(IMU_COLUMNS[:3]):
        cols[c] = imu.linear_acceleration_mps2[:, j]
    for j, c in enumerate(IMU_COLUMNS[3:]):
        cols[c] = imu.angular_velocity_radps[:, j]
    src = tmp_path / 'spin.csv'
    _write_csv(src, cols)
    overlay = tmp_path / 'mount.yaml'
    assert main(['imu-mount', str(src), '-o', str(overlay), '--mount-yaw-rad', '0.0']) == 0
    s = _summary(capsys)
    assert s['turns'] > 3
    # the accelerometer bias (≈ 1 mg) is absorbed into the angles: ≈ 0.1°
    assert s['mount_rpy_rad'][0] == pytest.approx(true_rpy[0], abs=0.003)
    assert s['mount_rpy_rad'][1] == pytest.approx(true_rpy[1], abs=0.003)
    import yaml
    doc = yaml.safe_load(overlay.read_text())
    assert doc['/**']['ros__parameters']['mount_rpy_rad'] == s['mount_rpy_rad']


def test_imu_mount_with_a_known_yaw_finds_the_same_roll_and_pitch(membrane, tmp_path, capsys):
    true_rpy = (0.02, -0.013, math.pi / 2)        # sensor turned 90° about z
    spin = off.spin_in_place(0.9, 0.2, 0.5, 2 * 2 * math.pi + 0.4, RATE_HZ)
    imu = off.simulate_imu(membrane, spin, ImuNoise(seed=8), true_rpy)
    cols = {'t_s': spin.t_s}
    for j, c in enumerate(IMU_COLUMNS[:3]):
        cols[c] = imu.linear_acceleration_mps2[:, j]
    for j, c in enumerate(IMU_COLUMNS[3:]):
        cols[c] = imu.angular_velocity_radps[:, j]
    src = tmp_path / 'spin90.csv'
    _write_csv(src, cols)
    assert main(['imu-mount', str(src), '--mount-yaw-rad', str(math.pi / 2)]) == 0
    s = _summary(capsys)
    np.testing.assert_allclose(s['mount_rpy_rad'], true_rpy, atol=0.003)


def test_imu_mount_refuses_less_than_one_turn(membrane, tmp_path, capsys):
    spin = off.spin_in_place(0.9, 0.0, 1.0, 3.0, RATE_HZ)
    imu = off.simulate_imu(membrane, spin, ImuNoise.none())
    cols = {'t_s': spin.t_s}
    for j, c in enumerate(IMU_COLUMNS[:3]):
        cols[c] = imu.linear_acceleration_mps2[:, j]
    for j, c in enumerate(IMU_COLUMNS[3:]):
        cols[c] = imu.angular_velocity_radps[:, j]
    src = tmp_path / 'short.csv'
    _write_csv(src, cols)
    assert main(['imu-mount', str(src)]) == 1
    assert 'spin in place for longer' in capsys.readouterr().err


def _membrane_turned_run(membrane, c_true, v=0.2, t_end=10.0, rate=120.0):
    """Constant horizontal speed, turned only by the membrane: ψ̇ = C g |z'| sin θ / v."""
    def fun(t, s):
        x, y, psi = s
        r = math.hypot(x, y)
        sin_th = (x * math.sin(psi) - y * math.cos(psi)) / r
        return [v * math.cos(psi), v * math.sin(psi),
                c_true * membrane.g_mps2 * abs(float(membrane.dz_dr(r))) * sin_th / v]
    t = np.arange(0.0, t_end, 1.0 / rate)
    sol = solve_ivp(fun, (0, t_end), [0.6, 0.0, 1.2], t_eval=t, rtol=1e-9, atol=1e-12)
    return t, sol.y[0], sol.y[1]


def test_k_coefficient_from_a_constant_speed_run(membrane, tmp_path, capsys):
    t, x, y = _membrane_turned_run(membrane, 0.55)
    inside = np.hypot(x, y) < 0.15
    n = int(np.argmax(inside)) if inside.any() else t.size       # stop before the centre
    t, x, y = t[:n], x[:n], y[:n]
    assert t[-1] > 2.0
    rng = np.random.default_rng(1)
    src = tmp_path / 'run.csv'
    _write_csv(src, {'t_s': t, 'x_m': x + rng.normal(0, 2e-4, t.size),
                     'y_m': y + rng.normal(0, 2e-4, t.size), 'z_m': np.zeros_like(t)})
    out = tmp_path / 'lab_k.yaml'
    assert main(['k', str(src), '--membrane', 'lab_spandex', '--name', 'lab_k', '-o',
                 str(out)]) == 0
    s = _summary(capsys)
    assert s['k_coefficient'] == pytest.approx(0.55, rel=0.05)
    written = load_membrane(out)
    assert written.k_coefficient == pytest.approx(s['k_coefficient'], rel=1e-5)
    np.testing.assert_array_equal(written.z_table_m, membrane.z_table_m)


def test_missing_columns_and_missing_files_exit_2_with_the_reason(tmp_path, capsys):
    src = tmp_path / 'bad.csv'
    _write_csv(src, {'t_s': np.arange(5.0), 'x_m': np.zeros(5)})
    assert main(['membrane', str(src), '-o', str(tmp_path / 'o.yaml')]) == 2
    assert 'missing y_m, z_m' in capsys.readouterr().err
    assert main(['k', str(tmp_path / 'nope.csv'), '--membrane', 'lab_spandex']) == 2
    assert 'no such file' in capsys.readouterr().err


def test_mcap_bag_input_is_read_like_csv(membrane, tmp_path, capsys):
    """An MCAP file as rosbag2 writes it (ros2msg schemas, CDR) with imu/data messages."""
    from gr_common.core.msgdefs import message_definition
    from mcap_ros2.writer import Writer
    from sensor_msgs.msg import Imu

    true_rpy = (-0.01, 0.015, 0.0)
    spin = off.spin_in_place(0.8, 0.0, 1.5, 2 * 2 * math.pi + 0.3, RATE_HZ)
    imu = off.simulate_imu(membrane, spin, ImuNoise(seed=3), true_rpy)
    bag = tmp_path / 'bag'
    bag.mkdir()
    with open(bag / 'bag_0.mcap', 'wb') as fh:
        w = Writer(fh)
        schema = w.register_msgdef('sensor_msgs/msg/Imu',
                                   message_definition('sensor_msgs/msg/Imu')[1])
        for i in range(len(spin)):
            t_ns = int((100.0 + spin.t_s[i]) * 1e9)
            a, g = imu.linear_acceleration_mps2[i], imu.angular_velocity_radps[i]
            msg = {'header': {'stamp': {'sec': t_ns // 10 ** 9, 'nanosec': t_ns % 10 ** 9},
                              'frame_id': 'imu_link'},
                   'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0},
                   'orientation_covariance': [0.0] * 9,
                   'angular_velocity': {'x': g[0], 'y': g[1], 'z': g[2]},
                   'angular_velocity_covariance': [0.0] * 9,
                   'linear_acceleration': {'x': a[0], 'y': a[1], 'z': a[2]},
                   'linear_acceleration_covariance': [0.0] * 9}
            w.write_message('/imu/data', schema, msg, log_time=t_ns, publish_time=t_ns)
        w.finish()
    assert Imu is not None
    assert main(['imu-mount', str(bag)]) == 0
    s = _summary(capsys)
    assert s['mount_rpy_rad'][0] == pytest.approx(true_rpy[0], abs=0.003)
    assert s['mount_rpy_rad'][1] == pytest.approx(true_rpy[1], abs=0.003)


def test_mcap_mocap_poses_feed_the_membrane_fit(membrane, tmp_path, capsys):
    from gr_common.core.msgdefs import message_definition
    from mcap_ros2.writer import Writer
    rng = np.random.default_rng(5)
    n = 200
    r = np.sqrt(rng.uniform(0.0, 1.15 ** 2, n))
    phi = rng.uniform(-math.pi, math.pi, n)
    z = np.asarray(membrane.z_m(r)) + rng.normal(0, 0.001, n)
    path = tmp_path / 'poses.mcap'
    with open(path, 'wb') as fh:
        w = Writer(fh)
        schema = w.register_msgdef('geometry_msgs/msg/PoseStamped',
                                   message_definition('geometry_msgs/msg/PoseStamped')[1])
        for i in range(n):
            t_ns = int((50.0 + 2.0 * i) * 1e9)
            msg = {'header': {'stamp': {'sec': t_ns // 10 ** 9, 'nanosec': t_ns % 10 ** 9},
                              'frame_id': 'membrane'},
                   'pose': {'position': {'x': r[i] * math.cos(phi[i]),
                                         'y': r[i] * math.sin(phi[i]), 'z': z[i]},
                            'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}
            w.write_message('/gr/mocap/pose', schema, msg, log_time=t_ns, publish_time=t_ns)
        w.finish()
    out = tmp_path / 'from_bag.yaml'
    assert main(['membrane', str(path), '--name', 'from_bag', '-o', str(out)]) == 0
    s = _summary(capsys)
    assert s['fit_points'] == n and s['fit_slope_source'] == 'heights'
    grid = np.linspace(0.15, 1.1, 40)
    assert np.max(np.abs(load_membrane(out).z_m(grid) - membrane.z_m(grid))) < 0.004
