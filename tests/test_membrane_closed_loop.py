"""Closed loop on membranes that steer the robot (issue 11, deliverable 6).

Every run is `gr-demo`'s own `run_demo` (in-process bringup: plant → [IMU → tilt_filter |
mocap → state] → controller → plant over real DDS on loopback, lockstep sim clock), from a
standing start, and every figure is measured against the prediction from the run's own start
(the ground-truth state once the vehicle runs on its law), as summary.json reports it.
Spacetime: the fast Schwarzschild table of closed_loop_support (r_s = 2 cm, radial period ≈
9.7 s), so that ≥ 3 radial periods fit a test; the membranes:

* designed for that spacetime (`--design`: E(r), k_mem = k), tilt-only and mocap;
* lab_spandex at constant speed (its emergent metric, membrane_emergent) outside the actuator;
* lab_spandex under the Schwarzschild program (k ≠ k_mem: the wheels add the difference) from
  a start inside the reach map (`core.reach.orbit_reach` says so first).
"""
import json
import math

from closed_loop_support import write_spacetime
import pytest

pytest.importorskip('gr_bringup.cli.bringup')


def _rel(summary, key):
    m, p = summary['measured'][key], summary['predicted'][key]
    return abs(m - p) / abs(p)


def _run(tmp_path, domain_id, **kw):
    from gr_bringup.cli.demo import run_demo
    out = tmp_path / 'run'
    s = run_demo(out, record=False, domain_id=domain_id, quiet=True, timeout_s=900.0, **kw)
    print(json.dumps(s, indent=1))
    return s, json.loads((out / 'run.json').read_text())


@pytest.fixture
def fast_spacetime(tmp_path):
    return str(write_spacetime(tmp_path / 'fast_schwarzschild.yaml'))


def test_designed_membrane_tilt_only_standing_start_follows_the_geodesic(
        tmp_path, ros_domain_id, fast_spacetime):
    # a 9.7 s orbit: IMU at 100 Hz (gr-demo's 50 Hz suits its 59 s orbit)
    s, run = _run(tmp_path, ros_domain_id, spacetime=fast_spacetime, design=True,
                  state_source='tilt', orbits=3, imu_rate_hz=100.0)
    assert s['state_source'] == 'tilt' and s['membrane'].endswith('_modulus_design')
    assert run['standing_start'] and run['orbits'] >= 3
    assert run['controller_mode_at_end'] == 'run'
    assert s['tilt_error']['r_rms_m'] <= 0.01
    assert s['tilt_error']['theta_rms_deg'] <= 2.0
    assert _rel(s, 'radial_period_s') <= 0.01
    # the 5 %: measured +2.1 % at 100 Hz (r RMS 0.24 mm, θ RMS 0.06°; mocap on the
    # same membrane +1.2 %); the run is lockstep and repeats exactly
    assert _rel(s, 'precession_rad_per_orbit') <= 0.05


def test_designed_membrane_mocap_standing_start_follows_the_geodesic(
        tmp_path, ros_domain_id, fast_spacetime):
    s, run = _run(tmp_path, ros_domain_id, spacetime=fast_spacetime, design=True,
                  state_source='mocap', orbits=3)
    assert run['standing_start'] and run['orbits'] >= 3
    assert _rel(s, 'precession_rad_per_orbit') <= 0.03
    assert _rel(s, 'radial_period_s') <= 0.005


def test_lab_spandex_at_constant_speed_orbits_outside_the_actuator(tmp_path, ros_domain_id):
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_common.core.paths import resolve_config
    actuator = load_membrane(resolve_config('membranes', 'lab_spandex')).params[
        'membrane.actuator_radius_m']
    s, run = _run(tmp_path, ros_domain_id, spacetime='membrane_emergent',
                  membrane='lab_spandex', state_source='mocap', orbits=3, r0_m=0.3,
                  heading_deg=90.0)
    assert run['orbits'] >= 3
    assert s['measured']['periapsis_m'] > 2 * actuator       # never near the actuator
    assert _rel(s, 'precession_rad_per_orbit') <= 0.03
    assert _rel(s, 'radial_period_s') <= 0.01


def test_steering_program_on_lab_spandex_inside_the_reach_map(tmp_path, ros_domain_id,
                                                              fast_spacetime):
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.reach import orbit_reach
    from gr_membrane_model.core.spacetime_file import load_spacetime
    from gr_robot_control.core.robot import load_robot
    tables = load_spacetime(fast_spacetime)
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    robot = load_robot(resolve_config('robots', 'lab_vehicle'))
    plan = orbit_reach(tables, mem, robot, 0.3, math.radians(90.0))
    assert plan.ok, plan.describe()                       # planned before it is run
    k, k_mem = float(tables.k_mps2(0.3)), float(mem.k_mps2(0.3))
    assert abs(k - k_mem) > 0.5 * k                       # the wheels steer: k ≠ k_mem
    s, run = _run(tmp_path, ros_domain_id, spacetime=fast_spacetime, membrane='lab_spandex',
                  state_source='mocap', orbits=3, r0_m=0.3, heading_deg=90.0)
    assert run['orbits'] >= 3
    assert _rel(s, 'precession_rad_per_orbit') <= 0.03
    assert _rel(s, 'radial_period_s') <= 0.01
