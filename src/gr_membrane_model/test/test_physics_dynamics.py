"""Dynamics and orbit analysis by invariants and independent references (issue 3 items 5, 6, 9)."""
import math

from gr_membrane_model.core.dynamics import (geodesic_invariants, simulate_geodesic,
                                             simulate_marble, simulate_vehicle, vehicle_rhs)
from gr_membrane_model.core.metrics import make_metric, parabolic_membrane
from gr_membrane_model.core.orbits import (analyze_orbit, analyze_result, kepler_fit,
                                           precession_from_turning_points, precession_quadrature,
                                           precession_slope, precession_sweep,
                                           schwarzschild_precession, turning_point_args)
from gr_membrane_model.core.programming import program_metric
import numpy as np
import pytest

RS = 0.0031


@pytest.fixture(scope='module')
def paper():
    return program_metric(make_metric('schwarzschild_paper', r_s_m=RS), 0.05, 0.225)


@pytest.fixture(scope='module')
def isotropic():
    return program_metric(make_metric('schwarzschild_isotropic', r_s_m=RS), 0.05, 0.225)


@pytest.fixture(scope='module')
def membrane():
    # the parabolic sag: its orbits are well conditioned (on the lab model at 0.2 m/s the
    # vehicle loops on ~4 cm circles and grazes r = 0, where trajectories diverge)
    return program_metric(make_metric('membrane_emergent', v_mps=0.2), 0.3, 0.2, r_min_m=0.0,
                          r_max_m=1.2)


def test_quadrature_reproduces_the_schwarzschild_reference_value():
    assert schwarzschild_precession(RS, 0.3, 0.3) == pytest.approx(0.1098505426, rel=1e-9)


def test_geodesic_conserves_energy_and_angular_momentum(paper):
    res = simulate_geodesic(paper.metric, 0.3, math.radians(75), paper.v_mps(0.3), n_orbits=10,
                            rtol=1e-11)
    inv = geodesic_invariants(paper.metric, res.extra['state'])
    assert np.ptp(inv['E']) / abs(inv['E'][0]) < 1e-9
    assert np.ptp(inv['L']) / abs(inv['L'][0]) < 1e-9
    np.testing.assert_allclose(inv['norm'], -1.0, atol=1e-9)
    # the programmed energy is the geodesic's energy
    assert inv['E'][0] == pytest.approx(paper.energy, rel=1e-12)


def test_vehicle_speed_equals_the_programmed_speed_everywhere(paper):
    res = simulate_vehicle(paper, 0.3, math.radians(60), t_end_s=80.0, n_samples=40001)
    v_fd = np.hypot(np.gradient(res.x_m, res.t), np.gradient(res.y_m, res.t))[1:-1]
    np.testing.assert_allclose(v_fd, paper.v_mps(res.r_m[1:-1]), rtol=1e-5)
    fun = vehicle_rhs(paper)
    s = np.array([0.2, -0.1, 1.0])
    d = fun(0.0, s)
    assert math.hypot(d[0], d[1]) == pytest.approx(paper.v_mps(math.hypot(0.2, 0.1)), rel=1e-14)


def test_flat_spacetime_gives_straight_lines_through_the_centre():
    flat = program_metric(make_metric('flat'), 0.3, 0.2, r_min_m=0.0, r_max_m=1.2)
    for heading in (math.radians(30), math.pi):          # π: straight through r = 0
        res = simulate_vehicle(flat, 0.3, heading, t_end_s=4.0, n_samples=200)
        d = np.stack([res.x_m - 0.3, res.y_m])
        cross = d[0] * math.sin(heading) - d[1] * math.cos(heading)
        assert np.max(np.abs(cross)) < 1e-12
        np.testing.assert_allclose(np.hypot(*d), 0.2 * res.t, rtol=1e-12, atol=1e-14)
    g = simulate_geodesic(make_metric('flat'), 0.3, math.pi, 0.2, t_end_s=4.0, n_samples=50)
    np.testing.assert_allclose(g.x_m, 0.3 - 0.2 * g.t, atol=1e-12)
    np.testing.assert_allclose(g.y_m, 0.0, atol=1e-12)


def test_circular_orbit_keeps_constant_radius(isotropic):
    from scipy.optimize import brentq
    # circular where the turning k equals the centripetal V/r
    r_c = brentq(lambda r: isotropic.k_mps2(r) - isotropic.V(r) / r, 0.05, 0.9)
    res = simulate_vehicle(isotropic, r_c, math.pi / 2, t_end_s=200.0, n_samples=500)
    assert np.max(np.abs(res.r_m - r_c)) < 1e-8 * r_c


@pytest.mark.parametrize('name, r0, heading_deg', [
    ('paper', 0.3, 80.0), ('isotropic', 0.3, 70.0), ('membrane', 0.4, 60.0)])
def test_vehicle_follows_the_geodesic_of_the_programmed_metric(request, name, r0, heading_deg):
    prog = request.getfixturevalue(name)
    th = math.radians(heading_deg)
    geo = simulate_geodesic(prog.metric, r0, th, prog.v_mps(r0), n_orbits=10, rtol=1e-12)
    assert geo.events('periapsis').size == 11
    veh = simulate_vehicle(prog, r0, th, t_end_s=float(geo.t[-1]) * 1.0001, rtol=1e-12,
                           dense_output=True)
    xy = veh.sol(geo.t)
    dist = np.hypot(xy[0] - geo.x_m, xy[1] - geo.y_m)
    assert np.max(dist) <= 1e-6


@pytest.mark.parametrize('name', ['paper', 'isotropic'])
def test_precession_equals_the_quadrature_reference(request, name):
    prog = request.getfixturevalue(name)
    th = math.radians(75)
    ref = precession_quadrature(prog.metric, prog.energy, prog.angular_momentum(0.3, th), 0.3)
    found = precession_quadrature(prog.metric, prog.energy, prog.angular_momentum(0.3, th))
    assert found['precession_rad'] == pytest.approx(ref['precession_rad'], rel=1e-11)
    veh = analyze_result(simulate_vehicle(prog, 0.3, th, n_orbits=5, rtol=1e-11))
    assert veh.precession_rad_per_orbit == pytest.approx(ref['precession_rad'], rel=1e-6)
    assert veh.radial_period_s == pytest.approx(ref['radial_period_s'], rel=1e-6)
    sweep = precession_sweep(prog.metric, prog.energy, [0.3], [th], n_periods=5)
    assert sweep['precession_rad_per_orbit'][0] == pytest.approx(ref['precession_rad'], rel=1e-6)


@pytest.mark.parametrize('kind, factor', [('schwarzschild_paper', 4.0),
                                          ('schwarzschild_isotropic', 3.0)])
def test_weak_field_precession_slope_is_4pi_for_the_paper_form_and_3pi_for_isotropic(
        kind, factor):
    metric = make_metric(kind, r_s_m=RS)
    x, y = [], []
    for A in (0.5, 0.7, 1.0, 1.5, 2.0):
        for e in (0.1, 0.2, 0.3):
            q = precession_from_turning_points(
                *turning_point_args(metric, A * (1 - e), A * (1 + e)))
            x.append(1.0 / (A * (1 - e * e)))
            y.append(q['precession_rad'])
    assert precession_slope(x, y) / (math.pi * RS) == pytest.approx(factor, rel=0.02)


def test_kepler_exponent_is_three_halves(paper):
    metric = paper.metric
    A = np.array([0.5, 0.8, 1.2, 2.0, 3.0])
    T = [precession_from_turning_points(*turning_point_args(metric, a * 0.8, a * 1.2))
         ['radial_period_s'] for a in A]
    slope, _ = kepler_fit(A, T)
    assert slope == pytest.approx(1.50, abs=0.02)


def test_capture_event_fires_for_a_plunging_orbit(paper):
    res = simulate_vehicle(paper, 0.1, math.radians(175), t_end_s=100.0, r_capture_m=0.01)
    assert res.captured and res.terminated_by == 'capture'
    assert res.status == 1
    assert res.r_m[-1] == pytest.approx(0.01, rel=1e-6)


def test_analysis_is_robust_to_measurement_noise(paper):
    th = math.radians(75)
    clean = simulate_vehicle(paper, 0.3, th, t_end_s=200.0, n_samples=8001)
    exact = analyze_orbit(clean.t, clean.x_m, clean.y_m)
    rng = np.random.default_rng(0)
    noisy = analyze_orbit(clean.t, clean.x_m + rng.normal(0, 5e-4, clean.t.size),
                          clean.y_m + rng.normal(0, 5e-4, clean.t.size))
    assert noisy.smoothed and not exact.smoothed
    assert noisy.n_orbits == exact.n_orbits >= 5
    assert noisy.semi_major_axis_m == pytest.approx(exact.semi_major_axis_m, rel=2e-3)
    assert noisy.radial_period_s == pytest.approx(exact.radial_period_s, rel=2e-3)
    assert noisy.precession_rad_per_orbit == pytest.approx(exact.precession_rad_per_orbit,
                                                           abs=0.02)


def test_marble_without_friction_conserves_its_energy_and_with_friction_slows():
    mem = parabolic_membrane()
    res = simulate_marble(mem, 0.4, math.radians(70), 0.3, t_end_s=20.0, mu=0.0, rtol=1e-11,
                          n_samples=400)
    s = res.sol(res.t)
    r = np.hypot(s[0], s[1])
    rdot = (s[0] * s[2] + s[1] * s[3]) / r
    kin = 0.7 * (s[2] ** 2 + s[3] ** 2 + (mem.dz_dr(r) * rdot) ** 2)   # (7/10)(Ψ² ṙ² + r² φ̇²)
    energy = kin + mem.g_mps2 * mem.z_m(r)
    assert np.ptp(energy) < 1e-8 * np.max(np.abs(energy))
    slow = simulate_marble(mem, 0.4, math.radians(70), 0.3, t_end_s=60.0, mu=0.08)
    assert slow.terminated_by == 'stopped' or slow.v_mps[-1] < 0.3


def test_batch_vehicle_matches_single_runs(paper):
    from gr_membrane_model.core.dynamics import simulate_vehicle_batch
    r0 = np.array([0.25, 0.3, 0.35])
    th = np.radians([70.0, 80.0, 100.0])
    batch = simulate_vehicle_batch(paper, r0, th, t_end_s=40.0, n_samples=11)
    for i in range(3):
        one = simulate_vehicle(paper, r0[i], th[i], t_end_s=40.0, t_eval=batch['t'])
        np.testing.assert_allclose(batch['x_m'][i], one.x_m, atol=1e-7)


def test_marble_loses_energy_at_the_coulomb_rate():
    # H = (7/10)(Ψ² ṙ² + r² φ̇²) + g z per unit mass; Rayleigh D = μ g v ⇒ dH/dt = −μ g v
    mem = parabolic_membrane()
    mu = 0.08
    res = simulate_marble(mem, 0.5, math.radians(80), 0.4, t_end_s=3.0, mu=mu, rtol=1e-11)
    t = np.linspace(0.0, res.t[-1], 20001)
    s = res.sol(t)
    r = np.hypot(s[0], s[1])
    rdot = (s[0] * s[2] + s[1] * s[3]) / r
    v = np.hypot(s[2], s[3])
    H = 0.7 * (v**2 + (mem.dz_dr(r) * rdot) ** 2) + mem.g_mps2 * mem.z_m(r)
    lost = mu * mem.g_mps2 * np.trapezoid(v, t)
    assert H[0] - H[-1] == pytest.approx(lost, rel=1e-6)
