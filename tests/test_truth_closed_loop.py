"""Truth ≠ belief in the graph (issue 24 item 1): the plant simulates the robot × the truth file
while the controller and the plant's motor driver read the files given to them; gr-demo
records the truth it ran on."""
import json
import math

from closed_loop_support import write_flat, write_spacetime
from gr_bringup.cli.bringup import Bringup
from gr_bringup.cli.demo import run_demo
from gr_bringup.core.graph import GraphOptions
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.truth import load_truth_named, NOMINAL, TruthFileError
import numpy as np
import pytest
import yaml

START = {'initial_x_m': 0.2, 'initial_y_m': -0.1, 'initial_yaw_rad': 0.5, 'initial_v_mps': 0.15,
         'imu_rate_hz': 0.0}


def _drive_flat(tmp_path, domain_id, **opts):
    """3 sim seconds of the flat spacetime (v = 0.15 m/s, ω = 0 commanded: the feed-forward law
    alone, realization off, so the plant's own bend shows); the plant's path, its sim and the
    controller's robot parameter."""
    flat = write_flat(tmp_path / 'flat.yaml', v_mps=0.15)
    b = Bringup(GraphOptions(spacetime=str(flat), real_time_factor=4.0, plant=START,
                             controller={'realization': 'off'}, **opts),
                domain_id=domain_id, parameter_services=False)
    try:
        nodes = b.start()
        plant = nodes['plant']
        pts = []

        def done():
            pts.append(plant.sim.y[:2].copy())
            return plant.sim.t_s >= 3.0
        assert b.spin_until(done, 60.0)
        assert nodes['controller'].commands > 100
        robot = nodes['controller'].get_parameter('robot').value
        return np.array(pts), plant.sim, robot
    finally:
        b.shutdown()


def _across_m(pts):
    d = pts - np.array([0.2, -0.1])
    return d[:, 0] * math.sin(0.5) - d[:, 1] * math.cos(0.5)


def test_the_plant_drives_the_truth_and_a_driver_calibrated_to_it_drives_straight(
        tmp_path, ros_domain_id):
    world = load_truth_named('lab_tolerances')
    sl, sr = world.wheel_radius_scale
    sb = world.wheel_separation_scale
    pts, sim, robot = _drive_flat(tmp_path, ros_domain_id, truth='lab_tolerances')
    assert sim.truth_model == world and robot == 'lab_vehicle'
    # a commanded straight line, bent by the true wheels: κ = 2 (s_r − s_l) / (s_b b (s_l + s_r))
    kappa = 2 * (sr - sl) / (sb * 0.08 * (sl + sr))
    assert sim.y[4] / sim.y[3] == pytest.approx(kappa, rel=1e-6)
    assert np.max(np.abs(_across_m(pts))) > 0.01        # right of the line by > 1 cm

    cal = tmp_path / 'calibrated.yaml'       # what gr-calibrate wheels would find
    doc = yaml.safe_load(resolve_config('robots', 'lab_vehicle').read_text())
    doc['/**']['ros__parameters']['robot'].update(
        wheel_radius_left_m=0.016 * sl, wheel_radius_right_m=0.016 * sr,
        wheel_separation_m=0.08 * sb)
    cal.write_text(yaml.safe_dump(doc))
    pts, sim, robot = _drive_flat(tmp_path, ros_domain_id, truth='lab_tolerances',
                                  believed_robot=str(cal))
    assert robot == str(cal)                                  # the controller believes it too
    assert sim.true_wheel_radii_m == pytest.approx((0.016 * sl, 0.016 * sr), rel=1e-12)
    assert np.max(np.abs(_across_m(pts))) < 1e-9


def test_a_bad_truth_file_stops_the_bringup_naming_key_and_value(tmp_path, ros_domain_id):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('truth:\n  k_coefficient_scale: 0.1\n')
    b = Bringup(GraphOptions(truth=str(bad)), domain_id=ros_domain_id, parameter_services=False)
    try:
        with pytest.raises(ValueError, match=r'truth\.k_coefficient_scale must be a factor in '
                                             r'\[0\.5, 2\.0\], got 0\.1'):
            b.start()
    finally:
        b.shutdown()


def test_gr_demo_records_the_truth_it_ran_on(tmp_path, ros_domain_id):
    st = write_spacetime(tmp_path / 'st.yaml')
    summary = run_demo(tmp_path / 'run', spacetime=str(st), r0_m=0.3, heading_deg=70.0,
                       orbits=1, real_time_factor=8.0, quiet=True, timeout_s=120.0,
                       record=False, domain_id=ros_domain_id, truth='lab_tolerances')
    path = str(resolve_config('truth', 'lab_tolerances'))
    want = yaml.safe_load(open(path))['truth']
    on_disk = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert on_disk['truth'] == summary['truth'] == want != NOMINAL.as_dict()
    assert on_disk['truth_file'] == path
    run = json.loads((tmp_path / 'run' / 'run.json').read_text())
    assert run['truth_file'] == path and run['believed_robot_file'] is None
    assert summary['measured']['radial_period_s'] > 0


def test_gr_demo_refuses_a_bad_truth_file_before_running(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('truth:\n  motor_lag_scale: 1.3\n')
    with pytest.raises(TruthFileError, match=r'unknown key truth\.motor_lag_scale'):
        run_demo(tmp_path / 'run', truth=str(bad), quiet=True)
    assert not (tmp_path / 'run').exists()


def test_the_vehicle_rehearsal_runs_the_emulated_vehicle_on_the_truth(tmp_path, ros_domain_id):
    from gr_bringup.cli.vehicle_rehearsal import run_rehearsal
    st = write_spacetime(tmp_path / 'st.yaml')
    s = run_rehearsal(tmp_path / 'run', 'udp', spacetime=str(st), r0_m=0.3, heading_deg=90.0,
                      orbits=1, domain_id=ros_domain_id, quiet=True, clock='lockstep',
                      real_time_factor=0.0, truth='lab_tolerances')
    path = str(resolve_config('truth', 'lab_tolerances'))
    run = json.loads((tmp_path / 'run' / 'run.json').read_text())
    assert s['truth'] == load_truth_named(path).as_dict() and s['truth_file'] == path
    assert run['emulator']['truth_file'] == path
    # the setpoints (the file's geometry) turn the true wheels: ω'/ω = (s_l + s_r)/(2 s_b) +
    # (s_r − s_l) v / (s_b b ω), 0.98 − 0.16 /m × v/ω: 4-6 % short on this orbit (the perfect
    # twin's vehicle realises its commanded turn rate)
    assert 0.90 < run['tracking']['omega_real_over_cmd'] < 0.97, run['tracking']
