"""gr-orbit: simulate and analyse orbits of a programmed spacetime.

  gr-orbit simulate --spacetime FILE --r0 R --heading-deg THETA (--t-end S | --orbits N)
                    [--model vehicle|geodesic|marble] --out DIR
  gr-orbit sweep ...      (cli/orbit_sweep.py)
  gr-orbit figures ...    (cli/orbit_figures.py)

simulate writes DIR/orbit.json (precession_rad_per_orbit, semi_major_axis_m, eccentricity,
latus_rectum_m, radial_period_s, captured, speed_residual_max, ...), DIR/trajectory.csv
(t_s,x_m,y_m,r_m,phi_rad,v_mps) and DIR/orbit.png. THETA is the paper's θ: the angle from the
outward radial direction to the initial velocity, counter-clockwise positive; the start point is
(R, 0) and the initial speed is v(R) from the file.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
from pathlib import Path
import sys

import numpy as np


_UNAVAILABLE: dict[str, str] = {}


def _register_optional(sub, module: str, command: str) -> None:
    """Add P2's sub-command; if its module fails to import, using it reports why (exit 1)."""
    try:
        mod = importlib.import_module(f'gr_membrane_model.cli.{module}')
        mod.register(sub)
    except Exception as exc:  # noqa: BLE001 - reported in full when the sub-command is used
        _UNAVAILABLE[command] = (f'gr-orbit {command} is unavailable: '
                                 f'gr_membrane_model.cli.{module} failed to import or register '
                                 f'({type(exc).__name__}: {exc})')
        sub.add_parser(command, help='(unavailable: see gr-orbit ' + command + ')')


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-orbit', description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split('\n\n', 1)[1])
    sub = ap.add_subparsers(dest='command', required=True)
    s = sub.add_parser('simulate', help='one orbit: JSON figures, CSV trajectory, PNG plot')
    s.add_argument('--spacetime', required=True,
                   help='spacetime file, or the bare name of one in config/spacetimes/')
    s.add_argument('--r0', type=float, required=True, help='start radius [m]; start at (R, 0)')
    s.add_argument('--heading-deg', type=float, required=True,
                   help='θ: angle from the outward radial direction to the velocity [deg], CCW +')
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument('--t-end', type=float, help='duration [s]')
    g.add_argument('--orbits', type=int, help='number of radial periods')
    s.add_argument('--model', choices=('vehicle', 'geodesic', 'marble'), default='vehicle')
    s.add_argument('--out', required=True, help='output directory')
    s.add_argument('--rtol', type=float, default=1e-10, help='integrator relative tolerance')
    s.add_argument('--samples', type=int, default=20000, help='trajectory samples written')
    s.add_argument('--membrane', help='membrane file for --model marble (default: the '
                   "spacetime's membrane, else a 0.1 m parabolic sag)")
    s.add_argument('--mu', type=float, default=0.08, help='marble rolling friction μ')
    s.add_argument('--no-plot', action='store_true', help='skip orbit.png')
    s.set_defaults(func=simulate_command)
    _register_optional(sub, 'orbit_sweep', 'sweep')
    _register_optional(sub, 'orbit_figures', 'figures')
    return ap


def _marble_membrane(args, tables):
    from gr_membrane_model.core.metrics import MembraneEmergentMetric, parabolic_membrane
    from gr_membrane_model.core.orbits import metric_of_tables
    if args.membrane:
        from gr_membrane_model.core.membrane_profile import load_membrane
        from gr_common.core.paths import resolve_config
        return load_membrane(resolve_config('membranes', args.membrane))
    m = metric_of_tables(tables)
    if isinstance(m, MembraneEmergentMetric):
        return m.membrane
    return parabolic_membrane()


def run_simulation(tables, r0_m: float, heading_rad: float, model: str = 'vehicle',
                   t_end_s: float | None = None, n_orbits: int | None = None,
                   rtol: float = 1e-10, n_samples: int = 20000, membrane=None, mu: float = 0.08):
    """Run one model from a spacetime's initial state; returns (OrbitResult, OrbitStats, dict)."""
    from gr_membrane_model.core.dynamics import (simulate_geodesic, simulate_marble,
                                                 simulate_vehicle)
    from gr_membrane_model.core.orbits import analyze_result, metric_of_tables, speed_residual
    if not tables.contains(r0_m):
        raise ValueError(f'--r0 {r0_m} m is outside the table [{tables.r_min_m}, '
                         f'{tables.r_max_m}] m of {tables.name}')
    v0 = tables.v_mps(r0_m)
    if model == 'vehicle':
        res = simulate_vehicle(tables, r0_m, heading_rad, t_end_s=t_end_s, n_orbits=n_orbits,
                               rtol=rtol, n_samples=n_samples)
    elif model == 'geodesic':
        metric = metric_of_tables(tables)
        if metric is None:
            raise ValueError(f'{tables.name}: the file names no metric, so no geodesic model')
        res = simulate_geodesic(metric, r0_m, heading_rad, v0, t_end_s=t_end_s,
                                n_orbits=n_orbits, rtol=min(rtol, 1e-10), n_samples=n_samples,
                                r_capture_m=tables.r_min_m, r_edge_m=tables.r_max_m)
    else:
        res = simulate_marble(membrane, r0_m, heading_rad, v0, t_end_s=t_end_s or 60.0, mu=mu,
                              rtol=min(rtol, 1e-9), n_samples=n_samples)
    stats = analyze_result(res, r_capture_m=tables.r_min_m * 1.001)
    r = res.r_m
    inside = (r >= tables.r_min_m) & (r <= tables.r_max_m)
    if model == 'vehicle':
        # speed from the positions (central differences), not from the model's own state
        v = np.hypot(np.gradient(res.x_m, res.t), np.gradient(res.y_m, res.t))
        inside[[0, -1]] = False
    else:
        v = res.v_mps
    resid = speed_residual(r[inside], v[inside], lambda q: np.square(tables.v_mps(q)))
    figures = {
        'model': model, 'spacetime': tables.name, 'spacetime_hash': tables.content_hash(),
        'r0_m': r0_m, 'heading_deg': math.degrees(heading_rad), 'v0_mps': v0,
        'precession_rad_per_orbit': stats.precession_rad_per_orbit,
        'precession_each_rad': list(stats.precession_each_rad),
        'semi_major_axis_m': stats.semi_major_axis_m, 'eccentricity': stats.eccentricity,
        'latus_rectum_m': stats.latus_rectum_m, 'radial_period_s': stats.radial_period_s,
        'azimuthal_period_s': stats.azimuthal_period_s, 'n_orbits': stats.n_orbits,
        'captured': bool(stats.captured or res.captured),
        'speed_residual_max': float(np.max(resid)) if resid.size else float('nan'),
        'status': res.status, 'message': res.message, 'terminated_by': res.terminated_by,
        't_end_s': float(res.t[-1]),
    }
    return res, stats, figures


def _plot(path: Path, res, tables, figures) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.8))
    ax[0].plot(res.x_m, res.y_m, lw=0.6)
    ax[0].plot([res.x_m[0]], [res.y_m[0]], 'o', ms=4, label='start')
    ax[0].set_aspect('equal')
    ax[0].set_xlabel('x [m]')
    ax[0].set_ylabel('y [m]')
    ax[0].set_title(f'{figures["model"]} on {tables.name}')
    ax[0].legend(loc='upper right', fontsize=8)
    ax[1].plot(res.t, res.r_m, lw=0.6)
    ax[1].set_xlabel('t [s]')
    ax[1].set_ylabel('r [m]')
    p = figures['precession_rad_per_orbit']
    A, e = figures['semi_major_axis_m'], figures['eccentricity']
    ax[1].set_title(f'A = {A:.4g} m, e = {e:.3g}, Δφ = {p:.5g} rad/orbit' if p == p else 'r(t)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def simulate_command(args) -> int:
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.spacetime_file import load_spacetime
    tables = load_spacetime(resolve_config('spacetimes', args.spacetime))
    if args.t_end is not None and not args.t_end > 0:
        raise ValueError(f'--t-end must be > 0, got {args.t_end}')
    if args.orbits is not None and args.orbits < 1:
        raise ValueError(f'--orbits must be >= 1, got {args.orbits}')
    membrane = _marble_membrane(args, tables) if args.model == 'marble' else None
    res, _stats, figures = run_simulation(
        tables, args.r0, math.radians(args.heading_deg), args.model, t_end_s=args.t_end,
        n_orbits=args.orbits, rtol=args.rtol, n_samples=args.samples, membrane=membrane,
        mu=args.mu)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'orbit.json').write_text(json.dumps(figures, indent=2, default=float) + '\n')
    r, phi = res.r_m, res.phi_rad
    v = res.v_mps if res.v_mps is not None else np.full_like(r, np.nan)
    np.savetxt(out / 'trajectory.csv', np.column_stack((res.t, res.x_m, res.y_m, r, phi, v)),
               delimiter=',', header='t_s,x_m,y_m,r_m,phi_rad,v_mps', comments='', fmt='%.12g')
    if not args.no_plot:
        _plot(out / 'orbit.png', res, tables, figures)
    print(f'{out}/orbit.json: precession {figures["precession_rad_per_orbit"]:.9g} rad/orbit, '
          f'A {figures["semi_major_axis_m"]:.6g} m, e {figures["eccentricity"]:.4g}, '
          f'T_r {figures["radial_period_s"]:.6g} s, captured {figures["captured"]}')
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] in _UNAVAILABLE:
        print(f'error: {_UNAVAILABLE[argv[0]]}', file=sys.stderr)
        return 1
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
