"""The simulated truth (core/truth.py) and what it does to the plant (core/plant.py).

The file: both layouts, errors naming key and value, nominal == absent. The physics: each
key against an independent reference (a circle, the first-order step response, the rotated
gravity vector, a second plant without the mismatch run in parallel)."""
from __future__ import annotations

import math
import re

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_membrane_model.core.plant import PlantConfig, PlantSim, read_wheel_geometry, \
    WheelGeometry
from gr_membrane_model.core.truth import dump_truth, KEYS, load_truth, load_truth_named, \
    NOMINAL, Truth, truth_from_mapping, TruthFileError
import numpy as np
import pytest
import yaml

NO_LAG = WheelGeometry(motor_time_constant_s=0.0)
EXAMPLE = {'wheel_radius_scale': [1.008, 0.995], 'wheel_separation_scale': 1.02,
           'k_coefficient_scale': 0.93, 'membrane_depth_scale': 1.04,
           'imu_mount_rpy_rad': [0.01, -0.008, 0.0], 'mocap_latency_s': 0.004,
           'motor_time_constant_scale': 1.3}


def _write(path, doc) -> str:
    path.write_text(yaml.safe_dump(doc))
    return str(path)


# --- the file ---------------------------------------------------------------------------------
def test_both_layouts_read_the_same_truth_and_it_round_trips(tmp_path):
    top = load_truth(_write(tmp_path / 'top.yaml', {'truth': EXAMPLE}))
    ros = load_truth(_write(tmp_path / 'ros.yaml',
                            {'/**': {'ros__parameters': {'truth': EXAMPLE}}}))
    assert top == ros and not top.is_nominal
    assert top.as_dict() == EXAMPLE and set(top.as_dict()) == set(KEYS)
    assert top.source == str(tmp_path / 'top.yaml')
    (tmp_path / 'dumped.yaml').write_text(dump_truth(top))
    assert load_truth(tmp_path / 'dumped.yaml') == top


def test_absent_keys_and_an_empty_file_are_the_perfect_twin(tmp_path):
    assert load_truth(None) is NOMINAL and load_truth('') is NOMINAL
    assert load_truth_named('') is NOMINAL
    for doc in ({'truth': {}}, {'truth': None}, {'/**': {'ros__parameters': {'truth': {}}}}):
        t = load_truth(_write(tmp_path / 'empty.yaml', doc))
        assert t == NOMINAL and t.is_nominal
    part = load_truth(_write(tmp_path / 'part.yaml', {'truth': {'mocap_latency_s': 0.002}}))
    assert part.as_dict() == {**NOMINAL.as_dict(), 'mocap_latency_s': 0.002}
    assert NOMINAL.as_dict() == {'wheel_radius_scale': [1.0, 1.0], 'wheel_separation_scale': 1.0,
                                 'k_coefficient_scale': 1.0, 'membrane_depth_scale': 1.0,
                                 'imu_mount_rpy_rad': [0.0, 0.0, 0.0], 'mocap_latency_s': 0.0,
                                 'motor_time_constant_scale': 1.0}


@pytest.mark.parametrize('key, value, match', [
    ('wheel_radius_scale', [1.01], r'truth\.wheel_radius_scale must be a list of 2 finite '
                                   r'numbers, got \[1\.01\]'),
    ('wheel_radius_scale', [1.0, 3.0], r'truth\.wheel_radius_scale must be a factor in '
                                       r'\[0\.5, 2\.0\], got \(1\.0, 3\.0\)'),
    ('wheel_radius_scale', '1.01', r'truth\.wheel_radius_scale must be a list of 2 .*got '
                                   r"'1\.01'"),
    ('wheel_separation_scale', 3.0, r'truth\.wheel_separation_scale must be a factor in '
                                    r'\[0\.5, 2\.0\], got 3\.0'),
    ('wheel_separation_scale', True, r'truth\.wheel_separation_scale .*got True'),
    ('k_coefficient_scale', 'low', r"truth\.k_coefficient_scale .*got 'low'"),
    ('membrane_depth_scale', -1.0, r'truth\.membrane_depth_scale .*got -1\.0'),
    ('motor_time_constant_scale', 0.0, r'truth\.motor_time_constant_scale .*got 0\.0'),
    ('imu_mount_rpy_rad', [0.0, 0.9, 0.0], r'truth\.imu_mount_rpy_rad must be 3 angles within '
                                           r'±0\.5 rad, got \[0\.0, 0\.9, 0\.0\]'),
    ('imu_mount_rpy_rad', [0.0, 0.0], r'truth\.imu_mount_rpy_rad must be a list of 3'),
    ('mocap_latency_s', 1.0, r'truth\.mocap_latency_s must be in \[0, 0\.5\] s, got 1\.0'),
    ('mocap_latency_s', -0.001, r'truth\.mocap_latency_s .*got -0\.001'),
])
def test_every_bad_value_names_the_file_the_key_and_the_value(tmp_path, key, value, match):
    path = _write(tmp_path / 'bad.yaml', {'truth': {key: value}})
    with pytest.raises(TruthFileError, match=f'^{re.escape(path)}: {match}'):
        load_truth(path)


def test_unknown_keys_and_malformed_files_are_refused(tmp_path):
    path = _write(tmp_path / 'typo.yaml', {'truth': {'wheel_radius': [1.0, 1.0]}})
    with pytest.raises(TruthFileError, match=r'typo\.yaml: unknown key truth\.wheel_radius '
                                             r'\(known: wheel_radius_scale, '):
        load_truth(path)
    with pytest.raises(TruthFileError, match=r'expected a top-level `truth:` mapping'):
        load_truth(_write(tmp_path / 'robot.yaml', {'robot': {'wheel_radius_m': 0.016}}))
    with pytest.raises(TruthFileError, match=r'truth must be a mapping, got \[1\.0\]'):
        load_truth(_write(tmp_path / 'list.yaml', {'truth': [1.0]}))
    (tmp_path / 'broken.yaml').write_text('truth: [1.0\n')
    with pytest.raises(TruthFileError, match=r'broken\.yaml: not valid YAML'):
        load_truth(tmp_path / 'broken.yaml')
    with pytest.raises(TruthFileError, match=r'cannot read'):
        load_truth(tmp_path / 'missing.yaml')
    with pytest.raises(TruthFileError, match=r"no truth file 'nope'; looked in: .*truth"):
        load_truth_named('nope')
    with pytest.raises(TruthFileError, match=r'unknown key truth\.mocap_latency '):
        truth_from_mapping({'mocap_latency': 0.0})


def test_the_shipped_lab_tolerances_load_by_bare_name():
    t = load_truth_named('lab_tolerances')
    assert t.source == str(resolve_config('truth', 'lab_tolerances'))
    assert t.as_dict() == EXAMPLE


# --- the plant ----------------------------------------------------------------------------------
def _drive(sim, commands, seconds):
    """Run with a command that changes over time (v, ω of t); returns the states."""
    out = []
    for _ in range(int(round(seconds / sim.dt_s))):
        sim.set_command(*commands(sim.t_s), sim.t_s)
        sim.tick()
        out.append(sim.y.copy())
    return np.array(out)


def test_the_nominal_truth_and_its_own_driver_file_reproduce_the_perfect_twin():
    membrane = load_membrane(resolve_config('membranes', 'lab_spandex'))
    wheels = read_wheel_geometry(resolve_config('robots', 'lab_vehicle'))
    cfg = PlantConfig(slip_noise=0.02, mocap_noise_m=0.001, seed=3)

    def cmd(t):
        return 0.15 + 0.05 * math.sin(t), 0.8 * math.cos(2 * t)
    base = PlantSim(cfg, membrane, wheels)
    runs = [_drive(base, cmd, 3.0)]
    for sim in (PlantSim(cfg, membrane, wheels, NOMINAL), PlantSim(cfg, membrane, wheels, Truth()),
                PlantSim(cfg, membrane, wheels, NOMINAL, driver_wheels=wheels)):
        assert sim.membrane is membrane
        runs.append(_drive(sim, cmd, 3.0))
    for other in runs[1:]:      # the same operations in this process: the same bits
        np.testing.assert_array_equal(other, runs[0])


@pytest.mark.parametrize('sl, sr, sb', [(1.01, 0.99, 1.0), (0.995, 1.008, 1.02), (1.0, 1.0, 1.1)])
def test_unequal_true_wheels_bend_a_commanded_straight_line_into_a_circle(sl, sr, sb):
    truth = Truth(wheel_radius_scale=(sl, sr), wheel_separation_scale=sb)
    sim = PlantSim(PlantConfig(initial_x_m=0.3, initial_y_m=0.0, initial_yaw_rad=0.0),
                   flat_floor(), NO_LAG, truth)
    v, b = 0.2, NO_LAG.wheel_separation_m
    ys = _drive(sim, lambda t: (v, 0.0), 2.0)
    v_true = v * (sl + sr) / 2                     # each wheel's ground speed s v
    omega_true = v * (sr - sl) / (sb * b)          # (v_r − v_l) / (s_b b)
    assert ys[-1, 3] == pytest.approx(v_true, rel=1e-12)
    assert ys[-1, 4] == pytest.approx(omega_true, abs=1e-12)
    if sl == sr:       # a track error alone keeps a straight line straight
        np.testing.assert_allclose(ys[:, 1], 0.0, atol=1e-12)
        return
    kappa = omega_true / v_true
    centre = np.array([0.3, 1.0 / kappa])         # left of the heading +x at 1/κ
    dist = np.hypot(ys[:, 0] - centre[0], ys[:, 1] - centre[1])
    np.testing.assert_allclose(dist, abs(1.0 / kappa), rtol=1e-9)


def test_the_track_scale_divides_the_turn_rate_and_the_radii_scale_wheel_speed_commands():
    sim = PlantSim(PlantConfig(), flat_floor(), NO_LAG, Truth(wheel_separation_scale=1.25))
    sim.set_command(0.1, 1.0, 0.0)
    sim.tick()
    assert (sim.y[3], sim.y[4]) == pytest.approx((0.1, 0.8), rel=1e-12)
    sim = PlantSim(PlantConfig(), flat_floor(), NO_LAG, Truth(wheel_radius_scale=(1.02, 0.98)))
    sim.set_wheel_command(10.0, 10.0, 0.0)        # rad/s, both wheels
    sim.tick()
    r = NO_LAG.wheel_radius_m
    assert sim.y[3] == pytest.approx(10.0 * r, rel=1e-12)
    assert sim.y[4] == pytest.approx(10.0 * r * (0.98 - 1.02) / NO_LAG.wheel_separation_m,
                                     rel=1e-12)
    assert sim.true_wheel_speeds_radps() == pytest.approx((10.0, 10.0), rel=1e-12)


def test_a_driver_file_calibrated_to_the_true_wheels_realises_the_command_exactly():
    truth = Truth(wheel_radius_scale=(1.008, 0.995), wheel_separation_scale=1.02)
    r, b = NO_LAG.wheel_radius_m, NO_LAG.wheel_separation_m
    calibrated = WheelGeometry(b * 1.02, r, 0.0, wheel_radius_left_m=r * 1.008,
                               wheel_radius_right_m=r * 0.995)
    fixed = PlantSim(PlantConfig(), flat_floor(), NO_LAG, truth, driver_wheels=calibrated)
    naive = PlantSim(PlantConfig(), flat_floor(), NO_LAG, truth)
    for sim in (fixed, naive):
        sim.set_command(0.2, 1.5, 0.0)
        sim.tick()
    assert (fixed.y[3], fixed.y[4]) == pytest.approx((0.2, 1.5), rel=1e-12)
    assert naive.y[3] != pytest.approx(0.2, rel=1e-4)        # the uncalibrated driver misses
    assert fixed.believed_wheels is calibrated and naive.believed_wheels is NO_LAG


def test_the_true_membrane_is_deeper_and_turns_by_both_scales():
    membrane = load_membrane(resolve_config('membranes', 'lab_spandex'))
    truth = Truth(k_coefficient_scale=0.93, membrane_depth_scale=1.04)
    sim = PlantSim(PlantConfig(initial_x_m=0.4), membrane, truth=truth)
    true = sim.membrane
    for r in (0.1, 0.4, 0.9):
        assert true.z_m(r) == pytest.approx(1.04 * membrane.z_m(r), rel=1e-12)
        assert true.dz_at(r) == pytest.approx(1.04 * membrane.dz_at(r), rel=1e-9)
        # k_mem = C g |z'|: × s_C s_d
        assert true.k_at_mps2(r) == pytest.approx(0.93 * 1.04 * membrane.k_at_mps2(r),
                                                  rel=1e-9)
    assert sim.truth().z_m == pytest.approx(1.04 * membrane.z_m(0.4), rel=1e-12)
    assert membrane.k_coefficient == 0.7            # the file's object is untouched


@pytest.mark.parametrize('latency_s, tol_m', [(0.004, 1e-12), (0.012, 1e-12), (0.006, 1e-6)])
def test_a_pose_shows_the_truth_of_the_latency_before_its_stamp(latency_s, tol_m):
    """Against a second plant without the latency, run in parallel: at 250 Hz, 4 and 12 ms are
    whole ticks (exact), 6 ms lies between two (linear: the chord's sagitta v ω dt²/8 ≈ 4e-7
    m)."""
    cfg = PlantConfig(mocap_rate_hz=250.0, initial_v_mps=0.2)
    late = PlantSim(cfg, flat_floor(), NO_LAG, Truth(mocap_latency_s=latency_s))
    ref = PlantSim(cfg, flat_floor(), NO_LAG)
    seen, truth = [], {}
    for _ in range(200):
        for sim in (late, ref):
            sim.set_command(0.2, 1.0 + 0.5 * math.sin(sim.t_s), sim.t_s)
            sim.tick()
        (t_cap, x, y, _z, _q), = late.mocap()
        tr = ref.truth()
        truth[round(tr.t_s * 1e6)] = (tr.x_m, tr.y_m)
        seen.append((t_cap, x, y))
    assert late.truth() == ref.truth()               # the motion itself is the same
    step = ref.dt_s
    checked = 0
    for t_cap, x, y in seen[10:]:
        t_want = t_cap - latency_s
        k0 = math.floor(t_want / step + 1e-9)
        f = t_want / step - k0
        a, b = truth[round(k0 * step * 1e6)], truth.get(round((k0 + 1) * step * 1e6))
        want = np.array(a) if f < 1e-9 else (1 - f) * np.array(a) + f * np.array(b)
        assert np.hypot(x - want[0], y - want[1]) < tol_m
        checked += 1
    assert checked == 190
    # and the shown pose is not the current one (the test can fail)
    assert np.hypot(seen[-1][1] - ref.truth().x_m, seen[-1][2] - ref.truth().y_m) > 1e-4


def _rpy_matrix(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_at_rest_on_a_flat_floor_the_mounted_imu_reads_gravity_in_its_own_axes():
    from gr_membrane_model.core.imu_model import ImuSimulator
    mount = (0.01, -0.008, 0.3)
    sim = PlantSim(PlantConfig(), flat_floor(), NO_LAG, Truth(imu_mount_rpy_rad=mount))
    for _ in range(3):
        sim.tick()
        f, w, _q = sim.imu(sim.dt_s)
    want = _rpy_matrix(*mount).T @ np.array([0.0, 0.0, 9.80665])   # f = R_mountᵀ g ẑ
    np.testing.assert_allclose(f, want, atol=1e-12)
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    assert abs(f[0]) > 0.05              # 0.008 rad of pitch: 0.08 m/s² on x
    # the plant node's IMU (ImuSimulator with the truth's mount on the true membrane) agrees
    imu = ImuSimulator(sim.membrane, mount_rpy_rad=sim.truth_model.imu_mount_rpy_rad)
    s = imu.sample(*sim.y[:4], 0.0, 0.0)
    np.testing.assert_allclose(s.true_linear_acceleration_mps2, want, atol=1e-9)


@pytest.mark.parametrize('scale', [1.3, 0.7])
def test_the_motor_lag_scale_sets_the_step_response_time_constant(scale):
    wheels = WheelGeometry(motor_time_constant_s=0.03)
    sim = PlantSim(PlantConfig(mocap_rate_hz=1000.0), flat_floor(), wheels,
                   Truth(motor_time_constant_scale=scale))
    assert sim.believed_wheels.motor_time_constant_s == 0.03
    tau = 0.03 * scale
    ys = _drive(sim, lambda t: (0.2, 0.0), 0.2)
    t = sim.dt_s * np.arange(1, len(ys) + 1)
    np.testing.assert_allclose(ys[:, 3], 0.2 * (1.0 - np.exp(-t / tau)), atol=1e-8)
    # the file's own lag is a different curve (the scale matters)
    assert abs(ys[29, 3] - 0.2 * (1.0 - math.exp(-0.03 / 0.03))) > 5e-3


def test_robot_files_may_give_each_wheel_its_radius(tmp_path):
    doc = {'/**': {'ros__parameters': {'robot': {'wheel_radius_m': 0.016,
                                                 'wheel_radius_left_m': 0.0161,
                                                 'wheel_radius_right_m': 0.0}}}}
    w = read_wheel_geometry(_write(tmp_path / 'cal.yaml', doc))
    assert (w.radius_left_m, w.radius_right_m) == (0.0161, 0.016)
    doc['/**']['ros__parameters']['robot']['wheel_radius_right_m'] = -0.01
    with pytest.raises(ValueError, match=r'robot\.wheel_radius_right_m must be a positive '
                                         r'number, got -0\.01'):
        read_wheel_geometry(_write(tmp_path / 'bad.yaml', doc))
