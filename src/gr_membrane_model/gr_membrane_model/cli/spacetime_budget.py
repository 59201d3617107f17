"""`gr-spacetime budget SPACETIME --r0 R --heading-deg H [--membrane M] [--robot R]
[--state-source mocap|tilt] [--target-precession-pct P] [--imu-rate-hz F] [--json]`.

Prints the error budget of the planned orbit (`core.budget.budget`): the relative change of the
precession per orbit and of the radial period per unit of each error source, the tolerance each
source needs for the target precession accuracy, and the accuracy to expect from the robot's
and the membrane's calibration 1σ (which came from the files and which are assumed). Exit 0,
1 on bad input or an orbit the budget cannot be formed for. `--json` prints one JSON object.
"""
from __future__ import annotations

import json
import math


def add_parser(sub) -> None:
    p = sub.add_parser('budget', help='error budget of a planned orbit: precession and period '
                       'per unit of each error source, tolerances, expected accuracy')
    p.add_argument('spacetime', help='spacetime file or bare name in config/spacetimes/')
    p.add_argument('--r0', type=float, required=True, help='start radius [m]')
    p.add_argument('--heading-deg', type=float, required=True,
                   help='start heading θ from the outward radial [deg]')
    p.add_argument('--membrane', default='flat_floor',
                   help='membrane file or bare name in config/membranes/ (default flat_floor)')
    p.add_argument('--robot', default='lab_vehicle',
                   help='robot file or bare name in config/robots/ (its calibration σ)')
    p.add_argument('--state-source', choices=('mocap', 'tilt'), default='mocap',
                   help='what the controller reads the state from (default mocap)')
    p.add_argument('--target-precession-pct', type=float, default=3.0,
                   help='precession accuracy the tolerances are for [%%] (default 3)')
    p.add_argument('--imu-rate-hz', type=float, default=50.0,
                   help='IMU/control rate of the radius-noise row [Hz] (default 50)')
    p.add_argument('--noise-sigma-m', type=float, default=1e-3,
                   help='σ_r of the radius-noise row [m] (default 0.001)')
    p.add_argument('--noise-seeds', type=int, default=8,
                   help='seeds of the radius-noise row (default 8; 0 skips it)')
    p.add_argument('--orbits', type=int, default=3, help='radial periods per run (default 3)')
    p.add_argument('--json', action='store_true', help='one JSON object on stdout')


def run(args) -> int:
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.budget import budget, calibration_sigma, UNITS
    from gr_membrane_model.core.membrane_profile import load_membrane_named
    from gr_membrane_model.core.spacetime_file import load_spacetime
    tables = load_spacetime(resolve_config('spacetimes', args.spacetime))
    membrane = load_membrane_named(args.membrane)
    robot_path = resolve_config('robots', args.robot)
    sigma = calibration_sigma(robot_path, membrane)
    b = budget(tables, membrane, args.r0, math.radians(args.heading_deg),
               state_source=args.state_source, robot_sigma=sigma,
               target_precession_pct=args.target_precession_pct, imu_rate_hz=args.imu_rate_hz,
               noise_sigma_m=args.noise_sigma_m, noise_seeds=args.noise_seeds,
               orbits=args.orbits)
    out = b.as_dict()
    out.update({'spacetime': tables.name, 'membrane': membrane.name,
                'robot': str(robot_path)})
    if args.json:
        print(json.dumps(out, default=float))
        return 0
    o = out['orbit']
    print(f'{tables.name} on {membrane.name}, state from {args.state_source}: orbit from '
          f'r0 = {o["r0_m"]:.4g} m, heading {o["heading_deg"]:.4g}°')
    print(f'  precession {o["precession_rad_per_orbit"]:.5g} rad/orbit, radial period '
          f'{o["radial_period_s"]:.5g} s, periapsis {o["periapsis_m"]:.4g} m, apoapsis '
          f'{o["apoapsis_m"]:.4g} m ({o["orbits_simulated"]} orbits per run)')
    print(f'  {"source":22s} {"precession/unit":>16s} {"period/unit":>12s} '
          f'{"tolerance for " + format(b.target_precession_pct, "g") + " %":>20s}  unit')
    for k, s in out['sensitivity'].items():
        tol = out['tolerance'][k]
        tol_s = '—' if tol is None else f'±{tol:.3g}'
        print(f'  {k:22s} {s["precession_rel"]:16.4g} {s["period_rel"]:12.4g} {tol_s:>20s}'
              f'  {UNITS[k]}')
        if s.get('note'):
            print(f'      {s["note"]}')
        if not s['linear']:
            print(f'      nonlinear: h and h/2 differ by {100 * s["nonlinearity"]:.0f} %')
    e = out['expected']
    print('  expected accuracy from the calibration (1σ):')
    for k, c in e['contributions'].items():
        sig = e['sigma'][f'{k}_rel']
        print(f'    {k:20s} σ {100 * sig["value"]:6.3g} % ({sig["from"]:10s}) → precession '
              f'{100 * c["precession_rel"]:+8.3g} %, period {100 * c["period_rel"]:+8.3g} %')
    print(f'    root-sum-square: precession ±{100 * e["precession_rel"]:.3g} %, period '
          f'±{100 * e["period_rel"]:.3g} %')
    for n in out['notes']:
        print(f'  note: {n}')
    return 0
