"""Membrane profiles, the elastic solver and the inverse design, by independent references."""
import math
import shlex

from float_compare import assert_documents_match
from gr_common.core.paths import resolve_config
from gr_membrane_model.core import membrane as mem
from gr_membrane_model.core import membrane_design as md
from gr_membrane_model.core.membrane_profile import (flat_floor, load_membrane,
                                                     MembraneFileError, MembraneProfile)
import numpy as np
import pytest
from scipy.integrate import solve_bvp

R = mem.LAB_RADIUS_M


def schwarzschild_paper_k(r, r_s=0.0031, r0=0.05, v0=0.225):
    """Paper Methods C: k(r) of the paper-form Schwarzschild metric (independent closed form)."""
    c = v0 ** 2 * r0 ** 3 / (r0 - r_s) ** 3 - r_s / (r0 - r_s)
    return (r - r_s) * r_s * (r + c * r + r_s - c * r_s) / (2.0 * r ** 4)


def test_profile_slope_angle_and_turning_follow_the_definitions():
    p = mem.lab_spandex()
    r = np.linspace(0.0, R, 57)
    np.testing.assert_allclose(p.gamma_rad(r), np.arctan(p.dz_dr(r)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(p.k_mps2(r), p.k_coefficient * p.g_mps2 * np.abs(p.dz_dr(r)))
    np.testing.assert_allclose(p.psi(r), np.sqrt(1 + p.dz_dr(r) ** 2))
    assert p.dz_dr(0.0) == 0.0
    assert np.all(np.diff(p.z_m(np.linspace(0, R, 2000))) >= 0)


@pytest.mark.parametrize('r0', [0.0, 0.05])
def test_float_functions_are_the_same_polynomials_as_the_vectorised_ones(r0):
    """k_at_mps2, dz_at, d2z_at (the per-step paths) equal k_mps2, dz_dr, d2z_dr2 everywhere:
    inside the table, at negative radius (symmetry), beyond the table ends (no turning)."""
    lab = mem.lab_spandex()
    r_tab = np.linspace(r0, R, 40)
    p = MembraneProfile(name='t', r_table_m=r_tab, z_table_m=lab.z_m(r_tab), radius_m=R,
                        k_coefficient=0.7)
    r = np.r_[np.random.default_rng(3).uniform(-1.3 * R, 1.3 * R, 2000), r_tab, 0.0, -R]
    for scalar, vectorised in ((p.k_at_mps2, p.k_mps2), (p.dz_at, p.dz_dr),
                               (p.d2z_at, p.d2z_dr2)):
        got = np.array([scalar(float(x)) for x in r])
        np.testing.assert_allclose(got, vectorised(r), rtol=1e-12, atol=1e-13)
    assert p.k_at_mps2(1.01 * R) == 0.0 and p.k_at_mps2(-0.5) == p.k_at_mps2(0.5) > 0.0


def test_slope_is_zero_at_the_centre_by_symmetry_for_any_table():
    r = np.linspace(0.0, 1.0, 9)
    p = MembraneProfile(name='cone', r_table_m=r, z_table_m=0.1 * r - 0.1, radius_m=1.0)
    assert p.dz_dr(0.0) == 0.0
    assert p.dz_dr(0.5) == pytest.approx(0.1, rel=1e-12)


def test_analytic_profile_solves_the_uniform_tension_equation():
    # Without the vehicle dimple, the analytic sag + actuator profile must equal the quadrature
    # solution of (1/r)(r T z')' = P + F_c a²/(π (r² + a²)²).
    m = mem.AnalyticMembrane(vehicle_mass_kg=0.0, center_depth_m=0.12)
    a2 = m.actuator_radius_m ** 2
    f_c = m.actuator_force_n

    def load(r):
        return m.load_npm2 + f_c * a2 / (np.pi * (r ** 2 + a2) ** 2)

    sol = md.solve_elastic(m.tension_npm, load, radius_m=R, r_m=np.linspace(0, R, 40001))
    np.testing.assert_allclose(sol.z_m, m.z_m(sol.r_m), atol=2e-6)
    assert -sol.z_m[0] == pytest.approx(0.12, abs=2e-6)


def test_analytic_slope_matches_its_height_by_finite_differences():
    m = mem.lab_spandex_analytic()
    r = np.linspace(0.01, R - 0.01, 50)
    h = 1e-6
    np.testing.assert_allclose(m.dz_dr(r), (m.z_m(r + h) - m.z_m(r - h)) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(m.d2z_dr2(r), (m.dz_dr(r + h) - m.dz_dr(r - h)) / (2 * h),
                               rtol=1e-5)


def test_elastic_solver_agrees_with_a_boundary_value_solver_for_radial_modulus():
    def e_fn(r):
        return 80.0 + 200.0 * r ** 2

    def p_fn(r):
        return 2.0 + 1.5 * np.cos(2.0 * r)

    sol = md.solve_elastic(e_fn, p_fn, radius_m=R, r_m=np.linspace(0, R, 20001))

    # independent reference: solve_bvp on y = (z, r E z') with z(R) = 0, (rEz')(0) = 0
    def fun(r, y):
        return np.vstack([y[1] / (np.maximum(r, 1e-12) * e_fn(r)), r * p_fn(r)])

    def bc(ya, yb):
        return np.array([ya[1], yb[0]])

    mesh = np.linspace(1e-9, R, 200)
    ref = solve_bvp(fun, bc, mesh, np.zeros((2, mesh.size)), tol=1e-10, max_nodes=100000)
    assert ref.success
    r_chk = np.linspace(0.05, R, 30)
    np.testing.assert_allclose(np.interp(r_chk, sol.r_m, sol.z_m), ref.sol(r_chk)[0], atol=1e-7)


def test_solver_rejects_a_non_positive_modulus():
    with pytest.raises(ValueError, match='modulus_npm must be finite and > 0'):
        md.solve_elastic(lambda r: 1.0 - r, 2.0, radius_m=R)


def test_modulus_design_reproduces_a_schwarzschild_k_on_the_lab_membrane():
    design = md.design_modulus(schwarzschild_paper_k, load_npm2=2.45, inner_radius_m=0.05,
                               center_force_n=0.5, modulus_range_npm=(0.1, 1e6))
    prof = design.profile()
    r = np.linspace(0.06, R - 0.01, 60)
    np.testing.assert_allclose(prof.k_mps2(r), schwarzschild_paper_k(r), rtol=2e-3)
    assert np.all(design.modulus_npm > 0)


def test_load_design_reproduces_a_target_k_and_the_load_is_positive():
    def target(r):
        return 0.4 / (1.0 + r / 0.5)          # r k rises: buildable with uniform E

    design = md.design_load(target, modulus_npm=150.0, inner_radius_m=0.05)
    assert np.all(design.load_npm2 >= 0)
    assert design.center_force_n > 0
    r = np.linspace(0.06, R - 0.01, 60)
    np.testing.assert_allclose(design.profile().k_mps2(r), target(r), rtol=2e-3)


def test_design_names_why_a_negative_k_cannot_be_built():
    with pytest.raises(md.MembraneDesignError, match=r'< 0 at r=.* can only attract'):
        md.design_modulus(lambda r: 0.2 - r, inner_radius_m=0.05)


def test_design_names_where_a_loaded_membrane_cannot_be_flat():
    with pytest.raises(md.MembraneDesignError, match='E would be infinite'):
        md.design_modulus(lambda r: np.where(r < 0.6, 0.3, 0.0), inner_radius_m=0.05,
                          center_force_n=0.5)


def test_design_names_the_slope_limit_near_the_horizon():
    with pytest.raises(md.MembraneDesignError, match=r'steeper than max_slope'):
        md.design_modulus(schwarzschild_paper_k, inner_radius_m=0.004)


def test_load_design_names_an_upward_load():
    # k falling faster than 1/r with uniform E needs r E z' to decrease: P < 0
    with pytest.raises(md.MembraneDesignError, match='pull the membrane up'):
        md.design_load(lambda r: 0.5 * np.exp(-r / 0.05), inner_radius_m=0.05)


def test_measured_table_fit_is_monotone_and_recovers_the_profile():
    truth = mem.lab_spandex_analytic()
    rng = np.random.default_rng(0)
    r = rng.uniform(0.0, R, 400)
    z = truth.z_m(r) + rng.normal(0.0, 0.002, r.size)
    prof = mem.fit_measured_profile(r, z, radius_m=R, n_knots=40, smoothing=1e-6)
    r_chk = np.linspace(0.15, R, 200)
    assert np.all(np.diff(prof.z_m(np.linspace(0, R, 3000))) >= 0)
    assert np.max(np.abs(prof.z_m(r_chk) - truth.z_m(r_chk))) < 0.004
    assert np.all(np.diff(prof.z_table_m) >= 0)


def test_measured_fit_rejects_short_input():
    with pytest.raises(ValueError, match='at least 4 measurements'):
        mem.fit_measured_profile([0, 1], [0, 1])


def test_lab_membrane_matches_the_paper_geometry_and_friction_experiment():
    p = load_membrane(resolve_config('membranes', 'lab_spandex'))
    assert p.radius_m == pytest.approx(1.2)            # 2.4 m diameter frame
    assert p.z_m(R) == pytest.approx(0.0, abs=1e-12)    # rim fixed
    # Methods A: a marble from rest on the rim stops after l = 1.5 m (r = 0.3 m), 0.1 m lower
    assert p.z_m(R) - p.z_m(1.5 - R) == pytest.approx(0.1, abs=1e-6)
    assert p.params['membrane.friction_mu'] == pytest.approx(0.1 / 1.5, abs=1e-4)


@pytest.mark.parametrize('name', ['lab_spandex', 'flat_floor'])
def test_shipped_membrane_files_regenerate_identically(name, tmp_path):
    shipped = load_membrane(resolve_config('membranes', name))
    argv = shlex.split(shipped.params['membrane.provenance.command'])
    assert argv[:3] == ['python', '-m', 'gr_membrane_model.core.membrane'], argv
    argv[argv.index('--out') + 1] = str(tmp_path)
    assert mem.main(argv[3:]) == 0
    fresh = load_membrane(tmp_path / f'{name}.yaml')
    # every text and table length exactly; the floats within 1e-12 relative (z within 1e-12 m
    # of its zero at the rim): another CPU's numpy kernels differ in the last bits
    assert_documents_match(dict(fresh.params), dict(shipped.params), rtol=1e-12, atol=1e-12)
    assert fresh.k_coefficient == shipped.k_coefficient   # a literal of the file, not computed


def test_flat_floor_file_gives_no_turning():
    p = load_membrane(resolve_config('membranes', 'flat_floor'))
    assert p.is_flat
    assert np.all(p.k_mps2(np.linspace(0, R, 11)) == 0.0)
    assert flat_floor().is_flat


@pytest.mark.parametrize('body, match', [
    ('membrane: {name: x, r_table_m: [0, 1, 2, 3, 4], z_table_m: [0, 1, 2, 3]}', 'has 5 entries'),
    ('membrane: {name: x, r_table_m: [0, 1, 1, 3], z_table_m: [0, 1, 2, 3]}',
     'strictly increasing'),
    ('membrane: {name: x, r_table_m: [0, 1, 2, 3], z_table_m: [0, 1, .nan, 3]}', 'finite'),
    ('membrane: {r_table_m: [0, 1, 2, 3], z_table_m: [0, 1, 2, 3]}', 'membrane.name'),
    ('membrane: {name: x, k_coefficient: abc, r_table_m: [0, 1, 2, 3], z_table_m: [0, 1, 2, 3]}',
     'k_coefficient'),
])
def test_malformed_membrane_files_name_the_problem(tmp_path, body, match):
    path = tmp_path / 'bad.yaml'
    path.write_text('/**:\n  ros__parameters:\n    ' + body + '\n')
    with pytest.raises(MembraneFileError, match=match):
        load_membrane(path)


def test_centre_depth_below_the_passive_depth_is_rejected():
    with pytest.raises(ValueError, match='center_depth_m must be >='):
        mem.AnalyticMembrane(center_depth_m=0.0)


def test_design_depth_is_reported():
    d = md.design_load(lambda r: 0.3 + 0 * r, inner_radius_m=0.05)
    assert d.depth_m == pytest.approx(0.3 / (0.7 * 9.80665) * (R - 0.05), rel=1e-3)
    assert math.isfinite(d.center_force_n)


def test_design_command_builds_the_paper_spacetime_on_the_lab_membrane(tmp_path, capsys):
    from gr_membrane_model.core.spacetime_file import load_spacetime
    assert mem.main(['--design', 'schwarzschild_paper', '--out', str(tmp_path)]) == 0
    prof = load_membrane(tmp_path / 'schwarzschild_paper_modulus_design.yaml')
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_paper'))
    r = np.linspace(0.07, 0.6, 25)
    np.testing.assert_allclose(prof.k_mps2(r), tables.k_mps2(r), rtol=5e-3)
    rows = np.loadtxt(tmp_path / 'schwarzschild_paper_modulus_design.csv', delimiter=',',
                      skiprows=1)
    assert np.all(rows[:, 1] > 0)                      # E(r) > 0 everywhere
    assert 'depth' in capsys.readouterr().out


def test_design_command_explains_an_impossible_load_design(tmp_path, capsys):
    code = mem.main(['--design', 'schwarzschild_paper', '--vary', 'load', '--out',
                     str(tmp_path)])
    assert code == 1
    assert 'pull the membrane up' in capsys.readouterr().err
