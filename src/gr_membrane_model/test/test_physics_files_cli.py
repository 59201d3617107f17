"""Spacetime files, gr-spacetime and gr-orbit simulate (issue 3 items 7, 8)."""
import csv
import json
import math
from pathlib import Path
import shlex
import subprocess
import sys

from float_compare import assert_documents_match
from gr_common.core.paths import resolve_config
from gr_membrane_model.cli import orbit as orbit_cli
from gr_membrane_model.cli import spacetime as spacetime_cli
from gr_membrane_model.core.orbits import metric_of_tables
from gr_membrane_model.core.programming import Program
from gr_membrane_model.core.spacetime_file import (dump_spacetime, load_spacetime,
                                                   SpacetimeFileError)
from gr_membrane_model.core.spacetime_gen import check_parameters
import numpy as np
import pytest
import yaml

SHIPPED = ['flat', 'membrane_emergent', 'schwarzschild_paper', 'schwarzschild_isotropic',
           'schwarzschild_strong']
OFFDIAGONAL = 'kerr_slow_equatorial'


@pytest.mark.parametrize('name', SHIPPED + [OFFDIAGONAL])
def test_shipped_spacetime_regenerates_identically_from_its_recorded_command(name, tmp_path):
    path = resolve_config('spacetimes', name)
    shipped = load_spacetime(path)
    argv_shipped = shlex.split(shipped.params['spacetime.provenance.command'])
    argv = argv_shipped[1:]
    out = tmp_path / 'regen.yaml'
    i = argv.index('-o')
    argv[i + 1] = str(out)
    assert spacetime_cli.main(argv) == 0
    regen = dict(load_spacetime(out).params)
    # the command it recorded is the shipped one but for its -o path
    regen_argv = shlex.split(regen.pop('spacetime.provenance.command'))
    regen_argv[regen_argv.index('-o') + 1] = argv_shipped[argv_shipped.index('-o') + 1]
    assert regen_argv == argv_shipped
    expected = {k: v for k, v in shipped.params.items() if k != 'spacetime.provenance.command'}
    # every text, kind and table length exactly; the floats within 1e-12 relative (k within
    # 1e-15 m/s² near its zeros): another CPU's numpy kernels differ in the last bits
    assert_documents_match(regen, expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize('name', SHIPPED)
def test_table_interpolant_is_within_its_table_rtol_of_the_exact_program(name):
    tables = load_spacetime(resolve_config('spacetimes', name))
    p = tables.params
    assert p['spacetime.table_rtol'] <= 1e-9
    prog = Program(metric=metric_of_tables(tables), r0_m=p['spacetime.r0_m'],
                   v0_mps=p['spacetime.v0_mps'], energy=p['spacetime.energy'],
                   r_min_m=tables.r_min_m, r_max_m=tables.r_max_m)
    rng = np.random.default_rng(0)
    r = rng.uniform(tables.r_min_m, tables.r_max_m, 3000)
    v, k = prog.v_mps(r), prog.k_mps2(r)
    vscale = np.maximum(v, 1e-4 * np.max(tables.v_table_mps))
    assert np.max(np.abs(tables.v_mps(r) - v) / vscale) < p['spacetime.table_rtol']
    if np.all(k == 0):
        assert np.all(tables.k_mps2(r) == 0)
    else:
        kscale = np.maximum(np.abs(k), 1e-4 * np.max(np.abs(prog.k_mps2(tables.r_table_m))))
        assert np.max(np.abs(tables.k_mps2(r) - k) / kscale) < p['spacetime.table_rtol']
    assert tables.v_mps(p['spacetime.r0_m']) == pytest.approx(p['spacetime.v0_mps'], rel=1e-9)


def test_shipped_files_are_ros2_parameter_files_and_pass_check():
    for name in SHIPPED + [OFFDIAGONAL]:
        path = resolve_config('spacetimes', name)
        doc = yaml.safe_load(path.read_text())
        assert list(doc) == ['/**'] and 'ros__parameters' in doc['/**']
        assert spacetime_cli.main(['check', str(path)]) == 0
        # every value has one ROS parameter type: double, string or double array
        from gr_membrane_model.core.spacetime_file import flatten
        for key, value in flatten(doc['/**']['ros__parameters']).items():
            if isinstance(value, list):
                assert all(type(x) is float for x in value), key
            else:
                assert type(value) in (float, str), key


def _params(name='schwarzschild_paper'):
    return dict(load_spacetime(resolve_config('spacetimes', name)).params)


@pytest.mark.parametrize('mutate, match', [
    (lambda p: p.__setitem__('spacetime.v_table_mps', p['spacetime.v_table_mps'][:-1]),
     'table lengths differ'),
    (lambda p: p['spacetime.r_table_m'].__setitem__(5, p['spacetime.r_table_m'][4]),
     'strictly increasing'),
    (lambda p: p['spacetime.k_table_mps2'].__setitem__(3, float('nan')), r'k_table_mps2\[3\]'),
    (lambda p: p['spacetime.v_table_mps'].__setitem__(7, -0.1), 'V = v² must be > 0'),
    (lambda p: p.__setitem__('spacetime.name', ''), 'spacetime.name'),
    (lambda p: p.__setitem__('spacetime.r_min_m', 0.5), 'spacetime.r_min_m is 0.5'),
    (lambda p: p.__setitem__('spacetime.metric.r_s_m', 0.004), 'differs from the metric'),
])
def test_check_names_the_first_problem(mutate, match, tmp_path, capsys):
    p = {k: (list(v) if isinstance(v, list) else v) for k, v in _params().items()}
    mutate(p)
    with pytest.raises(SpacetimeFileError, match=match):
        check_parameters(p)
    f = tmp_path / 'bad.yaml'
    f.write_text(dump_spacetime(p))
    assert spacetime_cli.main(['check', str(f)]) == 1
    assert capsys.readouterr().err.startswith('error: ')


def test_check_command_exits_1_with_one_line_and_no_traceback(tmp_path):
    f = tmp_path / 'bad.yaml'
    f.write_text('/**:\n  ros__parameters:\n    spacetime: {name: x}\n')
    proc = subprocess.run([sys.executable, '-m', 'gr_membrane_model.cli.spacetime', 'check',
                           str(f)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stderr.startswith('error: ') and 'missing spacetime.r_table_m' in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_check_rejects_too_sparse_tables(tmp_path):
    p = _params()
    for key in ('spacetime.r_table_m', 'spacetime.v_table_mps', 'spacetime.k_table_mps2'):
        p[key] = list(p[key][::6])
    p['spacetime.r_max_m'] = p['spacetime.r_table_m'][-1]
    with pytest.raises(SpacetimeFileError, match='tables too sparse'):
        check_parameters(p)


def test_generate_with_a_user_expression_and_a_bad_one(tmp_path, capsys):
    out = tmp_path / 'expr.yaml'
    assert spacetime_cli.main(['generate', 'expression', 'alpha2=1 - r_s/r',
                               'phi2=1/(1 - r_s/r)', 'r_s=0.0031', '--r0', '0.05', '--v0',
                               '0.225', '-o', str(out)]) == 0
    t = load_spacetime(out)
    paper = load_spacetime(resolve_config('spacetimes', 'schwarzschild_paper'))
    np.testing.assert_allclose(t.v_mps(0.3), paper.v_mps(0.3), rtol=1e-7)
    assert spacetime_cli.main(['generate', 'expression', 'alpha2=__import__("os")', 'phi2=1',
                               '--r0', '0.05', '--v0', '0.2', '-o', str(tmp_path / 'x.yaml')]) == 1
    assert 'not allowed' in capsys.readouterr().err
    assert not (tmp_path / 'x.yaml').exists()


def test_orbit_simulate_writes_json_csv_and_png(tmp_path):
    out = tmp_path / 'run'
    rc = orbit_cli.main(['simulate', '--spacetime', 'schwarzschild_paper', '--r0', '0.3',
                         '--heading-deg', '80', '--orbits', '3', '--out', str(out),
                         '--samples', '6000'])
    assert rc == 0
    fig = json.loads((out / 'orbit.json').read_text())
    for key in ('precession_rad_per_orbit', 'semi_major_axis_m', 'eccentricity',
                'latus_rectum_m', 'radial_period_s', 'captured', 'speed_residual_max'):
        assert key in fig
    assert fig['captured'] is False
    assert fig['speed_residual_max'] < 1e-4
    assert 0.1 < fig['precession_rad_per_orbit'] < 0.2
    with open(out / 'trajectory.csv') as f:
        rows = list(csv.reader(f))
    assert rows[0] == ['t_s', 'x_m', 'y_m', 'r_m', 'phi_rad', 'v_mps']
    first = [float(x) for x in rows[1]]
    assert first[1] == pytest.approx(0.3) and first[2] == 0.0
    assert (out / 'orbit.png').stat().st_size > 1000


def test_orbit_simulate_heading_convention_is_ccw_from_outward_radial(tmp_path):
    for heading, sign in ((80.0, 1), (-80.0, -1)):
        out = tmp_path / f'h{heading}'
        assert orbit_cli.main(['simulate', '--spacetime', 'schwarzschild_isotropic', '--r0',
                               '0.3', '--heading-deg', str(heading), '--t-end', '2', '--out',
                               str(out), '--no-plot', '--samples', '50']) == 0
        data = np.loadtxt(out / 'trajectory.csv', delimiter=',', skiprows=1)
        assert np.sign(data[-1, 2]) == sign                 # y > 0 means counter-clockwise
        assert data[5, 3] > 0.3                              # cos 80° > 0: moving outward


def test_orbit_simulate_geodesic_model_agrees_with_vehicle(tmp_path):
    figs = {}
    for model in ('vehicle', 'geodesic'):
        out = tmp_path / model
        assert orbit_cli.main(['simulate', '--spacetime', 'schwarzschild_isotropic', '--r0',
                               '0.3', '--heading-deg', '75', '--orbits', '2', '--model', model,
                               '--out', str(out), '--no-plot', '--samples', '3000']) == 0
        figs[model] = json.loads((out / 'orbit.json').read_text())
    # the vehicle runs on the tables (1e-9 interpolant), the geodesic on the exact metric
    assert figs['vehicle']['precession_rad_per_orbit'] == pytest.approx(
        figs['geodesic']['precession_rad_per_orbit'], rel=1e-3)
    assert figs['geodesic']['speed_residual_max'] < 1e-5


def test_orbit_cli_bad_input_is_one_clear_line(tmp_path, capsys):
    rc = orbit_cli.main(['simulate', '--spacetime', 'no_such_spacetime', '--r0', '0.3',
                         '--heading-deg', '80', '--t-end', '1', '--out', str(tmp_path)])
    assert rc == 1
    assert 'no spacetime file' in capsys.readouterr().err
    rc = orbit_cli.main(['simulate', '--spacetime', 'schwarzschild_paper', '--r0', '2.0',
                         '--heading-deg', '80', '--t-end', '1', '--out', str(tmp_path)])
    assert rc == 1
    assert 'outside the table' in capsys.readouterr().err


def test_orbit_marble_model_runs(tmp_path):
    out = tmp_path / 'marble'
    assert orbit_cli.main(['simulate', '--spacetime', 'membrane_emergent', '--r0', '0.4',
                           '--heading-deg', '80', '--t-end', '10', '--model', 'marble',
                           '--out', str(out), '--no-plot', '--samples', '500']) == 0
    fig = json.loads((out / 'orbit.json').read_text())
    assert fig['model'] == 'marble' and math.isfinite(fig['semi_major_axis_m'])


def test_console_scripts_are_declared():
    setup = (Path(__file__).resolve().parents[1] / 'setup.py').read_text()
    assert 'gr-spacetime = gr_membrane_model.cli.spacetime:main' in setup
    assert 'gr-orbit = gr_membrane_model.cli.orbit:main' in setup


def test_offdiagonal_tables_reproduce_their_program_and_precess_with_chirality():
    from gr_membrane_model.core.dynamics import simulate_vehicle
    from gr_membrane_model.core.offdiagonal import make_offdiagonal, program_offdiagonal
    from gr_membrane_model.core.orbits import analyze_result
    tables = load_spacetime(resolve_config('spacetimes', OFFDIAGONAL))
    p = tables.params
    odp = program_offdiagonal(make_offdiagonal(OFFDIAGONAL, r_s_m=p['spacetime.metric.r_s_m'],
                                               a_m=p['spacetime.metric.a_m'],
                                               base=p['spacetime.metric.base']),
                              p['spacetime.r0_m'], p['spacetime.v0_mps'])
    r = np.random.default_rng(1).uniform(tables.r_min_m, tables.r_max_m, 2000)
    assert np.max(np.abs(tables.delta(r) / odp.delta(r) - 1)) < 1e-6
    assert np.max(np.abs(tables.v_mps(r) / odp.v_mps(r) - 1)) < 1e-6
    prec = {}
    for sign in (1, -1):
        res = simulate_vehicle(tables, 0.3, sign * math.radians(80), n_orbits=2, rtol=1e-10)
        prec[sign] = analyze_result(res).precession_rad_per_orbit
    diag = load_spacetime(resolve_config('spacetimes', p['spacetime.metric.base']))
    p0 = analyze_result(simulate_vehicle(diag, 0.3, math.radians(80), n_orbits=2))
    # prograde (with the spin) precesses less than the diagonal base, retrograde more
    assert prec[1] < p0.precession_rad_per_orbit < prec[-1]
    assert prec[-1] - prec[1] > 0.05 * p0.precession_rad_per_orbit


def test_predict_orbit_is_the_geodesic_from_the_vehicles_initial_state():
    from gr_membrane_model.core.dynamics import simulate_vehicle
    from gr_membrane_model.core.orbits import predict_orbit
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))
    pred = predict_orbit(tables, 0.3, heading_deg=75.0, t_end_s=60.0, n_samples=300)
    assert pred.model == 'geodesic'
    veh = simulate_vehicle(tables, 0.3, math.radians(75.0), t_end_s=60.0, t_eval=pred.t)
    # the tables hold v, k to 1e-6: over two radial periods the paths agree to ~0.1 mm
    assert np.max(np.hypot(veh.x_m - pred.x_m, veh.y_m - pred.y_m)) < 1e-4
    off = predict_orbit(load_spacetime(resolve_config('spacetimes', OFFDIAGONAL)), 0.3,
                        heading_rad=1.2, t_end_s=5.0, n_samples=20)
    assert off.model == 'vehicle'
    with pytest.raises(ValueError, match='exactly one of heading_rad or heading_deg'):
        predict_orbit(tables, 0.3, t_end_s=1.0)
