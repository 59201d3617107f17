"""gr-orbit sweep: weak-field precession slopes, Kepler's exponent, batch vs quadrature, CLI."""
import json
import math

from gr_membrane_model.cli import orbit, orbit_sweep
from gr_membrane_model.core.metrics import make_metric
from gr_membrane_model.core.orbits import precession_from_turning_points, turning_point_args
import numpy as np
import pytest

R_S = 0.0031


@pytest.fixture(scope='module')
def sweeps():
    return {kind: orbit_sweep.sweep(kind, R_S, np.linspace(0.5, 0.9, 5), (0.1, 0.3, 0.5),
                                    np.geomspace(0.2, 1.0, 6), 0.3, n_periods=10,
                                    progress=False)
            for kind in orbit_sweep.KINDS}


def test_weak_field_slope_of_the_paper_form_is_4_pi(sweeps):
    res = sweeps['schwarzschild_paper']
    assert min(o['A_m'] for o in res['orbits']) >= 0.5
    assert res['weak_field_slope_over_r_s'] == pytest.approx(4 * math.pi, rel=0.02)


def test_weak_field_slope_of_isotropic_schwarzschild_is_3_pi(sweeps):
    res = sweeps['schwarzschild_isotropic']
    assert res['weak_field_slope_over_r_s'] == pytest.approx(3 * math.pi, rel=0.02)
    # the GR form is close to linear already: the plain straight line agrees too
    assert res['precession_slope_over_r_s'] == pytest.approx(3 * math.pi, rel=0.02)


def test_each_precession_lies_near_its_weak_field_line(sweeps):
    for kind, c in (('schwarzschild_paper', 4.0), ('schwarzschild_isotropic', 3.0)):
        for o in sweeps[kind]['orbits']:
            ratio = o['precession_rad_per_orbit'] * o['latus_rectum_m'] / (math.pi * R_S)
            assert c < ratio < c * 1.04, (kind, o)


@pytest.mark.parametrize('kind', orbit_sweep.KINDS)
def test_kepler_exponent_is_three_halves(sweeps, kind):
    res = sweeps[kind]
    assert res['kepler_exponent'] == pytest.approx(1.50, abs=0.02)
    # and the period itself is Kepler's, T = 2π √(A³/M), to a few per cent
    for o in res['kepler_orbits']:
        kepler = 2 * math.pi * math.sqrt(o['A_m'] ** 3 / (R_S / 2))
        assert o['azimuthal_period_s'] == pytest.approx(kepler, rel=0.03)


@pytest.mark.parametrize('kind', orbit_sweep.KINDS)
def test_batch_precession_and_period_equal_the_quadrature(kind):
    metric = make_metric(kind, r_s_m=R_S)
    A, e = np.array([0.3, 0.5, 0.8]), np.array([0.3, 0.6, 0.2])
    res = orbit_sweep.orbit_batch(metric, A, e, n_periods=10)
    for i in range(A.size):
        ref = precession_from_turning_points(*turning_point_args(metric, A[i] * (1 - e[i]),
                                                                 A[i] * (1 + e[i])))
        assert res['precession_rad_per_orbit'][i] == pytest.approx(ref['precession_rad'],
                                                                   rel=1e-8)
        assert res['radial_period_s'][i] == pytest.approx(ref['radial_period_s'], rel=1e-8)
        assert res['energy'][i] == pytest.approx(ref['E'], rel=1e-12)
        # every orbit precesses by the same amount (conservative): the spread is round-off
        assert np.ptp(res['precession_each_rad'][i]) < 1e-9


def test_turning_points_that_admit_no_bound_orbit_are_rejected():
    metric = make_metric('schwarzschild_paper', r_s_m=R_S)
    with pytest.raises(ValueError, match='no bound geodesic'):
        orbit_sweep.energy_and_momentum(metric, 0.0045, 0.9)   # inside the potential barrier


def test_sweep_command_writes_json_and_figures(tmp_path, capsys):
    out = tmp_path / 'sweep'
    code = orbit.main(['sweep', '--out', str(out), '--quick', '--no-progress', '--metric',
                       'schwarzschild_paper'])
    assert code == 0
    doc = json.loads((out / 'sweep.json').read_text())
    assert set(doc['metrics']) == {'schwarzschild_paper'}
    for res in doc['metrics'].values():
        for key in ('precession_slope_over_r_s', 'weak_field_slope_over_r_s', 'kepler_exponent',
                    'orbits', 'kepler_orbits'):
            assert key in res
    for name in doc['figures']:
        assert (out / name).stat().st_size > 1000
    assert 'Kepler exponent' in capsys.readouterr().out


def test_sweep_command_rejects_bad_arguments(tmp_path, capsys):
    code = orbit.main(['sweep', '--out', str(tmp_path), '--e', '0.2,1.5', '--no-progress'])
    assert code == 1
    assert 'eccentricities must lie in (0, 1)' in capsys.readouterr().err
