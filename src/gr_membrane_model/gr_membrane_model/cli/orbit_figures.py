"""gr-orbit figures: the paper's simulation figures, regenerated, plus the emergent metric.

  gr-orbit figures --out DIR [--membrane lab_spandex] [--quick] [--no-progress]

Writes into DIR (matplotlib, Agg backend):
  fig2c_active_vs_passive.png   active vehicle (constant speed, k = C g |z'|) vs passive marble
                                (Eqs. passive1/2, μ from Methods A) on the same membrane, same
                                start position and velocity: trajectory, r(t), speed(t)
  fig6a_speed_and_turning.png   v(r) and k(r) programming Schwarzschild, r_s = 3.1 mm,
                                v(0.05 m) = 0.225 m/s, both forms; inset: an orbit with A ≈ 0.3 m
  fig6b_precession.png          precession vs 1/ℓ with the 3π and 4π r_s/ℓ lines, both forms;
                                dots: orbits with their own E (A = 0.3–0.9 m), crosses: the
                                paper's orbits sharing one table (start 0.3 m, θ = 40–90°)
  fig6c_kepler.png              orbital period T vs A with Kepler's T = 2π √(A³/M)
  fig7_horizon.png              orbits near the horizon (captured at r = r_s) and inside it
                                (repelled: k < 0 there), paper's analytic program
  emergent_metric.png           α²(r), Φ²(r) of the lab membrane's emergent metric at constant
                                speed (Eqs. alpha1, Phi1), the figure the paper lacks
  figures.json                  the numbers behind each figure
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import math
from pathlib import Path
import time
from typing import Callable

import numpy as np

R_S = 0.0031
R0 = 0.05
V0 = 0.225


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


@dataclass(frozen=True)
class SpeedTurning:
    """Minimal v(r), k(r) source for P1's simulate_vehicle (speed_and_turning duck type)."""

    v: Callable
    k: Callable
    r_min_m: float
    r_max_m: float

    def v_mps(self, r):
        return self.v(r)

    def k_mps2(self, r):
        return self.k(r)


def constant_speed_on(profile, v_mps: float) -> SpeedTurning:
    """The paper's active vehicle: constant speed, a = k sin θ with k = C g |z'(r)|."""
    return SpeedTurning(lambda r: np.full(np.shape(r), float(v_mps)) if np.ndim(r) else
                        float(v_mps), profile.k_mps2, 0.0, float(profile.radius_m))


# ---------------------------------------------------------------------------- Fig. 2c
def active_vs_passive(profile, r0_m: float = 0.7, heading_deg: float = 100.0,
                      v0_mps: float = 0.45, mu: float = 0.1 / 1.5, t_end_s: float = 15.0,
                      rtol: float = 1e-6) -> dict:
    """Vehicle and marble from the same start; figure accuracy (RK45, rtol 1e-6): the tabled
    profile's PCHIP has kinks in z'' at its nodes, which makes tight tolerances slow."""
    from gr_membrane_model.core.dynamics import simulate_marble, simulate_vehicle
    th = math.radians(heading_deg)
    veh = simulate_vehicle(constant_speed_on(profile, v0_mps), r0_m, th, t_end_s=t_end_s,
                           rtol=rtol, n_samples=2000, r_edge_m=profile.radius_m * 0.999,
                           method='RK45')
    mar = simulate_marble(profile, r0_m, th, v0_mps, t_end_s=t_end_s, mu=mu, rtol=rtol,
                          n_samples=2000, method='RK45')
    vv = np.hypot(np.gradient(veh.x_m, veh.t), np.gradient(veh.y_m, veh.t))
    return {'vehicle': veh, 'marble': mar, 'vehicle_speed': vv,
            'summary': {'r0_m': r0_m, 'heading_deg': heading_deg, 'v0_mps': v0_mps, 'mu': mu,
                        'vehicle_revolutions': float(abs(np.unwrap(np.arctan2(
                            veh.y_m, veh.x_m))[-1]) / (2 * math.pi)),
                        'marble_revolutions': float(abs(np.unwrap(np.arctan2(
                            mar.y_m, mar.x_m))[-1]) / (2 * math.pi)),
                        'vehicle_speed_range_mps': [float(vv[1:-1].min()),
                                                    float(vv[1:-1].max())],
                        'marble_final_speed_mps': float(mar.v_mps[-1]),
                        'marble_t_end_s': float(mar.t[-1])}}


def plot_active_vs_passive(path: Path, data: dict, profile) -> None:
    plt = _plt()
    veh, mar = data['vehicle'], data['marble']
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    ax[0].plot(veh.x_m, veh.y_m, 'r-', lw=1, label='active vehicle')
    ax[0].plot(mar.x_m, mar.y_m, 'b-', lw=1, label='passive marble')
    circ = np.linspace(0, 2 * np.pi, 200)
    ax[0].plot(profile.radius_m * np.cos(circ), profile.radius_m * np.sin(circ), 'k-', lw=0.5)
    ax[0].set_aspect('equal')
    ax[0].set_xlabel('x [m]')
    ax[0].set_ylabel('y [m]')
    ax[0].legend(fontsize=8)
    ax[1].plot(veh.t, veh.r_m, 'r-', mar.t, mar.r_m, 'b-')
    ax[1].set_xlabel('t [s]')
    ax[1].set_ylabel('r [m]')
    ax[2].plot(veh.t[1:-1], data['vehicle_speed'][1:-1], 'r-', mar.t, mar.v_mps, 'b-')
    ax[2].set_xlabel('t [s]')
    ax[2].set_ylabel('speed [m/s]')
    fig.suptitle(f'Fig. 2c: active vs passive on {profile.name} (same start, same speed)')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------- Fig. 6a
def speed_and_turning(r_s_m: float = R_S, r0_m: float = R0, v0_mps: float = V0) -> dict:
    from gr_membrane_model.core.dynamics import simulate_vehicle
    from gr_membrane_model.core.metrics import make_metric
    from gr_membrane_model.core.programming import program_metric, schwarzschild_paper_analytic
    out = {}
    for kind in ('schwarzschild_paper', 'schwarzschild_isotropic'):
        prog = program_metric(make_metric(kind, r_s_m=r_s_m), r0_m, v0_mps, r_max_m=1.2)
        r = np.geomspace(max(prog.r_min_m * 1.01, 2 * r_s_m), prog.r_max_m * 0.999, 400)
        out[kind] = {'program': prog, 'r': r, 'v': prog.v_mps(r), 'k': prog.k_mps2(r)}
    ana = schwarzschild_paper_analytic(r_s_m, r0_m, v0_mps)
    r = out['schwarzschild_paper']['r']
    out['analytic_max_rel_diff_v'] = float(np.max(np.abs(np.sqrt(ana.V(r))
                                                         / out['schwarzschild_paper']['v'] - 1)))
    # inset orbit: A ≈ 0.3 m on the paper form (start at 0.3 m, heading 90°)
    out['inset'] = simulate_vehicle(out['schwarzschild_paper']['program'], 0.3, math.pi / 2,
                                    n_orbits=4, rtol=1e-10, n_samples=3000)
    return out


def plot_speed_and_turning(path: Path, data: dict, r_s_m: float = R_S) -> None:
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for kind, style in (('schwarzschild_paper', '-'), ('schwarzschild_isotropic', '--')):
        d = data[kind]
        ax[0].plot(d['r'], d['v'], 'b' + style, label=f'v(r), {kind}')
        ax[0].plot(d['r'], d['k'], 'r' + style, label=f'k(r), {kind}')
    ax[0].set_xscale('log')
    ax[0].set_yscale('log')
    ax[0].axvline(r_s_m, color='k', lw=0.5)
    ax[0].set_xlabel('r [m]')
    ax[0].set_ylabel('v [m/s], k [m/s²]')
    ax[0].legend(fontsize=7)
    ax[0].set_title(f'Fig. 6a: programming Schwarzschild, r_s = {r_s_m * 1e3:.1f} mm')
    ins = data['inset']
    ax[1].plot(ins.x_m, ins.y_m, 'k-', lw=0.8)
    ax[1].set_aspect('equal')
    ax[1].set_title('orbit from r = 0.3 m, θ = 90° (paper form)')
    ax[1].set_xlabel('x [m]')
    ax[1].set_ylabel('y [m]')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def paper_one_table_orbits(r_s_m: float = R_S, r0_m: float = R0, v0_mps: float = V0,
                           start_m: float = 0.3, headings_deg=(40, 50, 60, 70, 80, 90),
                           n_periods: int = 5) -> dict:
    """The paper's Fig. 6b orbits: one table (one E from v(r0) = v0), start 0.3 m, θ varied.

    P1's batch `orbits.precession_sweep`; all share E, hence A ≈ 0.32 m (paper form).
    """
    from gr_membrane_model.core.metrics import make_metric
    from gr_membrane_model.core.orbits import precession_sweep
    from gr_membrane_model.core.programming import energy_for
    out = {}
    th = np.radians(np.asarray(headings_deg, float))
    for kind in ('schwarzschild_paper', 'schwarzschild_isotropic'):
        m = make_metric(kind, r_s_m=r_s_m)
        res = precession_sweep(m, energy_for(m, r0_m, v0_mps), np.full(th.size, start_m), th,
                               n_periods=n_periods)
        out[kind] = {k: np.asarray(res[k]) for k in ('precession_rad_per_orbit',
                                                     'latus_rectum_m', 'semi_major_axis_m',
                                                     'eccentricity')}
    return out


# ---------------------------------------------------------------------------- Fig. 7
def horizon_orbits(r_s_m: float = R_S, r0_m: float = R0, v0_mps: float = V0,
                   starts_m=(0.012, 0.009, 0.0065, 0.0045), inside_m: float = 0.0025,
                   t_end_s: float = 3.0) -> dict:
    """Orbits near and inside the horizon with the paper's analytic program (Methods E)."""
    from gr_membrane_model.core.dynamics import simulate_vehicle
    from gr_membrane_model.core.programming import schwarzschild_paper_analytic
    ana = schwarzschild_paper_analytic(r_s_m, r0_m, v0_mps)

    def v(r):
        return np.sqrt(np.maximum(ana.V(r), 1e-30))
    outside = SpeedTurning(v, ana.k_mps2, r_s_m * 1.0005, 1.0)
    inside = SpeedTurning(v, ana.k_mps2, 1e-5, r_s_m * 0.9995)
    runs = []
    for r0 in starts_m:
        res = simulate_vehicle(outside, r0, math.pi / 2, t_end_s=t_end_s, rtol=1e-9,
                               n_samples=3000)
        runs.append({'r0_m': r0, 'result': res, 'captured': bool(res.captured),
                     'r_min_m': float(np.min(res.r_m))})
    res_in = simulate_vehicle(inside, inside_m, math.pi / 2, t_end_s=t_end_s * 0.2, rtol=1e-9,
                              n_samples=3000)
    return {'outside': runs, 'inside': {'r0_m': inside_m, 'result': res_in,
                                        'k_at_start_mps2': float(ana.k_mps2(inside_m)),
                                        'r_max_m': float(np.max(res_in.r_m))},
            'r_s_m': r_s_m}


def plot_horizon(path: Path, data: dict) -> None:
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 5))
    circ = np.linspace(0, 2 * np.pi, 300)
    rs = data['r_s_m']
    for a in ax:
        a.plot(rs * np.cos(circ), rs * np.sin(circ), 'k--', lw=1, label='horizon r = r_s')
        a.set_aspect('equal')
        a.set_xlabel('x [m]')
        a.set_ylabel('y [m]')
    for run in data['outside']:
        res = run['result']
        ax[0].plot(res.x_m, res.y_m, lw=0.8, label=f"r₀ = {run['r0_m'] * 1e3:.1f} mm"
                   + (' (captured)' if run['captured'] else ''))
    ax[0].set_xlim(-0.02, 0.02)
    ax[0].set_ylim(-0.02, 0.02)
    ax[0].legend(fontsize=7)
    ax[0].set_title('Fig. 7: approaching the horizon')
    res = data['inside']['result']
    ax[1].plot(res.x_m, res.y_m, 'm-', lw=0.8,
               label=f"inside, r₀ = {data['inside']['r0_m'] * 1e3:.1f} mm (k < 0: repelled)")
    ax[1].set_xlim(-1.2 * rs, 1.2 * rs)
    ax[1].set_ylim(-1.2 * rs, 1.2 * rs)
    ax[1].legend(fontsize=7)
    ax[1].set_title('inside the horizon')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------- emergent metric
def emergent_metric(profile, speeds_mps=(0.2, 0.3, 0.5), energy: float = 1.0) -> dict:
    from gr_membrane_model.core.metrics import make_metric
    r = np.linspace(0.0, profile.radius_m, 300)
    out = {'r': r, 'curves': []}
    for v in speeds_mps:
        m = make_metric('membrane_emergent', v_mps=v, energy=energy, membrane=profile)
        out['curves'].append({'v_mps': v, 'alpha2': np.asarray(m.alpha2(r)),
                              'phi2': np.asarray(m.phi2(r))})
    return out


def plot_emergent_metric(path: Path, data: dict, profile) -> None:
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for c in data['curves']:
        ax[0].plot(data['r'], c['alpha2'], label=f"v = {c['v_mps']} m/s")
        ax[1].plot(data['r'], c['phi2'], label=f"v = {c['v_mps']} m/s")
    ax[0].set_ylabel('α²(r) = −g_tt')
    ax[1].set_ylabel('Φ²(r)')
    for a in ax:
        a.set_xlabel('r [m]')
        a.legend(fontsize=8)
    fig.suptitle(f'Emergent metric of {profile.name} at constant speed (Eqs. alpha1, Phi1, E = 1)')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------- command
def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser('figures', help="regenerate the paper's figures (2c, 6a-c, 7) "
                              'and the emergent metric', description=__doc__.splitlines()[0])
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--membrane', default='lab_spandex',
                   help='membrane file or bare name in config/membranes/ (Fig. 2c, metric)')
    p.add_argument('--quick', action='store_true', help='smaller sweeps (smoke run)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=figures_command)
    return p


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def figures_command(args) -> int:
    from gr_membrane_model.cli import orbit_sweep
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_common.core.paths import resolve_config
    profile = load_membrane(resolve_config('membranes', args.membrane))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summary = {}

    ap = active_vs_passive(profile, t_end_s=8.0 if args.quick else 15.0)
    plot_active_vs_passive(out / 'fig2c_active_vs_passive.png', ap, profile)
    summary['fig2c_active_vs_passive'] = ap['summary']

    st = speed_and_turning()
    plot_speed_and_turning(out / 'fig6a_speed_and_turning.png', st)
    summary['fig6a_speed_and_turning'] = {
        kind: {'energy': st[kind]['program'].energy, 'r_min_m': st[kind]['program'].r_min_m,
               'r_max_m': st[kind]['program'].r_max_m, 'k_at_r0_mps2': float(
                   st[kind]['program'].k_mps2(R0))}
        for kind in ('schwarzschild_paper', 'schwarzschild_isotropic')}
    summary['fig6a_speed_and_turning']['analytic_vs_closed_form_max_rel_diff_v'] = \
        st['analytic_max_rel_diff_v']

    n_a, n_k, periods = (3, 4, 5) if args.quick else (9, 9, 20)
    results = {kind: orbit_sweep.sweep(kind, R_S, np.linspace(0.3, 0.9, n_a), (0.1, 0.3, 0.5),
                                       np.geomspace(0.2, 1.0, n_k), 0.3, periods,
                                       progress=not args.no_progress)
               for kind in orbit_sweep.KINDS}
    one = paper_one_table_orbits()
    orbit_sweep.plot_precession(out / 'fig6b_precession.png', results,
                                {k: (1 / v['latus_rectum_m'], v['precession_rad_per_orbit'])
                                 for k, v in one.items()})
    orbit_sweep.plot_kepler(out / 'fig6c_kepler.png', results)
    summary['fig6b_precession'] = {k: {'weak_field_slope_over_pi_r_s':
                                       r['weak_field_slope_over_pi_r_s'],
                                       'straight_line_slope_over_pi_r_s':
                                       r['precession_slope_over_pi_r_s'],
                                       'one_table_ratio_over_pi_r_s_per_latus': (
                                           one[k]['precession_rad_per_orbit']
                                           * one[k]['latus_rectum_m'] / (math.pi * R_S)),
                                       'one_table_semi_major_axis_m':
                                           one[k]['semi_major_axis_m'],
                                       'one_table_eccentricity': one[k]['eccentricity']}
                                   for k, r in results.items()}
    summary['fig6c_kepler'] = {k: {'kepler_exponent': r['kepler_exponent']}
                               for k, r in results.items()}

    hz = horizon_orbits()
    plot_horizon(out / 'fig7_horizon.png', hz)
    summary['fig7_horizon'] = {
        'outside': [{'r0_m': r['r0_m'], 'captured': r['captured'], 'r_min_m': r['r_min_m']}
                    for r in hz['outside']],
        'inside': {k: v for k, v in hz['inside'].items() if k != 'result'}}

    em = emergent_metric(profile)
    plot_emergent_metric(out / 'emergent_metric.png', em, profile)
    summary['emergent_metric'] = {'membrane': profile.name, 'curves': [
        {'v_mps': c['v_mps'], 'alpha2_centre': float(c['alpha2'][0]),
         'alpha2_rim': float(c['alpha2'][-1]), 'phi2_centre': float(c['phi2'][0]),
         'phi2_rim': float(c['phi2'][-1])} for c in em['curves']]}

    summary['wall_time_s'] = time.perf_counter() - t0
    (out / 'figures.json').write_text(json.dumps(_jsonable(summary), indent=1))
    for name in sorted(p.name for p in out.glob('*.png')):
        print(out / name)
    print(f'wrote {out / "figures.json"}')
    return 0
