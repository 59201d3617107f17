"""Accuracy when the robot is not its files (issue 24 item 5): the table of the note.

Every run is lockstep, ≥ 3 radial periods, against the prediction from its own start, on a
simulated truth that differs from the files the graph reads (`config/truth/lab_tolerances.yaml`
and the calibration tests' hidden truth, `tests/data/calibration_hidden_truth.yaml`):

0. the perfect twin (no truth) over ≥ 20 starts per surface (issue 24 item 0);
1. flat floor and the designed membrane (`schwarzschild_strong`), mocap, truth on, no
   calibration step: the closed-loop realization learns one radial period, then the orbit
   is measured; starts spread over the reach map (`core.reach.spread_starts`);
2. the designed membrane, tilt only, truth on, after `gr-demo --calibrate` (the real graph,
   `gr-demo` processes);
3. the same as 1 and 2 with the open-loop law and the nominal files, beside them;
4. the paper's spacetime (`schwarzschild_isotropic`, r0 0.12 m), mocap, truth on, after the
   calibration: the measured error against what `gr-spacetime budget` predicts from the
   calibration's σ.

Rows 1 and 3 run the graph's loop without ROS (`gr_robot_control.core.closed_loop`, checked
against the graph by tests/test_closed_loop_sweep.py); rows 2 and 4 run `gr-demo`.
`--quick`: fewer starts, row 1 and 3 only.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import tempfile

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import figure, write_result  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TRUTHS = {'lab_tolerances': REPO / 'config/truth/lab_tolerances.yaml',
          'hidden': REPO / 'tests/data/calibration_hidden_truth.yaml'}
LOOP_TRUTHS = {'nominal': None, **TRUTHS}     # nominal: the perfect twin (issue 24 item 0)


def _loop_rows(n_starts: int, design_dir: Path) -> tuple[list[dict], dict]:
    from gr_bringup.cli.demo_membrane import design_membrane
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
    from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
    from gr_membrane_model.core.reach import reach_map, RobotLimits, spread_starts
    from gr_membrane_model.core.spacetime_file import load_spacetime
    from gr_membrane_model.core.truth import load_truth
    from gr_robot_control.core.closed_loop import duration_for, run_loop
    from gr_robot_control.core.robot import load_robot
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_strong'))
    robot = load_robot(resolve_config('robots', 'lab_vehicle'))
    limits = RobotLimits.from_file(resolve_config('robots', 'lab_vehicle'))
    surfaces = {'flat_floor': flat_floor(),
                'designed': load_membrane(design_membrane(tables, design_dir))}
    rows = []
    for sname, mem in surfaces.items():
        inner = reach_map(tables, mem, limits).realizable_intervals_m[0][0]
        starts = spread_starts(tables, mem, limits, n=n_starts, periapsis_min_m=1.2 * inner,
                               r0_m=np.linspace(0.1, 0.4, 7),
                               headings_deg=np.linspace(40.0, 140.0, 11))
        for tname, tpath in LOOP_TRUTHS.items():
            truth = load_truth(tpath)
            for real in ('auto', 'off'):
                for s in starts:
                    probe = predict_orbit(tables, s.r0_m, heading_rad=s.heading_rad,
                                          t_end_s=200.0, n_samples=6000)
                    period = analyze_orbit(probe.t, probe.x_m, probe.y_m,
                                           smooth=False).radial_period_s
                    learn = period if real == 'auto' and tpath is not None else 0.0
                    d = duration_for(tables, s.r0_m, s.heading_rad, 3,
                                     standing=not mem.is_flat) + learn
                    row = {'surface': sname, 'truth': tname, 'realization': real,
                           'r0_m': s.r0_m, 'heading_deg': math.degrees(s.heading_rad),
                           'eccentricity': s.eccentricity}
                    try:
                        run = run_loop(tables, s.r0_m, s.heading_rad, d, membrane=mem,
                                       robot=robot, truth=truth, settle_s=0.25 + learn,
                                       controller={'realization': real})
                        row.update(precession_rel=run.precession_rel_error,
                                   period_rel=run.period_rel_error,
                                   orbits=run.measured.n_orbits)
                    except ValueError as exc:      # the orbit left the table, the reach
                        row.update(precession_rel=math.nan, period_rel=math.nan,
                                   error=str(exc)[:200])
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    return rows, _worst(rows)


def _worst(rows: list[dict]) -> dict:
    """Per (surface, truth, realization): starts, lost starts, worst and median errors."""
    worst = {}
    for r in rows:
        key = (r['surface'], r['truth'], r['realization'])
        if key in worst:
            continue
        ok = [x for x in rows if (x['surface'], x['truth'], x['realization']) == key]
        p = [abs(x['precession_rel']) for x in ok]
        t = [abs(x['period_rel']) for x in ok]
        worst[key] = {'starts': len(ok), 'failed': sum(not math.isfinite(x) for x in p),
                      'precession_rel_max': max(x for x in p if math.isfinite(x)),
                      'precession_rel_median': float(np.nanmedian(p)),
                      'period_rel_max': max(x for x in t if math.isfinite(x))}
    return worst


def rows_from_log(path: Path) -> list[dict]:
    """The loop rows a run printed (one JSON object per line), e.g. of a run whose graph part
    failed after its loop part had finished."""
    return [json.loads(line) for line in path.read_text().splitlines()
            if line.startswith('{"surface"')]


def _demo(out: Path, *args: str, domain: int) -> dict:
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': str(domain)}
    subprocess.run([str(REPO / '.bin/gr-demo'), '--no-record', '--out', str(out), *args],
                   check=True, env=env, stdout=subprocess.DEVNULL, timeout=1800)
    return json.loads((out / 'summary.json').read_text())


def _errors(summary: dict) -> tuple[float, float]:
    m, p = summary['measured'], summary['predicted']
    return (m['precession_rad_per_orbit'] / p['precession_rad_per_orbit'] - 1,
            m['radial_period_s'] / p['radial_period_s'] - 1)


def _graph_rows(work: Path) -> list[dict]:
    """Rows 2, 3 (tilt) and 4, with the real graph."""
    rows = []
    designed = work / 'designed'
    _demo(designed, '--design', '--spacetime', 'schwarzschild_strong', '--orbits', '1',
          '--learn-s', '0', domain=71)
    mem = next(designed.glob('*_modulus_design.yaml'))
    for tname, tpath in TRUTHS.items():
        cal = work / f'cal_{tname}'
        env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
               'ROS_DOMAIN_ID': '72'}
        subprocess.run([str(REPO / '.bin/gr-demo'), '--calibrate', '--truth', str(tpath),
                        '--membrane', str(mem), '--out', str(cal)], check=True, env=env,
                       stdout=subprocess.DEVNULL, timeout=1800)
        c = cal / 'calibrated'
        mount = json.loads((c / 'calibration.json').read_text())
        rpy = _mount(c / 'tilt_mount.yaml')
        # the demo's start (0.2 of a period before a periapsis) and a more eccentric one
        for r0, h, pre in ((0.3, 90.0, 0.2), (0.25, 110.0, 0.0)):
            start = ['--spacetime', 'schwarzschild_strong', '--r0', str(r0), '--heading-deg',
                     str(h), '--start-before-periapsis', str(pre), '--orbits', '3',
                     '--membrane', str(mem), '--state-source', 'tilt', '--imu-rate-hz', '100',
                     '--truth', str(tpath)]
            after = _demo(work / f'tilt_{tname}_{r0}', *start, '--believed-robot',
                          str(c / 'robot.yaml'), '--believed-membrane', str(c / 'membrane.yaml'),
                          '--tilt', f'mount_rpy_rad={rpy}', domain=73)
            before = _demo(work / f'tilt_{tname}_{r0}_open', *start, '--realization', 'off',
                           domain=74)
            for label, s in (('after calibration, realization auto', after),
                             ('open loop, nominal files', before)):
                p, t = _errors(s)
                rows.append({'row': 'designed membrane, tilt only', 'truth': tname,
                             'case': label, 'r0_m': r0, 'heading_deg': h,
                             'precession_rel': p, 'period_rel': t})
                print(json.dumps(rows[-1]), flush=True)
        # row 4: the paper's spacetime on the flat floor, mocap, after the calibration
        from gr_membrane_model.core.budget import budget, calibration_sigma
        from gr_common.core.paths import resolve_config
        from gr_membrane_model.core.spacetime_file import load_spacetime
        tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))
        flat_cal = work / f'cal_flat_{tname}'
        subprocess.run([str(REPO / '.bin/gr-demo'), '--calibrate', '--truth', str(tpath),
                        '--out', str(flat_cal)], check=True, env=env,
                       stdout=subprocess.DEVNULL, timeout=1800)
        robot_cal = flat_cal / 'calibrated' / 'robot.yaml'
        b = budget(tables, None, 0.12, math.radians(100.0),
                   robot_sigma=calibration_sigma(robot_cal, None))
        expected = b.as_dict()['expected']
        for real in ('auto', 'off'):
            s = _demo(work / f'paper_{tname}_{real}', '--spacetime', 'schwarzschild_isotropic',
                      '--r0', '0.12', '--heading-deg', '100', '--start-before-periapsis', '0',
                      '--orbits', '3', '--truth', str(tpath), '--believed-robot',
                      str(robot_cal), '--realization', real, domain=75)
            p, t = _errors(s)
            rows.append({'row': "the paper's spacetime, r0 0.12 m, mocap, after calibration",
                         'truth': tname, 'case': f'realization {real}', 'precession_rel': p,
                         'period_rel': t, 'budget_expected': expected,
                         'calibration': mount.get('fitted', mount) if isinstance(mount, dict)
                         else None})
            print(json.dumps(rows[-1], default=str), flush=True)
    return rows


def _mount(path: Path) -> str:
    import yaml
    doc = yaml.safe_load(path.read_text())
    node = next(iter(doc.values()))['ros__parameters']
    rpy = node.get('mount_rpy_rad') or next(iter(node.values())).get('mount_rpy_rad')
    return '[' + ','.join(f'{float(a):.6g}' for a in rpy) + ']'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--starts', type=int, default=None)
    ap.add_argument('--rows-from', type=Path, default=None, metavar='LOG',
                    help='with --part loop: take the loop rows a previous run printed (its '
                         'stdout) instead of running them again')
    ap.add_argument('--part', choices=('all', 'loop', 'graph'), default='all',
                    help='loop: rows 0, 1, 3 (the lockstep loop); graph: rows 2 and 4 (gr-demo)')
    a = ap.parse_args(argv)
    n = a.starts or (4 if a.quick else 20)
    rows, worst, graph = [], {}, []
    with tempfile.TemporaryDirectory() as tmp:
        if a.part in ('all', 'loop') and a.rows_from is not None:
            rows = rows_from_log(a.rows_from)
            worst = _worst(rows)
        elif a.part in ('all', 'loop'):
            rows, worst = _loop_rows(n, Path(tmp) / 'design')
        if a.part in ('all', 'graph') and not a.quick:
            graph = _graph_rows(Path(tmp))
    figs = []
    for (sname, tname, real), w in worst.items():
        if tname == 'nominal':
            if real == 'auto':
                figs.append(figure(f'perfect twin across the reach map, {sname}, mocap, '
                                   f'{w["starts"]} starts: worst |precession error|',
                                   w['precession_rel_max'], '', goal='≤ 0.03 and period ≤ '
                                   '0.005 for every start', met=w['precession_rel_max'] <= 0.03
                                   and w['period_rel_max'] <= 0.005 and w['failed'] == 0,
                                   period_rel_max=w['period_rel_max']))
            continue
        if real != 'auto':
            continue
        off = worst[(sname, tname, 'off')]
        figs.append(figure(f'worst |precession error|, {sname}, mocap, truth {tname}, no '
                           f'calibration, {w["starts"]} starts', w['precession_rel_max'], '',
                           baseline='open-loop law, nominal files, same starts',
                           baseline_value=off['precession_rel_max'],
                           goal='≤ 0.03', met=w['precession_rel_max'] <= 0.03
                           and w['failed'] == 0, failed_starts=w['failed']))
        figs.append(figure(f'worst |radial period error|, {sname}, mocap, truth {tname}',
                           w['period_rel_max'], '', baseline='open-loop law, nominal files',
                           baseline_value=off['period_rel_max'], goal='≤ 0.005',
                           met=w['period_rel_max'] <= 0.005))
    for r in graph:
        figs.append(figure(f'{r["row"]}: {r["case"]}, truth {r["truth"]}'
                           + (f', r0 {r["r0_m"]} heading {r["heading_deg"]}'
                              if 'r0_m' in r else ''), r['precession_rel'], '',
                           period_rel=r['period_rel']))
    write_result('accuracy' if a.part == 'all' else f'accuracy_{a.part}', figs,
                 loop_rows=rows, worst={'/'.join(k): v for k, v in worst.items()},
                 graph_rows=graph)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
