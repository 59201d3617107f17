"""Spacetime tables: orbit fidelity, load time and the controller's per-call cost.

Each figure beside a baseline measured in the same run (issue 14, deliverable 3):

1. Fidelity per shipped spacetime file, 10 radial periods at rtol 1e-12: the vehicle law on the
   file's tables (`simulate_vehicle(tables, ...)`) against independent references: the exact
   precession by the long-double quadrature (`orbits.precession_quadrature`) and the positions
   of the analytic metric's geodesic (`simulate_geodesic`, same initial state) at its samples.
   For the off-diagonal Kerr file the reference is the analytic vehicle law of
   `offdiagonal.vehicle_rhs` (v, v', k, δ in closed form; Cartesian velocity state), because
   that law is what the tables encode (it differs from the geodesic at O(a²)). Baseline: the
   same run on the 0.1.0-format file (not-a-knot cubic spline, 1e-6), kept verbatim in
   src/gr_membrane_model/test/data/spacetimes_0.1.0/. The exact program's own vehicle run
   (`simulate_vehicle(Program)`) is recorded as the integrator's floor. Goals: ≤ 1e-6 relative
   precession, ≤ 1e-6 m.
2. Load time of each shipped file (`load_spacetime`, best of 15 wall, and its CPU time, which a
   busy machine does not inflate), goal ≤ 50 ms; baselines: the 0.1.0 file of the same
   spacetime as 0.1.0 loaded it (pure-Python `yaml.safe_load`, cubic spline), and through
   today's loader (libyaml when PyYAML has it).
3. The controller's table lookup (`ControlLaw.target_speed_mps` + `turn_accel_mps2`, the pure-
   float polynomial path) per call, against the numpy path it replaced
   (`tables.v_mps(r)`, `tables.k_mps2(r) · sin θ`) on the same tables and radii.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402

from gr_common.core.paths import resolve_config  # noqa: E402
from gr_membrane_model.core.dynamics import simulate_geodesic, simulate_vehicle  # noqa: E402
from gr_membrane_model.core.membrane_profile import flat_floor  # noqa: E402
from gr_membrane_model.core.orbits import analyze_result, metric_of_tables  # noqa: E402
from gr_membrane_model.core.orbits import precession_quadrature  # noqa: E402
from gr_membrane_model.core.programming import Program  # noqa: E402
from gr_membrane_model.core.spacetime_file import load_spacetime  # noqa: E402
from gr_membrane_model.core.spacetime_file import tables_from_parameters  # noqa: E402
from gr_robot_control.core.controller import ControlLaw  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OLD = ROOT / 'src' / 'gr_membrane_model' / 'test' / 'data' / 'spacetimes_0.1.0'
FILES = ('flat', 'membrane_emergent', 'schwarzschild_paper', 'schwarzschild_isotropic',
         'kerr_slow_equatorial')
# (file, r0 [m], heading [deg]); the lab membrane's only orbits about the centre are the small
# ones around its circular orbit at r ≈ 1.5 cm (elsewhere the vehicle loops on ~4 cm circles
# and grazes r = 0, where even the exact program's runs diverge at rtol 1e-12 vs 1e-13)
ORBITS = (('schwarzschild_paper', 0.3, 80.0), ('schwarzschild_paper', 0.3, 60.0),
          ('schwarzschild_isotropic', 0.3, 70.0), ('schwarzschild_isotropic', 0.3, 50.0),
          ('membrane_emergent', 0.02, 80.0),
          ('kerr_slow_equatorial', 0.3, 70.0), ('kerr_slow_equatorial', 0.3, -70.0))
N_PERIODS = 10
RTOL = 1e-12
GOAL_PREC = 1e-6
GOAL_POS_M = 1e-6
GOAL_LOAD_S = 0.05


def _program(tables) -> Program:
    p = tables.params
    return Program(metric=metric_of_tables(tables), r0_m=p['spacetime.r0_m'],
                   v0_mps=p['spacetime.v0_mps'], energy=p['spacetime.energy'],
                   r_min_m=tables.r_min_m, r_max_m=tables.r_max_m)


def _positions_error(run, t_s, x_m, y_m) -> float:
    xy = run.sol(t_s)
    return float(np.max(np.hypot(xy[0] - x_m, xy[1] - y_m)))


def diagonal_reference(tables, r0: float, th: float) -> dict:
    """Quadrature precession and the geodesic of the metric the file names."""
    prog = _program(tables)
    quad = precession_quadrature(prog.metric, prog.energy, prog.angular_momentum(r0, th), r0)
    geo = simulate_geodesic(prog.metric, r0, th, prog.v_mps(r0), n_orbits=N_PERIODS,
                            rtol=RTOL, n_samples=4000)
    exact = simulate_vehicle(prog, r0, th, n_orbits=N_PERIODS, rtol=RTOL, dense_output=True)
    return {'precession_rad': quad['precession_rad'], 't_s': geo.t, 'x_m': geo.x_m,
            'y_m': geo.y_m, 'program_run': exact}


def kerr_reference(tables, r0: float, th: float) -> dict:
    """The analytic off-diagonal vehicle law (core/offdiagonal.py), its own integration."""
    from gr_membrane_model.core.offdiagonal import (make_offdiagonal, OffDiagonalProgram,
                                                    vehicle_rhs)
    p = tables.params
    consts = {k[len('spacetime.metric.'):]: v for k, v in p.items()
              if k.startswith('spacetime.metric.') and k != 'spacetime.metric.kind'}
    odp = OffDiagonalProgram(make_offdiagonal('kerr_slow_equatorial', **consts),
                             p['spacetime.energy'])
    v0 = odp.v_mps(r0)

    def peri(t, s):
        return s[0] * s[2] + s[1] * s[3]
    peri.direction, peri.terminal = 1.0, N_PERIODS + 1
    y0 = [r0, 0.0, v0 * math.cos(th), v0 * math.sin(th)]
    sol = solve_ivp(vehicle_rhs(odp), (0.0, 1e4), y0, method='DOP853', rtol=RTOL,
                    atol=RTOL * 1e-2, events=peri,
                    dense_output=True)
    tp, ye = sol.t_events[0], sol.y_events[0]
    tg = np.linspace(0.0, tp[-1], 200000)
    yg = sol.sol(tg)
    phi_g = np.unwrap(np.arctan2(yg[1], yg[0]))
    phi = np.arctan2(ye[:, 1], ye[:, 0])
    phi = phi + 2 * np.pi * np.round((np.interp(tp, tg, phi_g) - phi) / (2 * np.pi))
    prec = float(np.mean(np.abs(np.diff(phi)) - 2 * np.pi))
    t = np.linspace(0.0, tp[-1], 4000)
    xy = sol.sol(t)
    return {'precession_rad': prec, 't_s': t, 'x_m': xy[0], 'y_m': xy[1], 'program_run': None}


def fidelity(name: str, r0: float, heading_deg: float) -> dict:
    th = math.radians(heading_deg)
    new = load_spacetime(resolve_config('spacetimes', name))
    old = load_spacetime(OLD / f'{name}.yaml')
    ref = (kerr_reference if new.has_delta else diagonal_reference)(new, r0, th)
    out = {'file': name, 'r0_m': r0, 'heading_deg': heading_deg,
           'reference_precession_rad': ref['precession_rad']}
    for label, tables in (('new', new), ('old', old)):
        run = simulate_vehicle(tables, r0, th, n_orbits=N_PERIODS, rtol=RTOL, dense_output=True)
        st = analyze_result(run)
        t = ref['t_s'][ref['t_s'] <= run.t[-1]]
        n = t.size
        out[label] = {
            'points': int(tables.r_table_m.size), 'interpolant': tables.interpolant,
            'n_orbits': st.n_orbits,
            'precession_rel_err': abs(st.precession_rad_per_orbit / ref['precession_rad'] - 1),
            'position_err_m': _positions_error(run, t, ref['x_m'][:n], ref['y_m'][:n])}
    if ref['program_run'] is not None:        # the integrator's floor: exact v, k
        run = ref['program_run']
        st = analyze_result(run)
        t = ref['t_s'][ref['t_s'] <= run.t[-1]]
        n = t.size
        out['exact_program'] = {
            'precession_rel_err': abs(st.precession_rad_per_orbit / ref['precession_rad'] - 1),
            'position_err_m': _positions_error(run, t, ref['x_m'][:n], ref['y_m'][:n])}
    return out


def load_times(fn, repeat: int = 15) -> tuple[float, float]:
    """(min wall, min CPU) seconds of `repeat` calls: the CPU figure is what a busy machine
    does not inflate (the wall figure is judged against the goal)."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def old_loader(path: Path):
    """How generator 0.1.0's files were loaded: pure-Python YAML, then the tables."""
    doc = yaml.safe_load(path.read_text())
    return tables_from_parameters(doc['/**']['ros__parameters'], str(path))


def controller_cost(name: str, n: int) -> dict:
    tables = load_spacetime(resolve_config('spacetimes', name))
    law = ControlLaw(tables, flat_floor())
    rng = np.random.default_rng(0)
    radii = rng.uniform(tables.r_min_m, tables.r_max_m, n).tolist()
    thetas = rng.uniform(-math.pi, math.pi, n).tolist()
    pairs = list(zip(radii, thetas))

    def ours():
        for r, th in pairs:
            law.target_speed_mps(r)
            law.turn_accel_mps2(r, th)

    def numpy_path():                     # the previous ControlLaw body
        for r, th in pairs:
            tables.v_mps(r)
            tables.k_mps2(r) * math.sin(th)
    t_ours, _ = benchlib.best_of(ours, 5)
    t_np, _ = benchlib.best_of(numpy_path, 3)
    worst = max(max(abs(law.target_speed_mps(r) - tables.v_mps(r)) / tables.v_mps(r),
                    abs(law.turn_accel_mps2(r, th) - tables.k_mps2(r) * math.sin(th))
                    / max(abs(tables.k_mps2(r)), 1e-300)) for r, th in pairs[:2000])
    return {'ours_us': t_ours / n * 1e6, 'numpy_us': t_np / n * 1e6, 'max_rel_diff': worst}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer orbits and calls')
    args = ap.parse_args(argv)
    figures = []
    details = {'load_average': os.getloadavg(), 'n_periods': N_PERIODS, 'rtol': RTOL}

    # 1. fidelity
    orbits = ORBITS[::2] if args.quick else ORBITS
    fid = []
    for name, r0, hd in orbits:
        f = fidelity(name, r0, hd)
        fid.append(f)
        tag = f'{name}, r0 {r0} m, heading {hd:g} deg, {N_PERIODS} radial periods'
        figures.append(benchlib.figure(
            f'table orbit precession error vs quadrature ({tag})',
            f['new']['precession_rel_err'], 'relative',
            baseline=f'0.1.0 tables ({f["old"]["points"]} points, cubic spline, 1e-6)',
            baseline_value=f['old']['precession_rel_err'], goal=f'<= {GOAL_PREC:g}',
            met=f['new']['precession_rel_err'] <= GOAL_PREC,
            ratio_meaning='new / old error'))
        figures.append(benchlib.figure(
            f'table orbit position error vs the analytic orbit ({tag})',
            f['new']['position_err_m'], 'm', baseline='0.1.0 tables',
            baseline_value=f['old']['position_err_m'], goal=f'<= {GOAL_POS_M:g} m',
            met=f['new']['position_err_m'] <= GOAL_POS_M, ratio_meaning='new / old error'))
        print(f'{tag}: {f}', flush=True)
    details['fidelity'] = fid

    # 2. load time
    loads = {}
    for name in FILES:
        path = resolve_config('spacetimes', name)
        t_new, cpu_new = load_times(lambda: load_spacetime(path))
        row = {'points': int(load_spacetime(path).r_table_m.size), 'new_s': t_new,
               'new_cpu_s': cpu_new}
        metric = f'load_spacetime {name} ({row["points"]} points, quintic), best of 15'
        old = OLD / f'{name}.yaml'
        if old.exists():
            row['old_points'] = int(load_spacetime(old).r_table_m.size)
            row['old_file_old_loader_s'], row['old_file_old_loader_cpu_s'] = \
                load_times(lambda: old_loader(old))
            row['old_file_new_loader_s'], row['old_file_new_loader_cpu_s'] = \
                load_times(lambda: load_spacetime(old))
            figures.append(benchlib.figure(
                metric, t_new * 1e3, 'ms',
                baseline=f'0.1.0 file ({row["old_points"]} points, cubic) as 0.1.0 loaded it '
                '(pure-Python YAML)', baseline_value=row['old_file_old_loader_s'] * 1e3,
                goal=f'<= {GOAL_LOAD_S * 1e3:g} ms', met=t_new <= GOAL_LOAD_S,
                cpu_ms=cpu_new * 1e3, baseline_cpu_ms=row['old_file_old_loader_cpu_s'] * 1e3,
                old_file_new_loader_ms=row['old_file_new_loader_s'] * 1e3))
        else:
            figures.append(benchlib.figure(metric, t_new * 1e3, 'ms', cpu_ms=cpu_new * 1e3,
                                           goal=f'<= {GOAL_LOAD_S * 1e3:g} ms',
                                           met=t_new <= GOAL_LOAD_S))
        loads[name] = row
    details['load'] = loads

    # 3. controller lookup
    n = 5000 if args.quick else 40000
    cost = controller_cost('schwarzschild_paper', n)
    details['controller_lookup'] = cost
    figures.append(benchlib.figure(
        'controller table lookup per control step (v(r) and (k − k_mem) sin θ, '
        'schwarzschild_paper)', cost['ours_us'], 'us',
        baseline='numpy path it replaced (tables.v_mps, tables.k_mps2 on a scalar)',
        baseline_value=cost['numpy_us'], goal='<= 0.2 x baseline (no numpy on scalars)',
        met=cost['ours_us'] <= 0.2 * cost['numpy_us'],
        max_rel_diff_to_numpy_path=cost['max_rel_diff']))
    details['load_average_end'] = os.getloadavg()
    benchlib.write_result('tables', figures, quick=args.quick, **details)
    return 0


if __name__ == '__main__':
    t0 = time.monotonic()
    rc = main()
    print(f'bench_tables: {time.monotonic() - t0:.1f} s', file=sys.stderr)
    sys.exit(rc)
