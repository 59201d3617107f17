"""Off-diagonal (slow-rotation Kerr) programming: vehicle law a = k(sin θ + δ) vs geodesics."""
import math

from gr_membrane_model.core import offdiagonal as od
from gr_membrane_model.core.metrics import make_metric
from gr_membrane_model.core.programming import closed_form_V, k_from_V
import numpy as np
import pytest

R_S = 0.0031
SPIN = 0.5


@pytest.fixture(scope='module')
def program():
    metric = od.SlowKerrEquatorial(R_S, SPIN * R_S / 2, 'schwarzschild_paper')
    return od.program_offdiagonal(metric, 0.05, 0.225)


def test_k_and_v_reduce_to_the_diagonal_closed_form(program):
    base = make_metric('schwarzschild_paper', r_s_m=R_S)
    r = np.geomspace(0.02, 0.6, 20)
    V = closed_form_V(base, program.energy, r)
    np.testing.assert_allclose(program.V(r), V, rtol=1e-12)
    np.testing.assert_allclose(program.k_mps2(r), k_from_V(base, r, V), rtol=1e-9)
    assert program.v_mps(0.05) == pytest.approx(0.225, rel=1e-12)


def test_delta_vanishes_without_rotation_and_flips_with_the_spin():
    r = np.geomspace(0.02, 0.6, 9)
    p0 = od.program_offdiagonal(od.SlowKerrEquatorial(R_S, 0.0), 0.05, 0.225)
    assert np.all(p0.delta(r) == 0.0)
    pp = od.program_offdiagonal(od.SlowKerrEquatorial(R_S, 7e-4), 0.05, 0.225)
    pm = od.program_offdiagonal(od.SlowKerrEquatorial(R_S, -7e-4), 0.05, 0.225)
    np.testing.assert_allclose(pp.delta(r), -pm.delta(r), rtol=1e-12)
    assert np.all(pp.delta(r) != 0)


def test_the_jacobi_timing_equals_the_speed_from_the_mass_shell(program):
    th = np.linspace(-math.pi, math.pi, 13)
    r = np.full(th.shape, 0.1)
    np.testing.assert_allclose(program.geodesic_speed(r, th),
                               od._geodesic_speed_from_metric(program, r, th), rtol=1e-12)


def test_path_residual_is_second_order_in_the_spin(program):
    # the vehicle's path curvature matches the geodesic's to O(ε), ε = g_tφ²/(α²Φ²r²) = O(a²)
    r = np.array([0.05, 0.1, 0.3])
    for ri in r:
        res = od.match_residuals(program, [ri])
        assert res['curvature_rel'] < 5.0 * program.anisotropy(ri)
    half = od.program_offdiagonal(od.SlowKerrEquatorial(R_S, SPIN * R_S / 4), 0.05, 0.225)
    ratio = (od.match_residuals(program, [0.05])['curvature_rel']
             / od.match_residuals(half, [0.05])['curvature_rel'])
    assert ratio == pytest.approx(4.0, rel=0.1)          # halving a quarters the residual


def test_timing_residual_is_first_order_and_bounded(program):
    r = np.array([0.05, 0.1, 0.3])
    for ri in r:
        res = od.match_residuals(program, [ri])
        bound = abs(program.metric.g_tphi(ri)) * program.v_mps(ri) / (
            program.metric.alpha2(ri) * ri)
        assert 0.5 * bound < res['speed_rel'] < 1.5 * bound


def test_without_rotation_the_match_is_exact():
    p0 = od.program_offdiagonal(od.SlowKerrEquatorial(R_S, 0.0), 0.05, 0.225)
    res = od.match_residuals(p0, [0.03, 0.1, 0.4])
    assert res['curvature_rel'] < 1e-8 and res['speed_rel'] < 1e-12


@pytest.mark.parametrize('heading_deg', [90.0, -90.0, 60.0])
def test_vehicle_orbit_equals_the_geodesic_orbit_and_the_quadrature(program, heading_deg):
    th = math.radians(heading_deg)
    veh = od.orbit_by_phi(program, 0.3, th, 3, model='vehicle', n_samples=400)
    geo = od.orbit_by_phi(program, 0.3, th, 3, model='geodesic', n_samples=400)
    quad = od.precession_quadrature(program, 0.3, th)
    assert np.max(np.abs(veh['r_m'] - geo['r_m'])) < 1e-6
    # the vehicle's path differs from the geodesic's only at O(a²): 6.5e-7 here (χ = 0.5)
    assert veh['precession_rad_per_orbit'] == pytest.approx(quad['precession_rad_per_orbit'],
                                                            rel=2e-6)
    assert geo['precession_rad_per_orbit'] == pytest.approx(quad['precession_rad_per_orbit'],
                                                            rel=1e-7)
    # timing differs at O(a): the vehicle's clock drifts, but only slightly
    drift = np.max(np.abs(veh['t_s'] - geo['t_s'])) / veh['t_s'][-1]
    assert drift < 1e-3


def test_prograde_and_retrograde_orbits_precess_differently(program):
    pro = od.precession_quadrature(program, 0.3, math.radians(90.0))
    retro = od.precession_quadrature(program, 0.3, math.radians(-90.0))
    split = retro['precession_rad_per_orbit'] - pro['precession_rad_per_orbit']
    assert split > 0                                   # frame dragging helps prograde orbits
    lt = od.lense_thirring_split(program.metric, 0.5 * (pro['latus_rectum_m']
                                                        + retro['latus_rectum_m']))
    assert split == pytest.approx(lt, rel=0.15)        # weak-field Lense–Thirring


def test_a_non_rotating_program_has_mirror_symmetric_orbits():
    p0 = od.program_offdiagonal(od.SlowKerrEquatorial(R_S, 0.0), 0.05, 0.225)
    pro = od.precession_quadrature(p0, 0.3, math.radians(90.0))
    retro = od.precession_quadrature(p0, 0.3, math.radians(-90.0))
    assert pro['precession_rad_per_orbit'] == pytest.approx(retro['precession_rad_per_orbit'],
                                                            rel=1e-9)


def test_bad_constants_and_unrealizable_points_raise_named_errors(program):
    with pytest.raises(od.OffDiagonalError, match='a_m must satisfy'):
        od.SlowKerrEquatorial(R_S, R_S)
    with pytest.raises(od.OffDiagonalError, match='base must be one of'):
        od.SlowKerrEquatorial(R_S, 0.0, 'flat')
    with pytest.raises(od.OffDiagonalError, match='outside the programmable region'):
        program.k_mps2(1.0)                 # beyond the edge α² = E² of the paper form
    with pytest.raises(od.OffDiagonalError, match='not realizable'):
        od.program_offdiagonal(od.SlowKerrEquatorial(R_S, 0.0), 0.05, 2.0)


def test_tables_carry_delta_and_the_residuals():
    p = od.offdiagonal_tables(n=200)
    assert p['spacetime.r_max_m'] < 0.66         # the paper form's edge α² = E² at r_s/(1 − E²)
    n = len(p['spacetime.r_table_m'])
    assert n == len(p['spacetime.v_table_mps']) == len(p['spacetime.delta_table'])
    r = np.asarray(p['spacetime.r_table_m'])
    assert np.all(np.diff(r) > 0) and np.all(np.asarray(p['spacetime.v_table_mps']) > 0)
    assert p['spacetime.match.curvature_residual_rel'] < 1e-2
    assert p['spacetime.metric.kind'] == 'kerr_slow_equatorial'
