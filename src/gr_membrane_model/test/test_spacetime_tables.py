"""Spacetime tables: exact precession from the tables, the interpolant and its format (issue 14).

References are independent of the tables: the long-double quadrature of the precession, the
analytic metric's geodesic, the closed-form off-diagonal vehicle law, and scipy's own
CubicSpline for the 0.1.0 format.
"""
import math
from pathlib import Path
import re

from gr_common.core.paths import resolve_config
from gr_membrane_model.cli import spacetime as spacetime_cli
from gr_membrane_model.core.dynamics import simulate_geodesic, simulate_vehicle
from gr_membrane_model.core.offdiagonal import program_of_params, vehicle_rhs
from gr_membrane_model.core.orbits import analyze_result, metric_of_tables, precession_quadrature
from gr_membrane_model.core.programming import Program
from gr_membrane_model.core.spacetime_file import (dump_spacetime, load_spacetime,
                                                   SpacetimeFileError, tables_from_parameters)
from gr_membrane_model.core.spacetime_gen import check_parameters, check_spacetime
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
import yaml

OLD = Path(__file__).resolve().parent / 'data' / 'spacetimes_0.1.0'
ALL = ['flat', 'membrane_emergent', 'schwarzschild_paper', 'schwarzschild_isotropic',
       'kerr_slow_equatorial']
N_PERIODS = 10


def _shipped(name):
    return load_spacetime(resolve_config('spacetimes', name))


def _program(tables):
    p = tables.params
    return Program(metric=metric_of_tables(tables), r0_m=p['spacetime.r0_m'],
                   v0_mps=p['spacetime.v0_mps'], energy=p['spacetime.energy'],
                   r_min_m=tables.r_min_m, r_max_m=tables.r_max_m)


def _errors_vs_exact(tables, r0, heading_deg):
    """(relative precession error vs quadrature, max distance to the geodesic [m])."""
    th = math.radians(heading_deg)
    prog = _program(tables)
    ref = precession_quadrature(prog.metric, prog.energy, prog.angular_momentum(r0, th), r0)
    geo = simulate_geodesic(prog.metric, r0, th, prog.v_mps(r0), n_orbits=N_PERIODS,
                            rtol=1e-12, n_samples=3000)
    run = simulate_vehicle(tables, r0, th, n_orbits=N_PERIODS, rtol=1e-12, dense_output=True)
    stats = analyze_result(run)
    assert stats.n_orbits == N_PERIODS
    keep = geo.t <= run.t[-1]
    xy = run.sol(geo.t[keep])
    dist = np.hypot(xy[0] - geo.x_m[keep], xy[1] - geo.y_m[keep])
    return abs(stats.precession_rad_per_orbit / ref['precession_rad'] - 1), float(dist.max())


# the lab membrane's orbits about the centre circle its circular orbit at r ≈ 1.5 cm
@pytest.mark.parametrize('name, r0, heading_deg', [
    ('schwarzschild_paper', 0.3, 80.0), ('schwarzschild_isotropic', 0.3, 70.0),
    ('membrane_emergent', 0.02, 80.0)])
def test_table_orbit_has_the_exact_precession_and_follows_the_geodesic(name, r0, heading_deg):
    prec_err, dist = _errors_vs_exact(_shipped(name), r0, heading_deg)
    assert prec_err <= 1e-6
    assert dist <= 1e-6


def test_the_0_1_0_tables_miss_the_goal_the_shipped_tables_meet():
    # the same check discriminates: the 1e-6 cubic tables are 2.6e-5 and 15 µm off
    prec_err, dist = _errors_vs_exact(load_spacetime(OLD / 'schwarzschild_paper.yaml'),
                                      0.3, 80.0)
    assert prec_err > 1e-6 and dist > 1e-6


def test_off_diagonal_table_orbit_follows_the_closed_form_vehicle_law():
    tables = _shipped('kerr_slow_equatorial')
    p = tables.params
    odp = program_of_params(p)
    r0, th = 0.3, math.radians(-70.0)                       # retrograde: δ matters most
    run = simulate_vehicle(tables, r0, th, n_orbits=N_PERIODS, rtol=1e-12, dense_output=True)
    v0 = odp.v_mps(r0)

    def periapsis(t, s):
        return s[0] * s[2] + s[1] * s[3]
    periapsis.direction, periapsis.terminal = 1.0, N_PERIODS + 1
    ref = solve_ivp(vehicle_rhs(odp), (0.0, 1e4), [r0, 0.0, v0 * math.cos(th),
                                                   v0 * math.sin(th)],
                    method='DOP853', rtol=1e-12, atol=1e-14, events=periapsis,
                    dense_output=True)
    t = np.linspace(0.0, min(run.t[-1], ref.t[-1]), 3000)
    a, b = run.sol(t), ref.sol(t)
    assert np.max(np.hypot(a[0] - b[0], a[1] - b[1])) <= 1e-6
    # precession of the reference: the angle swept from its first to its last periapsis
    tp = ref.t_events[0]
    tg = np.linspace(0.0, tp[-1], 5000)
    yg = ref.sol(tg)
    ye = ref.y_events[0][[0, -1]]
    phi = np.arctan2(ye[:, 1], ye[:, 0])                     # exact, then the branch
    phi += 2 * math.pi * np.round((np.interp(tp[[0, -1]], tg, np.unwrap(np.arctan2(
        yg[1], yg[0]))) - phi) / (2 * math.pi))
    prec_ref = (abs(phi[1] - phi[0]) - 2 * math.pi * (tp.size - 1)) / (tp.size - 1)
    assert tp.size == N_PERIODS + 1
    prec = analyze_result(run).precession_rad_per_orbit
    assert abs(prec / prec_ref - 1) <= 1e-6


def test_off_diagonal_interpolants_are_within_the_table_rtol_at_random_radii():
    tables = _shipped('kerr_slow_equatorial')
    p = tables.params
    odp = program_of_params(p)
    r = np.random.default_rng(1).uniform(tables.r_min_m, tables.r_max_m, 3000)
    for got, exact in ((tables.v_mps(r), odp.v_mps(r)), (tables.k_mps2(r), odp.k_mps2(r)),
                       (tables.delta(r), odp.delta(r))):
        scale = np.maximum(np.abs(exact), 1e-4 * np.max(np.abs(exact)))
        assert np.max(np.abs(got - exact) / scale) < p['spacetime.table_rtol']


@pytest.mark.parametrize('name', ALL)
def test_scalar_functions_are_the_same_polynomials_as_the_vectorised_interpolant(name):
    tables = _shipped(name)
    rng = np.random.default_rng(2)
    r = np.concatenate((rng.uniform(tables.r_min_m, tables.r_max_m, 500), tables.r_table_m))
    fv, fk, fd = tables.scalar_functions()
    for f, vec in ((fv, tables.v_mps), (fk, tables.k_mps2)) + (
            ((fd, tables.delta),) if fd is not None else ()):
        got = np.array([f(float(x)) for x in r])
        want = vec(r)
        assert np.max(np.abs(got - want) / np.maximum(np.abs(want), 1e-300)) < 1e-13
    # a spline through the table points: exact at them
    np.testing.assert_allclose([fv(float(x)) for x in tables.r_table_m], tables.v_table_mps,
                               rtol=1e-13)


@pytest.mark.parametrize('name', ALL)
def test_check_reports_the_interpolation_error_it_guarantees(name, capsys):
    path = resolve_config('spacetimes', name)
    assert spacetime_cli.main(['check', str(path)]) == 0
    out = capsys.readouterr().out
    bound = float(re.search(r'guaranteed < ([0-9.e+-]+)', out).group(1))
    assert bound == load_spacetime(path).params['spacetime.table_rtol'] == 1e-9
    errs = re.search(r'interpolation error (.*) at 7 points', out).group(1)
    measured = {k: float(v) for k, v in re.findall(r'(\w+) ([0-9.e+-]+)', errs)}
    assert set(measured) == ({'v', 'k', 'delta'} if name.startswith('kerr') else {'v', 'k'})
    assert all(0 <= e < bound for e in measured.values())


def test_check_finds_a_table_value_off_by_one_part_in_ten_million():
    p = dict(_shipped('schwarzschild_isotropic').params)
    k = list(p['spacetime.k_table_mps2'])
    k[200] *= 1 + 1e-7
    p['spacetime.k_table_mps2'] = k
    with pytest.raises(SpacetimeFileError, match=r'tables too sparse: .* >= 1e-09 '
                       r'\(spacetime.table_rtol\)'):
        check_parameters(p)


def test_0_1_0_file_loads_with_its_cubic_spline(tmp_path, capsys):
    path = OLD / 'schwarzschild_isotropic.yaml'
    tables = load_spacetime(path)
    raw = yaml.safe_load(path.read_text())['/**']['ros__parameters']['spacetime']
    assert raw['interpolant'] == tables.interpolant and tables.degree == 3
    ref_v = CubicSpline(raw['r_table_m'], raw['v_table_mps'])
    ref_k = CubicSpline(raw['r_table_m'], raw['k_table_mps2'])
    r = np.random.default_rng(3).uniform(tables.r_min_m, tables.r_max_m, 500)
    np.testing.assert_allclose(tables.v_mps(r), ref_v(r), rtol=1e-14)
    np.testing.assert_allclose(tables.k_mps2(r), ref_k(r), rtol=1e-13)
    fv, fk, _ = tables.scalar_functions()
    np.testing.assert_allclose([fk(float(x)) for x in r], ref_k(r), rtol=1e-13)
    assert check_spacetime(tables.params, str(path)).bound == 1e-6
    assert spacetime_cli.main(['check', str(path)]) == 0
    assert 'cubic spline' in capsys.readouterr().out
    # without the field (files older still): the same cubic spline
    p = {k: v for k, v in tables.params.items() if k != 'spacetime.interpolant'}
    np.testing.assert_array_equal(tables_from_parameters(p).k_mps2(r), tables.k_mps2(r))


def test_0_1_0_paper_file_fails_check_and_says_to_regenerate():
    with pytest.raises(SpacetimeFileError, match='generator 0.1.0: regenerate'):
        check_parameters(load_spacetime(OLD / 'schwarzschild_paper.yaml').params)


def test_unknown_interpolant_is_an_error_naming_the_field(tmp_path, capsys):
    p = dict(_shipped('schwarzschild_paper').params)
    p['spacetime.interpolant'] = 'linear'
    with pytest.raises(SpacetimeFileError, match=r"spacetime.interpolant is 'linear'; known: "):
        tables_from_parameters(p, 'x.yaml')
    f = tmp_path / 'bad.yaml'
    f.write_text(dump_spacetime(p))
    assert spacetime_cli.main(['check', str(f)]) == 1
    assert 'spacetime.interpolant' in capsys.readouterr().err
    p['spacetime.interpolant'] = ['quintic']
    with pytest.raises(SpacetimeFileError, match=r"spacetime.interpolant is \['quintic'\]"):
        tables_from_parameters(p, 'x.yaml')


def test_quintic_table_needs_six_points():
    p = dict(_shipped('flat').params)
    for key in ('spacetime.r_table_m', 'spacetime.v_table_mps', 'spacetime.k_table_mps2'):
        p[key] = list(p[key][:5])
    with pytest.raises(SpacetimeFileError, match='spacetime.r_table_m has 5 points; the '
                       'not-a-knot quintic spline of v and k against r needs at least 6'):
        tables_from_parameters(p)


@pytest.mark.parametrize('name', ['schwarzschild_paper', 'kerr_slow_equatorial'])
def test_the_fast_yaml_loader_reads_the_same_parameters(name):
    path = resolve_config('spacetimes', name)
    slow = yaml.load(path.read_text(), Loader=yaml.SafeLoader)['/**']['ros__parameters']
    assert tables_from_parameters(slow).content_hash() == load_spacetime(path).content_hash()
