"""The membrane geometry Ψ² = 1 + z'² in the dynamics (issue 3 items 1, 5; Eqs. reformulate1/2,
geo1–geo3, GGeo1/2, match1/2, k1/k2), by invariants and independent polar references."""
import math

from gr_membrane_model.core.dynamics import (geodesic_invariants, geodesic_rhs,
                                             geodesic_rhs_psi, MembraneDrive,
                                             simulate_geodesic, simulate_vehicle,
                                             simulate_vehicle_batch, vehicle_rhs)
from gr_membrane_model.core.membrane_profile import flat_floor
from gr_membrane_model.core.metrics import (lab_membrane_analytic, make_metric,
                                            MembraneEmergentMetric, parabolic_membrane)
from gr_membrane_model.core.programming import program_metric
import numpy as np
import pytest
from scipy.integrate import solve_ivp

# a deep parabolic sag (z' up to 0.5 at the rim, Ψ² up to 1.25) makes the Ψ terms large
DEEP = parabolic_membrane(sag_depth_m=0.3, radius_m=1.2, k_coefficient=0.7)


@pytest.fixture(scope='module')
def deep_metric():
    return MembraneEmergentMetric(v_mps=0.5, membrane=DEEP)


@pytest.fixture(scope='module')
def lab_metric():
    # fast enough that its orbits stay away from the actuator's narrow centre (r 0.6–0.92 m)
    return MembraneEmergentMetric(v_mps=0.7, membrane=lab_membrane_analytic())


@pytest.fixture(scope='module')
def paper():
    return program_metric(make_metric('schwarzschild_paper', r_s_m=0.0031), 0.05, 0.225)


# ------------------------------------------------------------------ geodesics with Ψ


@pytest.mark.parametrize('which, r0, heading_deg, n_orbits', [
    ('deep_metric', 0.5, 70.0, 3), ('deep_metric', 0.5, 110.0, 3), ('lab_metric', 0.6, 90.0, 1)])
def test_geodesic_with_psi_conserves_E_L_and_the_normalisation(request, which, r0,
                                                               heading_deg, n_orbits):
    metric = request.getfixturevalue(which)
    res = simulate_geodesic(metric, r0, math.radians(heading_deg), metric.v_mps,
                            n_orbits=n_orbits, t_end_s=40.0, rtol=1e-12, psi=True)
    assert res.r_m.min() > 0.05 and res.events('periapsis').size >= 2
    inv = geodesic_invariants(metric, res.extra['state'], psi=True)
    assert np.ptp(inv['E']) / abs(inv['E'][0]) < 1e-9
    assert np.ptp(inv['L']) / abs(inv['L'][0]) < 1e-9
    np.testing.assert_allclose(inv['norm'], -1.0, atol=1e-9)
    # Eq. alpha1/Phi1 at the construction energy: the geodesic keeps the surface speed v
    np.testing.assert_allclose(res.v_mps, metric.v_mps, rtol=1e-8)
    # without Ψ the normalisation (with Ψ) is violated where z' ≠ 0: Ψ really is integrated
    flat = simulate_geodesic(metric, r0, math.radians(heading_deg), metric.v_mps, t_end_s=5.0,
                             rtol=1e-10)
    assert np.max(np.abs(geodesic_invariants(metric, flat.extra['state'], psi=True)['norm']
                         + 1.0)) > 1e-6


def _polar_geodesic(metric, r0, heading, v0, lam_end):
    """Eqs. geo1–geo3 as printed, in (t, r, φ) and λ: an independent reference."""
    def fun(lam, s):
        _t, r, _phi, ut, ur, up = s
        a2, da2, p2, dp2 = metric.parts(r)
        q2, dq2 = metric.psi_parts(r)
        g_rr = p2 * q2
        d_grr = dp2 * q2 + p2 * dq2
        d_gpp = dp2 * r * r + 2.0 * p2 * r
        return [ut, ur, up, -da2 / a2 * ut * ur,
                -(da2 * ut * ut + d_grr * ur * ur - d_gpp * up * up) / (2.0 * g_rr),
                -d_gpp / (p2 * r * r) * up * ur]
    a2, p2 = metric.alpha2(r0), metric.phi2(r0)
    q = math.sqrt(metric.psi2(r0))
    ut = 1.0 / math.sqrt(a2 - p2 * v0 * v0)
    s0 = [0.0, r0, 0.0, ut, ut * v0 * math.cos(heading) / q, ut * v0 * math.sin(heading) / r0]
    return solve_ivp(fun, (0.0, lam_end), s0, method='DOP853', rtol=1e-12, atol=1e-14,
                     dense_output=True)


def test_cartesian_psi_geodesic_matches_the_polar_equations_geo1_to_geo3(deep_metric):
    th = math.radians(75.0)
    res = simulate_geodesic(deep_metric, 0.5, th, deep_metric.v_mps, t_end_s=25.0, rtol=1e-12,
                            psi=True)
    lam = res.extra['lambda']
    ref = _polar_geodesic(deep_metric, 0.5, th, deep_metric.v_mps, float(lam[-1]))
    s = ref.sol(lam)
    dist = np.hypot(s[1] * np.cos(s[2]) - res.x_m, s[1] * np.sin(s[2]) - res.y_m)
    assert np.max(dist) < 1e-8
    np.testing.assert_allclose(s[0], res.t, rtol=1e-10)


def test_psi_option_changes_nothing_where_psi_is_one_and_r_zero_still_works(paper):
    th = math.radians(75)
    a = simulate_geodesic(paper.metric, 0.3, th, paper.v_mps(0.3), n_orbits=3, rtol=1e-11)
    b = simulate_geodesic(paper.metric, 0.3, th, paper.v_mps(0.3), n_orbits=3, rtol=1e-11,
                          psi=True)
    # (another code path: equal to rounding, not bit for bit; docs/testing.md, "Floats")
    np.testing.assert_allclose(b.x_m, a.x_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.y_m, a.y_m, rtol=0, atol=1e-12)
    # the general Ψ form itself reduces to the flat one where Ψ² = 1, (Ψ²)' = 0
    s = np.array([0.0, 0.21, -0.13, 1.3, 0.05, 0.17])
    np.testing.assert_allclose(geodesic_rhs_psi(paper.metric)(0.0, s),
                               geodesic_rhs(paper.metric)(0.0, s), rtol=1e-13, atol=1e-16)
    # straight through the centre of flat space with the Ψ form
    g = simulate_geodesic(make_metric('flat'), 0.3, math.pi, 0.2, t_end_s=4.0, n_samples=50,
                          psi=True)
    np.testing.assert_allclose(g.x_m, 0.3 - 0.2 * g.t, atol=1e-12)
    np.testing.assert_allclose(g.y_m, 0.0, atol=1e-12)
    # and through the (smooth, z'(0) = 0) centre of a membrane metric: finite, still normalised
    m = MembraneEmergentMetric(v_mps=0.3, membrane=DEEP)
    fun = geodesic_rhs(m, psi=True)
    assert np.all(np.isfinite(fun(0.0, np.array([0.0, 0.0, 0.0, 1.2, 0.1, 0.05]))))
    g = simulate_geodesic(m, 0.3, math.pi, 0.3, t_end_s=2.0, n_samples=50, rtol=1e-12, psi=True)
    assert g.x_m.min() < -0.1                                   # it went through r = 0
    np.testing.assert_allclose(g.y_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(geodesic_invariants(m, g.extra['state'], psi=True)['norm'], -1.0,
                               atol=1e-9)


# ------------------------------------------------------------------ the vehicle with Ψ


def test_vehicle_on_a_flat_floor_reproduces_the_flat_law(paper):
    th = math.radians(70)
    a = simulate_vehicle(paper, 0.3, th, t_end_s=30.0, n_samples=500)
    b = simulate_vehicle(paper, 0.3, th, t_end_s=30.0, n_samples=500, membrane=flat_floor())
    # (the membrane's zero terms are another code path: equal to rounding, not bit for bit)
    np.testing.assert_allclose(b.x_m, a.x_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.y_m, a.y_m, rtol=0, atol=1e-12)
    r0, hd = np.array([0.25, 0.35]), np.radians([70.0, 100.0])
    ba = simulate_vehicle_batch(paper, r0, hd, t_end_s=10.0, n_samples=11)
    bb = simulate_vehicle_batch(paper, r0, hd, t_end_s=10.0, n_samples=11, membrane=flat_floor())
    np.testing.assert_allclose(bb['x_m'], ba['x_m'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(bb['y_m'], ba['y_m'], rtol=0, atol=1e-12)


def test_vehicle_keeps_the_surface_speed_v_of_r(paper):
    # a programmed v(r) (not constant) driven on the deep sag
    res = simulate_vehicle(paper, 0.3, math.radians(60), t_end_s=40.0, n_samples=40001,
                           membrane=DEEP)
    t, x, y = res.t, res.x_m, res.y_m
    vx, vy = np.gradient(x, t), np.gradient(y, t)
    r = np.hypot(x, y)
    rdot = (x * vx + y * vy) / r
    surface2 = vx**2 + vy**2 + DEEP.dz_dr(r) ** 2 * rdot**2          # Ψ² ṙ² + r² φ̇²
    np.testing.assert_allclose(np.sqrt(surface2)[1:-1], paper.v_mps(r[1:-1]), rtol=1e-5)
    assert np.max(DEEP.dz_dr(r) ** 2) > 0.01                          # Ψ is not negligible
    # the stacked path is the same law
    batch = simulate_vehicle_batch(paper, [0.3], [math.radians(60)], t_end_s=40.0,
                                   n_samples=11, membrane=DEEP)
    np.testing.assert_allclose(batch['x_m'][0], np.interp(batch['t'], t, x), atol=1e-7)
    fun = vehicle_rhs(paper, membrane=DEEP)
    s = np.array([0.2, -0.1, 1.0, 0.3, 0.2, -0.4])
    one = [fun(0.0, s[[i, 2 + i, 4 + i]]) for i in (0, 1)]
    np.testing.assert_allclose(fun(0.0, s), np.concatenate(np.transpose(one)), rtol=1e-13)


def _polar_vehicle(membrane, v, r0, heading, t_end):
    """Eqs. reformulate1/2 as printed, a = k sin θ, Ψ ṙ = v cos θ, r φ̇ = v sin θ."""
    def fun(t, s):
        r, _phi, rd, pd = s
        zp, zpp = membrane.dz_dr(r), membrane.d2z_dr2(r)
        q = math.sqrt(1.0 + zp * zp)
        dq = zp * zpp / q
        sin_t, cos_t = r * pd / v, q * rd / v
        a = membrane.k_mps2(r) * sin_t
        return [rd, pd, r * pd * pd / q**2 - dq / q * rd * rd - a / q * sin_t,
                a / r * cos_t - 2.0 * rd * pd / r]
    q0 = math.sqrt(1.0 + membrane.dz_dr(r0) ** 2)
    s0 = [r0, 0.0, v * math.cos(heading) / q0, v * math.sin(heading) / r0]
    return solve_ivp(fun, (0.0, t_end), s0, method='DOP853', rtol=1e-12, atol=1e-14,
                     dense_output=True)


def test_vehicle_on_the_membrane_matches_the_polar_equations_reformulate1_2():
    th = math.radians(80.0)
    res = simulate_vehicle(MembraneDrive(DEEP, 0.5), 0.5, th, t_end_s=30.0, n_samples=301,
                           rtol=1e-12, membrane=DEEP)
    assert res.r_m.min() > 0.05
    ref = _polar_vehicle(DEEP, 0.5, 0.5, th, 30.0).sol(res.t)
    dist = np.hypot(ref[0] * np.cos(ref[1]) - res.x_m, ref[0] * np.sin(ref[1]) - res.y_m)
    assert np.max(dist) < 1e-8


@pytest.mark.parametrize('which, r0, heading_deg, n_orbits', [
    ('deep_metric', 0.5, 70.0, 3), ('deep_metric', 0.5, 110.0, 3),
    ('deep_metric', 0.3, 45.0, 3), ('lab_metric', 0.6, 90.0, 1)])
def test_vehicle_on_the_membrane_follows_the_psi_geodesic_of_its_emergent_metric(
        request, which, r0, heading_deg, n_orbits):
    metric = request.getfixturevalue(which)
    th = math.radians(heading_deg)
    geo = simulate_geodesic(metric, r0, th, metric.v_mps, n_orbits=n_orbits, t_end_s=40.0,
                            rtol=1e-12, psi=True)
    assert geo.events('periapsis').size >= 2 and geo.r_m.min() > 0.05
    drive = MembraneDrive(metric.membrane, metric.v_mps)
    veh = simulate_vehicle(drive, r0, th, t_end_s=float(geo.t[-1]) * 1.0001, rtol=1e-12,
                           dense_output=True, membrane=metric.membrane)
    xy = veh.sol(geo.t)
    assert np.max(np.hypot(xy[0] - geo.x_m, xy[1] - geo.y_m)) <= 1e-8
    # the flat-ground law with the same k misses it: the Ψ terms are what make the match
    flat = simulate_vehicle(drive, r0, th, t_end_s=float(geo.t[-1]) * 1.0001, rtol=1e-10,
                            dense_output=True)
    xy = flat.sol(geo.t)
    assert np.max(np.hypot(xy[0] - geo.x_m, xy[1] - geo.y_m)) > 1e-4
