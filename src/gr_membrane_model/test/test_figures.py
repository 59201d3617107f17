"""gr-orbit figures: the physics behind each figure, then the command writes them all."""
import json
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.cli import orbit, orbit_figures
from gr_membrane_model.core.membrane_profile import load_membrane
import numpy as np
import pytest
from scipy.integrate import quad


@pytest.fixture(scope='module')
def lab():
    return load_membrane(resolve_config('membranes', 'lab_spandex'))


def test_active_vehicle_keeps_its_speed_while_the_marble_stops(lab):
    data = orbit_figures.active_vs_passive(lab, t_end_s=6.0)
    s = data['summary']
    lo, hi = s['vehicle_speed_range_mps']
    assert lo == pytest.approx(s['v0_mps'], rel=1e-3) and hi == pytest.approx(s['v0_mps'],
                                                                              rel=1e-3)
    assert data['marble'].terminated_by == 'stopped' or s['marble_final_speed_mps'] < 0.01
    assert s['marble_t_end_s'] < 6.0
    # the vehicle swings back out to its start radius every loop; the marble's swings decay
    veh, mar = data['vehicle'], data['marble']
    assert np.max(veh.r_m[veh.t > 3.0]) > 0.99 * s['r0_m']
    assert np.max(mar.r_m[mar.t > 1.5]) < 0.75 * s['r0_m']
    # a real vehicle cannot pass through the central actuator: the lab membrane's orbit at
    # 0.45 m/s stays well outside it (issue 11; the old 0.22 m cone sent it through r ≈ 0)
    assert np.min(veh.r_m) > 2 * lab.params['membrane.actuator_radius_m']
    # both start from the same state
    assert data['vehicle'].x_m[0] == data['marble'].x_m[0] == s['r0_m']


def test_orbits_near_the_horizon_are_captured_and_inside_it_repelled():
    data = orbit_figures.horizon_orbits()
    r_s = data['r_s_m']
    by_r0 = {run['r0_m']: run for run in data['outside']}
    assert by_r0[0.0045]['captured']
    assert not by_r0[0.012]['captured']
    for run in data['outside']:
        assert run['r_min_m'] >= r_s
    inside = data['inside']
    assert inside['k_at_start_mps2'] < 0                      # k < 0 inside: repulsion
    assert inside['r_max_m'] > inside['r0_m']
    assert np.max(inside['result'].r_m) < r_s


def test_speed_and_turning_paths_agree(lab):
    data = orbit_figures.speed_and_turning()
    assert data['analytic_max_rel_diff_v'] < 1e-9
    paper = data['schwarzschild_paper']['program']
    assert paper.v_mps(0.05) == pytest.approx(0.225, rel=1e-12)
    assert paper.energy ** 2 == pytest.approx(0.995266, abs=2e-6)      # physics.md reference


def test_emergent_metric_of_the_lab_membrane_follows_alpha1_phi1(lab):
    v = 0.3
    data = orbit_figures.emergent_metric(lab, speeds_mps=(v,))
    c = data['curves'][0]
    # flat at the centre (K = 0): α² = Φ² = E² (1 − v²), E = 1
    assert c['alpha2'][0] == pytest.approx(1 - v ** 2, rel=1e-12)
    assert c['phi2'][0] == pytest.approx(1 - v ** 2, rel=1e-12)
    # at the rim, K = ∫ k Ψ dr by an independent quadrature
    nodes = lab.r_table_m                       # integrate piecewise: the PCHIP is smooth inside
    big_k = sum(quad(lambda r: lab.k_mps2(r) * lab.psi(r), a, b, epsabs=1e-13)[0]
                for a, b in zip(nodes[:-1], nodes[1:]))
    u = math.exp(-big_k / v ** 2)
    assert c['alpha2'][-1] == pytest.approx(1 - v ** 2 * u, rel=1e-5)
    assert c['phi2'][-1] == pytest.approx(u * (1 - v ** 2 * u), rel=1e-4)


@pytest.mark.slow
def test_figures_command_writes_every_figure(tmp_path):
    out = tmp_path / 'figs'
    assert orbit.main(['figures', '--out', str(out), '--quick', '--no-progress']) == 0
    for name in ('fig2c_active_vs_passive', 'fig6a_speed_and_turning', 'fig6b_precession',
                 'fig6c_kepler', 'fig7_horizon', 'emergent_metric'):
        assert (out / f'{name}.png').stat().st_size > 5000, name
    doc = json.loads((out / 'figures.json').read_text())
    assert doc['fig6b_precession']['schwarzschild_paper']['weak_field_slope_over_pi_r_s'] \
        == pytest.approx(4.0, rel=0.02)
    assert doc['fig6b_precession']['schwarzschild_isotropic'][
        'weak_field_slope_over_pi_r_s'] == pytest.approx(3.0, rel=0.02)


def test_figures_command_names_a_missing_membrane(tmp_path, capsys):
    assert orbit.main(['figures', '--out', str(tmp_path), '--membrane', 'no_such']) == 1
    assert 'no membrane file' in capsys.readouterr().err
