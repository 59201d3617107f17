"""`gr-spacetime reach SPACETIME --membrane M --robot R [--r0 R0 --heading-deg H]`.

Prints the radii where the spacetime's law is realizable by that robot on that membrane
(`core.reach.reach_map`: the wheels can add the turning the law asks beyond the membrane's own,
the vehicle can be there) and, for a start, the orbit it leads to (`core.reach.orbit_reach`):
periapsis, apoapsis, precession, radial period, and whether it enters the actuator, leaves
the membrane or crosses radii beyond the robot. Exit 0 if the start's orbit (or, without a
start, some radius) is realizable, 1 if not, 2 on bad input. `--json` prints one JSON object.
"""
from __future__ import annotations

import json
import math


def add_parser(sub) -> None:
    p = sub.add_parser('reach', help='where a robot can realise a spacetime on a membrane, and '
                       'the orbit a start leads to')
    p.add_argument('spacetime', help='spacetime file or bare name in config/spacetimes/')
    p.add_argument('--membrane', default='flat_floor',
                   help='membrane file or bare name in config/membranes/ (default flat_floor)')
    p.add_argument('--robot', default='lab_vehicle',
                   help='robot file or bare name in config/robots/ (default lab_vehicle)')
    p.add_argument('--r0', type=float, help='start radius [m]')
    p.add_argument('--heading-deg', type=float, default=90.0,
                   help='start heading θ from the outward radial [deg] (default 90)')
    p.add_argument('--orbits', type=int, default=5, help='radial periods to simulate (5)')
    p.add_argument('--json', action='store_true', help='one JSON object on stdout')


def run(args) -> int:
    from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.reach import orbit_reach, reach_map, RobotLimits
    from gr_membrane_model.core.spacetime_file import load_spacetime
    tables = load_spacetime(resolve_config('spacetimes', args.spacetime))
    membrane = flat_floor() if args.membrane == 'flat_floor' else \
        load_membrane(resolve_config('membranes', args.membrane))
    robot = RobotLimits.from_file(resolve_config('robots', args.robot))
    m = reach_map(tables, membrane, robot)
    out = {'spacetime': tables.name, 'membrane': membrane.name, 'robot': robot.name,
           'realizable_intervals_m': [list(s) for s in m.realizable_intervals_m],
           'beyond_robot_intervals_m': [list(s) for s in m.short_intervals_m],
           'actuator_radius_m': m.actuator_radius_m, 'membrane_radius_m': m.membrane_radius_m,
           'max_omega_required_radps': float(m.omega_required_radps.max()),
           'max_wheel_speed_required_radps': float(m.wheel_required_radps.max())}
    ok = bool(m.realizable_intervals_m)
    orbit = None
    if args.r0 is not None:
        orbit = orbit_reach(tables, membrane, robot, args.r0, math.radians(args.heading_deg),
                            orbits=args.orbits, reach=m)
        ok = orbit.ok
        out['orbit'] = {'r0_m': orbit.r0_m, 'heading_deg': args.heading_deg,
                        'periapsis_m': orbit.periapsis_m, 'apoapsis_m': orbit.apoapsis_m,
                        'precession_rad_per_orbit': orbit.precession_rad_per_orbit,
                        'radial_period_s': orbit.radial_period_s, 'n_orbits': orbit.n_orbits,
                        'enters_actuator': orbit.enters_actuator,
                        'leaves_membrane': orbit.leaves_membrane, 'captured': orbit.captured,
                        'outside_reach': orbit.outside_reach,
                        'peak_wheel_speed_radps': orbit.peak_wheel_speed_radps,
                        'peak_omega_radps': orbit.peak_omega_radps,
                        'limits_exceeded': list(orbit.limits_exceeded),
                        'binding_limit': orbit.binding_limit, 'ok': orbit.ok}
    if args.json:
        print(json.dumps(out, default=float))
        return 0 if ok else 1

    def spans(s):
        return ', '.join(f'[{a:.4f}, {b:.4f}]' for a, b in s) or 'none'
    print(f'{tables.name} on {membrane.name} with robot {robot.name}:')
    print(f'  realizable at r in {spans(m.realizable_intervals_m)} m')
    print(f'  beyond the robot (wheels saturate) at r in {spans(m.short_intervals_m)} m')
    if m.actuator_radius_m > 0:
        print(f'  actuator disc r < {m.actuator_radius_m:g} m (the vehicle cannot be there)')
    print(f'  needs up to {out["max_omega_required_radps"]:.3g} rad/s yaw rate, '
          f'{out["max_wheel_speed_required_radps"]:.3g} rad/s wheel speed')
    if orbit is not None:
        print('  ' + orbit.describe())
    return 0 if ok else 1
