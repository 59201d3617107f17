"""Wheel calibration: the routine, the fit against a hidden truth in the plant, the CLI."""
import csv
import json
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor
from gr_membrane_model.core.plant import PlantConfig, PlantSim, WheelGeometry
from gr_membrane_model.core.truth import Truth
from gr_tracking_bridge.cli.calibrate import main
from gr_tracking_bridge.core.calibration_routine import routine, Segment
from gr_tracking_bridge.core.wheel_calibration import (
    calibrated_robot_text, DriveGeometry, fit_wheel_geometry, read_robot_geometry,
    WheelCalibrationError)
import numpy as np
import pytest
import yaml

BELIEVED = DriveGeometry(0.016, 0.016, 0.08, 0.03)            # config/robots/lab_vehicle.yaml
TRUTH = Truth(wheel_radius_scale=(1.008, 0.995), wheel_separation_scale=1.02,
              motor_time_constant_scale=1.3)
TRUE = {'wheel_radius_left_m': 0.016 * 1.008, 'wheel_radius_right_m': 0.016 * 0.995,
        'wheel_separation_m': 0.08 * 1.02, 'motor_time_constant_s': 0.03 * 1.3,
        'marker_offset_x_m': 0.0, 'marker_offset_y_m': 0.0}
NOISE_M, NOISE_RAD = 0.0005, 0.002                            # realistic mocap noise
RATE_HZ = 100.0
# a short routine (≈ 40 s): one speed, one spin rate, half-turn circles
SHORT = {'speeds_mps': (0.15,), 'spin_radps': (2.0,), 'straight_m': 0.3, 'spin_turns': 1.0,
         'circle_radius_m': 0.2, 'circle_turns': 0.5}


def drive(rt, noise=(NOISE_M, NOISE_RAD), seed=0, truth=TRUTH):
    """The routine's wheel commands through PlantSim on the flat floor; poses at RATE_HZ."""
    wheels = WheelGeometry(BELIEVED.wheel_separation_m, BELIEVED.wheel_radius_left_m,
                           BELIEVED.motor_time_constant_s)
    cfg = PlantConfig(mocap_rate_hz=RATE_HZ, initial_x_m=rt.start_x_m,
                      initial_y_m=rt.start_y_m, initial_yaw_rad=rt.start_yaw_rad,
                      mocap_noise_m=noise[0], mocap_yaw_noise_rad=noise[1], seed=seed)
    sim = PlantSim(cfg, flat_floor(), wheels, truth)
    poses, cmds = [], []
    for _ in range(int(rt.duration_s * RATE_HZ) + int(RATE_HZ)):
        t = sim.t_s
        left, right = rt.command_at(t)
        sim.set_wheel_command(left, right, t)
        cmds.append((t, left, right))
        sim.tick()
        for tc, x, y, _z, q in sim.mocap():
            poses.append((tc, x, y, 2.0 * math.atan2(q[2], q[3])))   # flat: q = (0, 0, sz, cz)
    return np.array(poses), np.array(cmds)


def fit(poses, cmds, **kw):
    return fit_wheel_geometry(poses[:, 0], poses[:, 1], poses[:, 2], poses[:, 3], cmds[:, 0],
                              cmds[:, 1], cmds[:, 2], BELIEVED, **kw)


@pytest.fixture(scope='module')
def short_run():
    rt = routine(BELIEVED, **SHORT)
    return rt, drive(rt, noise=(0.0, 0.0))


# --- the routine ---------------------------------------------------------------------------
def test_routine_respects_wheel_speed_accel_and_returns_to_its_start():
    rt = routine(BELIEVED, repeats=2)
    t, left, right = rt.commands(1000.0)
    assert max(np.abs(left).max(), np.abs(right).max()) <= 30.0
    r = BELIEVED.wheel_radius_left_m
    accel = np.abs(np.diff(np.stack([left, right]) * r, axis=1)) * 1000.0
    assert accel.max() <= 0.5 * 1.01                      # wheel ground acceleration, m/s²
    assert rt.twist_at(0.0) == (0.0, 0.0) and rt.twist_at(rt.duration_s + 1.0) == (0.0, 0.0)
    _, x, y, yaw = rt.planned_path()
    assert abs(x[-1]) < 1e-6 and abs(y[-1]) < 1e-6 and abs(yaw[-1]) < 1e-6
    kinds = {s.kind for s in rt.segments}
    assert kinds == {'straight', 'spin', 'circle', 'pause'}
    # both directions of every motion
    assert {math.copysign(1, s.omega_radps) for s in rt.segments if s.kind == 'spin'} == {1, -1}
    assert {math.copysign(1, s.v_mps) for s in rt.segments if s.kind == 'straight'} == {1, -1}


def test_segment_lengths_are_what_was_asked():
    rt = routine(BELIEVED, speeds_mps=(0.1,), spin_radps=(1.0,), straight_m=0.4,
                 spin_turns=2.0, circle_turns=0)
    t, left, right = rt.commands(2000.0)
    v, w = BELIEVED.twist(left, right)
    dt = 1 / 2000.0
    assert np.sum(np.abs(v)) * dt == pytest.approx(2 * 0.4, rel=1e-3)
    assert np.sum(np.abs(w)) * dt == pytest.approx(2 * 2 * 2 * math.pi, rel=1e-3)
    assert rt.path_length_m == pytest.approx(0.8) and rt.turned_rad == pytest.approx(8 * math.pi)


def test_the_true_robot_stays_inside_the_fence_over_repeats():
    """The true geometry differs from the believed one; the forward-and-back pairs cancel its
    drift, so repeating the routine does not walk the robot off the membrane."""
    rt = routine(BELIEVED, repeats=3, start_x_m=0.1, start_y_m=-0.1, start_yaw_rad=0.5,
                 **{**SHORT, 'straight_m': 0.6, 'circle_radius_m': 0.3})
    assert rt.max_radius_m() <= 1.0
    poses, _ = drive(rt, noise=(0.0, 0.0))
    r = np.hypot(poses[:, 1], poses[:, 2])
    assert r.max() <= 1.1 - 0.05
    assert math.hypot(poses[-1, 1] - 0.1, poses[-1, 2] + 0.1) < 0.01


@pytest.mark.parametrize('kw, match', [
    ({'repeats': 0}, 'repeats must be an integer'),
    ({'speeds_mps': (0.6,)}, 'exceeds max_wheel_speed_radps'),
    ({'straight_m': 1.05}, 'beyond fence_radius_m'),
    ({'start_x_m': 0.7}, 'beyond fence_radius_m'),
    ({'straight_m': 0.01}, 'too short for its'),
    ({'spin_radps': ()}, 'spin_radps must name at least one'),
    ({'circle_radius_m': -0.1}, 'circle_radius_m must be > 0'),
])
def test_routine_errors_name_the_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        routine(BELIEVED, **kw)


def test_segment_rejects_an_unknown_kind():
    with pytest.raises(ValueError, match="kind must be one of .* got 'square'"):
        Segment('square', 0.1, 0.0, 1.0)


# --- the fit ---------------------------------------------------------------------------------
def test_noise_free_fit_recovers_the_hidden_truth():
    rt = routine(BELIEVED, **SHORT)
    poses, cmds = drive(rt, noise=(1e-6, 1e-6))
    cal = fit(poses, cmds)
    for name in ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_separation_m'):
        assert getattr(cal, name) == pytest.approx(TRUE[name], rel=2e-5), name
    assert cal.motor_time_constant_s == pytest.approx(TRUE['motor_time_constant_s'], rel=1e-3)


@pytest.mark.accuracy        # make test-accuracy (a Monte Carlo over noise seeds)
def test_fit_with_mocap_noise_lies_within_2_sigma_and_sigma_is_small():
    """The default routine once (150 s), noise 0.5 mm / 0.002 rad at 100 Hz."""
    rt = routine(BELIEVED)
    poses, cmds = drive(rt, seed=7)
    assert np.hypot(poses[:, 1], poses[:, 2]).max() <= 1.1 - 0.05       # inside the fence
    cal = fit(poses, cmds)
    for name, true in TRUE.items():
        assert abs(getattr(cal, name) - true) <= 2 * cal.sigma(name), name
    assert cal.wheel_radius_sigma_m / cal.wheel_radius_m < 1e-4
    assert cal.sigma('wheel_separation_m') / cal.wheel_separation_m < 1e-4
    assert cal.residual_rms_m == pytest.approx(NOISE_M, rel=0.1)
    assert cal.residual_rms_rad == pytest.approx(NOISE_RAD, rel=0.1)
    assert cal.n_rejected < 10


@pytest.mark.accuracy        # make test-accuracy (a Monte Carlo over noise seeds)
def test_sigma_is_honest_over_mocap_noise_seeds(short_run):
    """Monte Carlo over the mocap noise (added to the noise-free poses, as the plant adds it):
    the fitted value is within 2σ of the truth in ≈ 95 % of seeds, the pulls have unit spread."""
    _, (poses, cmds) = short_run
    names = ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_separation_m',
             'motor_time_constant_s')
    pulls = []
    for seed in range(24):
        rng = np.random.default_rng(seed)
        noisy = poses.copy()
        noisy[:, 1:3] += NOISE_M * rng.standard_normal((len(poses), 2))
        noisy[:, 3] += NOISE_RAD * rng.standard_normal(len(poses))
        cal = fit(noisy, cmds)
        pulls.append([(getattr(cal, n) - TRUE[n]) / cal.sigma(n) for n in names])
    pulls = np.array(pulls)
    within = np.mean(np.abs(pulls) < 2.0, axis=0)
    assert np.all(within >= 0.8), within                  # 95 % expected; 24 seeds
    assert np.all(np.abs(pulls.mean(axis=0)) < 0.6), pulls.mean(axis=0)
    assert np.all((pulls.std(axis=0) > 0.6) & (pulls.std(axis=0) < 1.5)), pulls.std(axis=0)


def test_a_marker_off_the_axle_is_fitted_not_read_as_wrong_wheels(short_run):
    _, (poses, cmds) = short_run
    d = np.array([0.012, -0.005])                       # tracked point in base_link
    moved = poses.copy()
    c, s = np.cos(poses[:, 3]), np.sin(poses[:, 3])
    moved[:, 1] += c * d[0] - s * d[1]
    moved[:, 2] += s * d[0] + c * d[1]
    cal = fit(moved, cmds)
    assert cal.marker_offset_x_m == pytest.approx(d[0], abs=1e-5)
    assert cal.marker_offset_y_m == pytest.approx(d[1], abs=1e-5)
    assert cal.wheel_separation_m == pytest.approx(TRUE['wheel_separation_m'], rel=1e-4)


def test_a_mocap_glitch_is_rejected(short_run):
    _, (poses, cmds) = short_run
    rng = np.random.default_rng(3)
    noisy = poses.copy()
    noisy[:, 1:3] += NOISE_M * rng.standard_normal((len(poses), 2))
    noisy[:, 3] += NOISE_RAD * rng.standard_normal(len(poses))
    noisy[1000, 1] += 0.05                              # one 5 cm jump
    cal = fit(noisy, cmds)
    assert cal.n_rejected >= 1
    assert abs(cal.wheel_separation_m - TRUE['wheel_separation_m']) <= 3 * cal.sigma(
        'wheel_separation_m')


def test_standing_still_cannot_calibrate():
    t = np.arange(0.0, 10.0, 0.01)
    z = np.zeros_like(t)
    with pytest.raises(WheelCalibrationError, match='drive the calibration routine'):
        fit_wheel_geometry(t, z, z, z, t, z, z, BELIEVED)


@pytest.mark.parametrize('change, match', [
    (lambda a: a.update(yaw_rad=a['yaw_rad'][:-1]), r'yaw_rad has \d+ samples'),
    (lambda a: a['x_m'].__setitem__(5, np.nan), r'x_m\[5\] is not finite'),
    (lambda a: a['t_s'].__setitem__(5, 0.0), 't_s must increase'),
    (lambda a: a['cmd_t_s'].__setitem__(3, 0.0), 'cmd_t_s must increase'),
    (lambda a: a.update(left_radps=np.zeros((2, 2))), 'left_radps must be a 1-D array'),
])
def test_malformed_arrays_name_the_field(change, match):
    t = np.arange(0.0, 2.0, 0.01)
    a = {'t_s': t.copy(), 'x_m': t * 0.1, 'y_m': 0 * t, 'yaw_rad': 0 * t,
         'cmd_t_s': t.copy(), 'left_radps': 0 * t + 5, 'right_radps': 0 * t + 5}
    change(a)
    with pytest.raises(ValueError, match=match):
        fit_wheel_geometry(**a, prior=BELIEVED)


# --- robot files and the CLI -----------------------------------------------------------------
def test_calibrated_robot_file_keeps_everything_else(short_run):
    _, (poses, cmds) = short_run
    cal = fit(poses, cmds)
    path = resolve_config('robots', 'lab_vehicle')
    text = calibrated_robot_text(path.read_text(), cal, 'test')
    doc = yaml.safe_load(text)['/**']['ros__parameters']['robot']
    before = yaml.safe_load(path.read_text())['/**']['ros__parameters']['robot']
    for k, v in before.items():
        if k not in ('wheel_radius_m', 'wheel_separation_m'):
            assert doc[k] == v, k
    assert doc['wheel_radius_left_m'] == pytest.approx(cal.wheel_radius_left_m, rel=1e-6)
    assert doc['wheel_radius_m'] == pytest.approx(cal.wheel_radius_m, rel=1e-6)
    assert doc['wheel_separation_sigma_m'] == pytest.approx(cal.sigma('wheel_separation_m'),
                                                            rel=1e-3)
    assert '# max_wheel_speed_radps' not in text and '≈ 290 rpm gear motor' in text
    assert 'gr-calibrate wheels (was 0.016)' in text


def test_robot_file_errors_name_the_field(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    robot:\n      wheel_radius_m: -1\n')
    with pytest.raises(ValueError, match=r'robot.wheel_radius_m must be a positive number, '
                       'got -1'):
        read_robot_geometry(bad)


def _write_csv(path, poses, cmds, twist=False):
    cols = ['t_s', 'x_m', 'y_m', 'yaw_rad'] + (['v_mps', 'omega_radps'] if twist
                                               else ['left_radps', 'right_radps'])
    rows = [(p[0], p[1], p[2], p[3], '', '') for p in poses]
    if twist:
        v, w = BELIEVED.twist(cmds[:, 1], cmds[:, 2])
        rows += [(c[0], '', '', '', a, b) for c, a, b in zip(cmds, v, w)]
    else:
        rows += [(c[0], '', '', '', c[1], c[2]) for c in cmds]
    rows.sort(key=lambda r: r[0])
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(rows)


@pytest.mark.parametrize('twist', [False, True])
def test_cli_round_trip_from_csv_writes_the_calibrated_robot(short_run, tmp_path, capsys,
                                                             twist):
    _, (poses, cmds) = short_run
    src = tmp_path / 'routine.csv'
    _write_csv(src, poses, cmds, twist)
    out = tmp_path / 'calibrated.yaml'
    assert main(['wheels', str(src), '--robot', 'lab_vehicle', '-o', str(out)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s['calibration'] == 'wheels' and s['commands'] == ('cmd_vel' if twist
                                                              else 'wheel_speeds')
    robot = yaml.safe_load(out.read_text())['/**']['ros__parameters']['robot']
    for k in ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_separation_m'):
        assert robot[k] == pytest.approx(TRUE[k], rel=2e-5), k
    assert robot['wheel_radius_m'] == pytest.approx(
        0.5 * (TRUE['wheel_radius_left_m'] + TRUE['wheel_radius_right_m']), rel=2e-5)
    assert all(robot[k] > 0 for k in ('wheel_radius_left_sigma_m', 'wheel_radius_right_sigma_m',
                                      'wheel_separation_sigma_m'))
    _, geo = read_robot_geometry(out)                   # the written file reads back
    assert geo.wheel_radius_left_m == pytest.approx(TRUE['wheel_radius_left_m'], rel=2e-5)


def test_cli_reads_an_mcap_bag_of_poses_and_wheel_speeds(short_run, tmp_path, capsys):
    from gr_common.core.msgdefs import message_definition
    from mcap_ros2.writer import Writer
    _, (poses, cmds) = short_run
    bag = tmp_path / 'bag'
    bag.mkdir()
    t0 = 1000.0
    with open(bag / 'bag_0.mcap', 'wb') as fh:
        w = Writer(fh)
        ps = w.register_msgdef('geometry_msgs/msg/PoseStamped',
                               message_definition('geometry_msgs/msg/PoseStamped')[1])
        ws = w.register_msgdef('std_msgs/msg/Float64MultiArray',
                               message_definition('std_msgs/msg/Float64MultiArray')[1])
        events = [(p[0], 'p', p) for p in poses] + [(c[0], 'c', c) for c in cmds]
        events.sort(key=lambda e: (e[0], e[1]))
        for t, kind, e in events:
            t_ns = int(round((t0 + t) * 1e9))
            if kind == 'p':
                msg = {'header': {'stamp': {'sec': t_ns // 10 ** 9, 'nanosec': t_ns % 10 ** 9},
                                  'frame_id': 'membrane'},
                       'pose': {'position': {'x': e[1], 'y': e[2], 'z': 0.0},
                                'orientation': {'x': 0.0, 'y': 0.0, 'z': math.sin(e[3] / 2),
                                                'w': math.cos(e[3] / 2)}}}
                w.write_message('/gr/mocap/pose', ps, msg, log_time=t_ns, publish_time=t_ns)
            else:
                msg = {'layout': {'dim': [], 'data_offset': 0}, 'data': [e[1], e[2]]}
                w.write_message('/gr/wheel_speeds', ws, msg, log_time=t_ns, publish_time=t_ns)
        w.finish()
    assert main(['wheels', str(bag)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s['commands'] == 'wheel_speeds' and s['output'] is None
    assert s['wheel_separation_m'] == pytest.approx(TRUE['wheel_separation_m'], rel=2e-5)
    assert s['wheel_radius_m'] == pytest.approx(
        0.5 * (TRUE['wheel_radius_left_m'] + TRUE['wheel_radius_right_m']), rel=2e-5)


def test_cli_errors_name_the_missing_column_and_exit_2(tmp_path, capsys):
    src = tmp_path / 'poses.csv'
    with open(src, 'w') as fh:
        fh.write('t_s,x_m,y_m\n0,0,0\n1,0,0\n')
    assert main(['wheels', str(src)]) == 2
    assert 'missing yaw_rad' in capsys.readouterr().err
    with open(src, 'w') as fh:
        fh.write('t_s,x_m,y_m,yaw_rad\n0,0,0,0\n1,0,0,0\n')
    assert main(['wheels', str(src)]) == 2
    assert 'needs commands' in capsys.readouterr().err
    assert main(['wheels', str(src), '--robot', str(tmp_path / 'nope.yaml')]) == 2
    assert 'no robot file' in capsys.readouterr().err
