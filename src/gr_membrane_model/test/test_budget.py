"""gr-spacetime budget and core.budget (issue 24, item 4: the error budget)."""
from dataclasses import dataclass
import json
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.cli.spacetime import main
from gr_membrane_model.core.budget import (budget, calibration_sigma, CalibrationSigma,
                                           expected_accuracy, noise_runs, Perturbation,
                                           perturbed_orbit, rss, simulate_law, SOURCES,
                                           tilt_radius_m)
from gr_membrane_model.core.dynamics import simulate_vehicle
from gr_membrane_model.core.membrane_profile import load_membrane_named
from gr_membrane_model.core.orbits import analyze_result
from gr_membrane_model.core.spacetime_file import load_spacetime
import numpy as np
import pytest

# issue 24's table: (spacetime, r0, heading°, precession/orbit, radius 1 mm (speed read there),
# speed 1e-3 above, normal acceleration 1 % above), each (precession change, period change)
ISSUE_ROWS = [
    ('schwarzschild_isotropic', 0.42, 100.0, 0.062, (0.42, -0.0019), (-0.21, 0.0009),
     (1.06, -0.0097)),
    ('schwarzschild_isotropic', 0.12, 100.0, 0.146, (0.31, -0.0012), (-0.092, 0.0003),
     (0.46, -0.0065)),
    ('schwarzschild_strong', 0.3, 95.0, 0.912, (0.082, -0.0031), (-0.025, 0.0008),
     (0.128, -0.0089)),
]


def _tables(name):
    return load_spacetime(resolve_config('spacetimes', name))


@dataclass(frozen=True)
class _Law:
    """An independent source for dynamics.simulate_vehicle: the tables' v, k, shifted/scaled."""

    tables: object
    shift_m: float = 0.0
    v_scale: float = 1.0
    k_scale: float = 1.0

    @property
    def r_min_m(self):
        return self.tables.r_min_m

    @property
    def r_max_m(self):
        return self.tables.r_max_m - abs(self.shift_m)

    def v_mps(self, r):
        return self.v_scale * self.tables._v(np.asarray(r) + self.shift_m)

    def k_mps2(self, r):
        return self.k_scale * self.tables._k(np.asarray(r) + self.shift_m)


def _reference(law, r0, heading_deg):
    res = simulate_vehicle(law, r0, math.radians(heading_deg), n_orbits=3, t_end_s=1e4,
                           dense_output=True, n_samples=4000)
    st = analyze_result(res)
    return st.precession_rad_per_orbit, st.radial_period_s


@pytest.mark.parametrize('row', ISSUE_ROWS, ids=lambda r: f'{r[0]}-{r[1]}')
def test_the_issue_table_is_reproduced_within_20_percent(row):
    name, r0, hdg, prec, radius, speed, turn = row
    t = _tables(name)
    p0, T0 = perturbed_orbit(t, None, r0, math.radians(hdg), 'speed_scale', 0.0)
    assert p0 == pytest.approx(prec, rel=0.02)
    for source, size, (want_p, want_T) in (('speed_radius_bias_m', 1e-3, radius),
                                           ('speed_scale', 1e-3, speed),
                                           ('turn_scale', 1e-2, turn)):
        p, T = perturbed_orbit(t, None, r0, math.radians(hdg), source, size)
        assert p / p0 - 1 == pytest.approx(want_p, rel=0.2), source
        assert T / T0 - 1 == pytest.approx(want_T, rel=0.2), source


def test_zero_perturbation_is_the_planned_orbit_of_the_vehicle_integrator():
    t = _tables('schwarzschild_strong')
    fig = simulate_law(t, None, 0.3, math.radians(95))
    p_ref, T_ref = _reference(t, 0.3, 95)
    assert fig.precession_rad_per_orbit == pytest.approx(p_ref, rel=1e-7)
    assert fig.radial_period_s == pytest.approx(T_ref, rel=1e-8)
    for source in ('radius_bias_m', 'heading_bias_rad', 'latency_s', 'curvature_bias_per_m'):
        p, T = perturbed_orbit(t, None, 0.3, math.radians(95), source, 0.0)
        assert (p, T) == pytest.approx((fig.precession_rad_per_orbit, fig.radial_period_s),
                                       rel=1e-12)


@pytest.mark.parametrize('pert, law', [
    (Perturbation(radius_bias_m=2e-3), {'shift_m': 2e-3}),
    (Perturbation(speed_scale=3e-3), {'v_scale': 1.003}),
    (Perturbation(turn_scale=-5e-3), {'k_scale': 0.995}),
], ids=['radius', 'speed', 'turn'])
def test_state_and_scale_errors_equal_a_changed_table_in_the_vehicle_integrator(pert, law):
    # independent reference: the same error written as another law for dynamics.vehicle_rhs
    t = _tables('schwarzschild_isotropic')
    fig = simulate_law(t, None, 0.42, math.radians(100), pert)
    p_ref, T_ref = _reference(_Law(t, **law), 0.42, 100)
    assert fig.precession_rad_per_orbit == pytest.approx(p_ref, rel=1e-6)
    assert fig.radial_period_s == pytest.approx(T_ref, rel=1e-8)


@pytest.fixture(scope='module')
def flat_budget():
    t = _tables('schwarzschild_strong')
    return budget(t, None, 0.3, math.radians(95), noise_seeds=3,
                  robot_sigma=CalibrationSigma(wheel_radius_left_rel=0.002,
                                               wheel_radius_right_rel=0.003,
                                               wheel_separation_rel=0.01))


def test_a_flat_floor_has_no_membrane_sensitivity_and_says_so(flat_budget):
    for src in ('k_coefficient_scale', 'membrane_depth_scale'):
        s = flat_budget.sensitivity[src]
        assert s.precession_rel == 0.0 and s.period_rel == 0.0
        assert 'flat floor' in s.note
        assert math.isinf(flat_budget.tolerance[src])
        assert flat_budget.as_dict()['tolerance'][src] is None
    assert flat_budget.expected['contributions']['k_coefficient']['precession_rel'] == 0.0


def test_tolerance_times_sensitivity_is_the_target(flat_budget):
    for src, tol in flat_budget.tolerance.items():
        s = flat_budget.sensitivity[src].precession_rel
        if s:
            assert tol * abs(s) == pytest.approx(0.03, rel=1e-12), src


def test_expected_accuracy_is_the_root_sum_square_of_the_contributions(flat_budget):
    e = flat_budget.expected
    for which in ('precession_rel', 'period_rel'):
        assert e[which] == pytest.approx(rss(c[which] for c in e['contributions'].values()),
                                         rel=1e-12)
    # wheel_separation: only the wheels' turn share, −ε_b × wheel_turn_scale
    s = flat_budget.sensitivity['wheel_turn_scale'].precession_rel
    assert e['contributions']['wheel_separation']['precession_rel'] == pytest.approx(-0.01 * s)
    assert rss([3.0, 4.0]) == pytest.approx(5.0)


def test_a_wheel_radius_error_is_the_sum_of_its_three_source_terms():
    # superposition: ε_l = 1e-3 as speed ε/2, wheel turn ε and curvature −ε/b at once, against
    # the linear contribution of expected_accuracy
    t = _tables('schwarzschild_strong')
    eps, b = 1e-3, 0.08
    both = simulate_law(t, None, 0.3, math.radians(95),
                        Perturbation(speed_scale=eps / 2, wheel_turn_scale=eps,
                                     curvature_bias_per_m=-eps / b))
    nominal = simulate_law(t, None, 0.3, math.radians(95))
    bud = budget(t, None, 0.3, math.radians(95), noise_seeds=0)
    sig = CalibrationSigma(wheel_radius_left_rel=eps, wheel_separation_m=b)
    lin = expected_accuracy(bud.sensitivity, sig)['contributions']['wheel_radius_left']
    assert both.precession_rad_per_orbit / nominal.precession_rad_per_orbit - 1 == \
        pytest.approx(lin['precession_rel'], rel=0.05)


def test_the_tilt_depth_mechanism_acts_only_with_the_tilt_state_source():
    t = _tables('schwarzschild_strong')
    m = load_membrane_named('lab_spandex')
    args = (t, m, 0.3, math.radians(95))
    depth_mocap = perturbed_orbit(*args, 'membrane_depth_scale', 1e-3, state_source='mocap')
    c_mocap = perturbed_orbit(*args, 'k_coefficient_scale', 1e-3, state_source='mocap')
    depth_tilt = perturbed_orbit(*args, 'membrane_depth_scale', 1e-3, state_source='tilt')
    assert depth_mocap == pytest.approx(c_mocap, rel=1e-9)       # (1 + s_C)(1 + s_d): same
    assert abs(depth_tilt[0] - depth_mocap[0]) > 1e-3 * abs(depth_mocap[0])
    # the tilt radius reads the file's slope where it equals the true, deeper one
    for r in (0.2, 0.25, 0.3):
        rh = tilt_radius_m(m, r, 1e-3)
        assert m.dz_at(rh) == pytest.approx(1.001 * m.dz_at(r), rel=1e-10)


def test_radius_noise_is_random_with_a_clean_reference_and_vanishes_at_zero_sigma():
    t = _tables('schwarzschild_strong')
    zero = noise_runs(t, None, 0.3, math.radians(95), 0.0, [1, 2], imu_rate_hz=50.0)
    assert zero[1] == pytest.approx(zero[0], rel=1e-12) and zero[2] == zero[1]
    noisy = noise_runs(t, None, 0.3, math.radians(95), 1e-3, [1, 2], imu_rate_hz=50.0)
    assert noisy[1][0] != noisy[2][0]
    # the fixed-step clean run is the DOP853 orbit (50 Hz RK4 on a 10 s orbit)
    ref = simulate_law(t, None, 0.3, math.radians(95))
    assert noisy[0][0] == pytest.approx(ref.precession_rad_per_orbit, rel=1e-4)


def test_calibration_sigma_comes_from_the_files_where_they_give_it(tmp_path):
    f = tmp_path / 'robot.yaml'
    f.write_text('/**:\n  ros__parameters:\n    robot:\n      wheel_radius_m: 0.016\n'
                 '      wheel_radius_left_m: 0.0162\n      wheel_radius_left_sigma_m: 0.0000324\n'
                 '      wheel_separation_m: 0.08\n      wheel_separation_sigma_m: 0.0008\n')
    s = calibration_sigma(f, load_membrane_named('lab_spandex'))
    assert s.wheel_radius_left_rel == pytest.approx(0.002)
    assert s.wheel_separation_rel == pytest.approx(0.01)
    d = s.as_dict()
    assert d['wheel_radius_left_rel']['from'] == 'file'
    assert d['wheel_radius_right_rel'] == {'value': 0.01, 'from': 'assumed'}
    assert d['k_coefficient_rel']['from'] == 'assumed'
    f.write_text('/**:\n  ros__parameters:\n    robot:\n      wheel_separation_sigma_m: -1\n')
    with pytest.raises(ValueError, match='robot.wheel_separation_sigma_m'):
        calibration_sigma(f)


def test_a_start_outside_the_table_is_an_error_naming_r0(capsys):
    t = _tables('schwarzschild_isotropic')
    with pytest.raises(ValueError, match=r'r0_m must lie in the table .* got 5\.0'):
        budget(t, None, 5.0, math.radians(100))
    assert main(['budget', 'schwarzschild_isotropic', '--r0', '5', '--heading-deg', '100']) == 1
    assert 'r0_m must lie in the table' in capsys.readouterr().err
    with pytest.raises(ValueError, match='source must be one of'):
        perturbed_orbit(t, None, 0.42, 1.7, 'wheel_scale', 1e-3)
    with pytest.raises(ValueError, match="state_source='tilt' needs a membrane"):
        budget(t, None, 0.42, 1.7, state_source='tilt')


def test_the_cli_prints_the_specified_json(capsys):
    assert main(['budget', 'schwarzschild_strong', '--r0', '0.3', '--heading-deg', '95',
                 '--membrane', 'lab_spandex', '--state-source', 'tilt', '--noise-seeds', '2',
                 '--target-precession-pct', '5', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert {'sensitivity', 'tolerance', 'expected', 'orbit'} <= set(out)
    assert set(out['sensitivity']) == set(SOURCES) == set(out['tolerance'])
    for s in out['sensitivity'].values():
        assert math.isfinite(s['precession_rel']) and math.isfinite(s['period_rel'])
    assert {'precession_rad_per_orbit', 'radial_period_s', 'periapsis_m',
            'apoapsis_m'} <= set(out['orbit'])
    assert {'precession_rel', 'period_rel', 'sigma', 'contributions'} <= set(out['expected'])
    assert out['target_precession_pct'] == 5.0 and out['state_source'] == 'tilt'
    assert out['sensitivity']['k_coefficient_scale']['precession_rel'] != 0.0
    assert out['sensitivity']['tilt_noise']['imu_rate_hz'] == 50.0
    assert main(['budget', 'schwarzschild_strong', '--r0', '0.3', '--heading-deg', '95',
                 '--noise-seeds', '0']) == 0
    text = capsys.readouterr().out
    assert 'tolerance for 3 %' in text and 'root-sum-square' in text
