"""gr-orbit sweep: precession vs 1/ℓ and radial period T vs A over many orbits.

  gr-orbit sweep --out DIR [--metric schwarzschild_paper|schwarzschild_isotropic|both]
                 [--r-s 0.0031] [--a-min 0.5 --a-max 0.9 --n-a 9] [--e 0.1,0.3,0.5]
                 [--kepler-a-min 0.2 --kepler-a-max 1.0 --kepler-e 0.3] [--periods 20]
                 [--r-edge 1.2] [--rtol 1e-12] [--quick] [--no-progress] [--no-plot]

Every orbit is a bound timelike geodesic of the programmed metric with chosen turning points
r_p = A(1 − e), r_a = A(1 + e): E² and L² solve E²/α²(r) − L²/(Φ² r²) = 1 at both (exact, so
A and e are set, not fitted). The vehicle law with the programmed v(r), k(r) traces exactly these
geodesics (tested in P1's dynamics tests), and each orbit here is programmed with its own E, as
the paper does by changing (r₀, v₀). Orbits are integrated in the Binet form
u'' = G'(u)/2 (u = 1/r, P1's `orbits._binet_accel`) plus dt/dφ = E Φ² r²/(α² L), stacked in one
DOP853 solve per chunk (tqdm progress bar per chunk), for `--periods` radial periods.

Writes DIR/sweep.json:
  {"metrics": {KIND: {"orbits": [{A_m, e, latus_rectum_m, precession_rad_per_orbit,
   radial_period_s, energy, L}], "precession_slope_over_r_s": c (Δφ ≈ c r_s/ℓ; 4π paper form,
   3π isotropic), "precession_slope_over_pi_r_s": c/π, "kepler_exponent": slope of log T vs
   log A (3/2), "kepler_intercept": ..., "kepler_orbits": [...]}}, "figures": [...]}
and DIR/precession_vs_inv_latus.png, DIR/period_vs_semi_major_axis.png.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import time

from gr_membrane_model.core.metrics import make_metric
from gr_membrane_model.core.orbits import _binet_accel, kepler_fit
import numpy as np
from scipy.integrate import solve_ivp

KINDS = ('schwarzschild_paper', 'schwarzschild_isotropic')
TWO_PI = 2.0 * math.pi


def energy_and_momentum(metric, r_p_m, r_a_m):
    """E², L² of the geodesic with turning points r_p, r_a (E²/α² − L²/(Φ² r²) = 1 at both)."""
    r_p, r_a = np.asarray(r_p_m, float), np.asarray(r_a_m, float)
    a_p, a_a = np.asarray(metric.alpha2(r_p)), np.asarray(metric.alpha2(r_a))
    g_p = np.asarray(metric.phi2(r_p)) * r_p ** 2
    g_a = np.asarray(metric.phi2(r_a)) * r_a ** 2
    det = -1.0 / (a_p * g_a) + 1.0 / (a_a * g_p)
    e2 = (-1.0 / g_a + 1.0 / g_p) / det
    l2 = (1.0 / a_p - 1.0 / a_a) / det
    if np.any(~(e2 > 0)) or np.any(~(l2 > 0)):
        raise ValueError('no bound geodesic with these turning points (E² or L² <= 0)')
    # the radial motion must be allowed in between: E²/α² − 1 − L²/(Φ² r²) > 0 on (r_p, r_a)
    q = np.linspace(0.02, 0.98, 25)[:, None]
    r = r_p + (r_a - r_p) * q
    inside = e2 / np.asarray(metric.alpha2(r)) - 1.0 - l2 / (np.asarray(metric.phi2(r)) * r * r)
    if np.any(~(inside > 0)):
        raise ValueError('no bound geodesic with these turning points (the radial motion is '
                         'forbidden between them)')
    return e2, l2


def orbit_batch(metric, semi_major_axis_m, eccentricity, n_periods: int = 20,
                rtol: float = 1e-12) -> dict:
    """Precession and radial period of many orbits (A, e) in one stacked solve.

    State (u₁..u_N, u'₁..u'_N, t₁..t_N) against φ; start at apoapsis (u' = 0). Periapses are the
    u' sign changes (+ → −) refined by Newton on the dense output; precession = Δφ − 2π,
    radial period = Δt between consecutive periapses (means over n_periods).
    """
    A = np.atleast_1d(np.asarray(semi_major_axis_m, float))
    e = np.atleast_1d(np.asarray(eccentricity, float))
    A, e = np.broadcast_arrays(A, e)
    A, e = A.copy(), e.copy()
    if np.any(~(e > 0)) or np.any(~(e < 1)):
        raise ValueError(f'eccentricity must lie in (0, 1), got {e}')
    r_p, r_a = A * (1 - e), A * (1 + e)
    E2, L2 = energy_and_momentum(metric, r_p, r_a)
    L, E = np.sqrt(L2), np.sqrt(E2)
    n = A.size

    def fun(phi, s):
        u, w = s[:n], s[n:2 * n]
        r = 1.0 / u
        dt = E * np.asarray(metric.phi2(r)) * r * r / (np.asarray(metric.alpha2(r)) * L)
        return np.concatenate((w, _binet_accel(metric, E2, L2, u), dt))

    y0 = np.concatenate((1.0 / r_a, np.zeros(n), np.zeros(n)))
    span = TWO_PI * (n_periods + 1.5) * 1.2
    atol = np.concatenate((rtol * 1e-3 / r_p, rtol * 1e-3 / r_p, np.full(n, 1e-9)))
    sol = solve_ivp(fun, (0.0, span), y0, method='DOP853', rtol=rtol, atol=atol,
                    dense_output=True)
    if not sol.success:
        raise RuntimeError(f'orbit batch failed: {sol.message}')
    prec = np.full(n, np.nan)
    period = np.full(n, np.nan)
    az_period = np.full(n, np.nan)
    prec_each = []
    for i in range(n):
        w = sol.y[n + i]
        j = np.flatnonzero((w[:-1] > 0) & (w[1:] <= 0))[:n_periods + 1]
        ph = sol.t[j] - w[j] * (sol.t[j + 1] - sol.t[j]) / (w[j + 1] - w[j])
        for _ in range(4):                               # Newton on u'(φ) = 0
            s = sol.sol(ph)
            ph = ph - s[n + i] / _binet_accel(metric, E2[i], L2[i], s[i])
        if ph.size >= n_periods + 1:
            d = np.diff(ph) - TWO_PI
            prec[i] = float(np.mean(d))
            prec_each.append(d)
            t_peri = sol.sol(ph)[2 * n + i]
            period[i] = float(np.mean(np.diff(t_peri)))
            # orbital (azimuthal) period: coordinate time per 2π of φ
            az_period[i] = float((t_peri[-1] - t_peri[0]) / (ph[-1] - ph[0]) * TWO_PI)
        else:
            prec_each.append(np.array([]))
    ell = A * (1 - e ** 2)
    return {'semi_major_axis_m': A, 'eccentricity': e, 'latus_rectum_m': ell,
            'precession_rad_per_orbit': prec, 'precession_each_rad': prec_each,
            'radial_period_s': period, 'azimuthal_period_s': az_period, 'energy': E, 'L': L,
            'nfev': sol.nfev}


def _chunks(n, size):
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def run_batches(metric, A, e, n_periods, rtol, chunk: int = 16, progress: bool = True,
                desc: str = '') -> dict:
    """orbit_batch over chunks of orbits with a tqdm progress bar; concatenated results."""
    from tqdm import tqdm
    parts = []
    slices = _chunks(len(A), chunk)
    for sl in tqdm(slices, desc=desc, unit='batch', disable=not progress, leave=False):
        parts.append(orbit_batch(metric, A[sl], e[sl], n_periods=n_periods, rtol=rtol))
    out = {}
    for key in parts[0]:
        if key == 'precession_each_rad':
            out[key] = [x for p in parts for x in p[key]]
        elif key == 'nfev':
            out[key] = int(sum(p[key] for p in parts))
        else:
            out[key] = np.concatenate([p[key] for p in parts])
    return out


def precession_slope_over_rs(inv_latus_per_m, precession_rad, r_s_m) -> float:
    """c in Δφ = c r_s/ℓ: least squares through the origin."""
    x = np.asarray(inv_latus_per_m, float) * r_s_m
    y = np.asarray(precession_rad, float)
    ok = np.isfinite(x) & np.isfinite(y)
    return float(np.sum(x[ok] * y[ok]) / np.sum(x[ok] ** 2))


def weak_field_slope_over_rs(inv_latus_per_m, precession_rad, r_s_m) -> tuple[float, float]:
    """(c₁, c₂) of Δφ = c₁ (r_s/ℓ) + c₂ (r_s/ℓ)²: c₁ is the weak-field limit of the slope.

    The paper form's second-order term is large (c₂ ≈ 15 π), which is why a straight line
    through the origin over A = 0.5–0.9 m reads ≈ 4.09 π instead of its limit 4 π.
    """
    x = np.asarray(inv_latus_per_m, float) * r_s_m
    y = np.asarray(precession_rad, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        raise ValueError('the weak-field fit needs at least 2 orbits')
    c = np.linalg.lstsq(np.c_[x[ok], x[ok] ** 2], y[ok], rcond=None)[0]
    return float(c[0]), float(c[1])


def sweep(kind: str, r_s_m: float = 0.0031, a_values=None, e_values=(0.1, 0.3, 0.5),
          kepler_a_values=None, kepler_e: float = 0.3, n_periods: int = 20,
          rtol: float = 1e-12, r_edge_m: float = 1.2, progress: bool = True) -> dict:
    """Precession-vs-1/ℓ and Kepler sweeps of one metric kind; JSON-ready dict."""
    metric = make_metric(kind, r_s_m=r_s_m)
    a_values = np.linspace(0.5, 0.9, 9) if a_values is None else np.asarray(a_values, float)
    kepler_a_values = (np.geomspace(0.2, 1.0, 9) if kepler_a_values is None
                       else np.asarray(kepler_a_values, float))
    AA, EE = np.meshgrid(a_values, np.asarray(e_values, float), indexing='ij')
    AA, EE = AA.ravel(), EE.ravel()
    keep = AA * (1 + EE) <= r_edge_m
    AA, EE = AA[keep], EE[keep]
    if AA.size < 2:
        raise ValueError('fewer than 2 orbits fit inside --r-edge; widen the A or e range')
    prec = run_batches(metric, AA, EE, n_periods, rtol, progress=progress,
                       desc=f'{kind} precession')
    ka = kepler_a_values[kepler_a_values * (1 + kepler_e) <= r_edge_m]
    kep = run_batches(metric, ka, np.full(ka.size, kepler_e), n_periods, rtol,
                      progress=progress, desc=f'{kind} Kepler')
    slope, icept = kepler_fit(kep['semi_major_axis_m'], kep['azimuthal_period_s'])
    slope_r, _ = kepler_fit(kep['semi_major_axis_m'], kep['radial_period_s'])
    c = precession_slope_over_rs(1.0 / prec['latus_rectum_m'],
                                 prec['precession_rad_per_orbit'], r_s_m)
    c1, c2 = weak_field_slope_over_rs(1.0 / prec['latus_rectum_m'],
                                      prec['precession_rad_per_orbit'], r_s_m)

    def rows(res):
        return [{'A_m': float(res['semi_major_axis_m'][i]), 'e': float(res['eccentricity'][i]),
                 'latus_rectum_m': float(res['latus_rectum_m'][i]),
                 'precession_rad_per_orbit': float(res['precession_rad_per_orbit'][i]),
                 'radial_period_s': float(res['radial_period_s'][i]),
                 'azimuthal_period_s': float(res['azimuthal_period_s'][i]),
                 'energy': float(res['energy'][i]), 'L': float(res['L'][i])}
                for i in range(res['semi_major_axis_m'].size)]
    return {'kind': kind, 'r_s_m': r_s_m, 'n_periods': n_periods, 'rtol': rtol,
            'orbits': rows(prec), 'precession_slope_over_r_s': c,
            'precession_slope_over_pi_r_s': c / math.pi,
            'weak_field_slope_over_r_s': c1, 'weak_field_slope_over_pi_r_s': c1 / math.pi,
            'second_order_over_pi_r_s2': c2 / math.pi,
            'kepler_exponent': slope, 'kepler_intercept': icept,
            'kepler_exponent_radial_period': slope_r,
            'kepler_newtonian_intercept': float(math.log(TWO_PI / math.sqrt(r_s_m / 2))),
            'kepler_orbits': rows(kep), 'nfev': prec['nfev'] + kep['nfev']}


def plot_precession(path: Path, results: dict, one_table: dict | None = None) -> Path:
    """Precession vs 1/ℓ; `one_table` adds {kind: (1/ℓ, Δφ)} orbits sharing one E (crosses)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    x_max = 0.0
    for kind, res in results.items():
        x = np.array([1 / o['latus_rectum_m'] for o in res['orbits']])
        y = np.array([o['precession_rad_per_orbit'] for o in res['orbits']])
        c = res['weak_field_slope_over_pi_r_s']
        line = ax.plot(x, y, 'o', label=f'{kind} (weak-field slope {c:.3f} π r_s)')[0]
        x_max = max(x_max, float(np.max(x)))
        r_s = res['r_s_m']
        if one_table and kind in one_table:
            xo, yo = one_table[kind]
            ax.plot(xo, yo, 'x', color=line.get_color(),
                    label=f'{kind}, one table v(0.05 m) = 0.225 m/s')
            x_max = max(x_max, float(np.max(xo)))
    xs = np.linspace(0, x_max * 1.05, 50)
    ax.plot(xs, 3 * np.pi * r_s * xs, 'k--', label='3π r_s/ℓ (GR)')
    ax.plot(xs, 4 * np.pi * r_s * xs, 'k:', label='4π r_s/ℓ (paper form)')
    ax.set_xlabel('1/ℓ [1/m]')
    ax.set_ylabel('precession per orbit [rad]')
    ax.legend(fontsize=8)
    ax.set_title('Periapsis precession vs inverse latus rectum')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_kepler(path: Path, results: dict) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for kind, res in results.items():
        A = np.array([o['A_m'] for o in res['kepler_orbits']])
        T = np.array([o['azimuthal_period_s'] for o in res['kepler_orbits']])
        ax.loglog(A, T, 'o', label=f"{kind} (exponent {res['kepler_exponent']:.4f})")
        r_s = res['r_s_m']
    As = np.geomspace(A.min() * 0.9, A.max() * 1.1, 50)
    ax.loglog(As, TWO_PI * np.sqrt(As ** 3 / (r_s / 2)), 'k--', label='Kepler T = 2π √(A³/M)')
    ax.set_xlabel('A [m]')
    ax.set_ylabel('orbital (azimuthal) period T [s]')
    ax.legend(fontsize=8)
    ax.set_title("Kepler's third law")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(',') if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}')


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser('sweep', help='precession vs 1/ℓ and T vs A over many orbits',
                              description=__doc__.splitlines()[0])
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--metric', choices=KINDS + ('both',), default='both')
    p.add_argument('--r-s', type=float, default=0.0031, help='r_s [m] (default 3.1 mm)')
    p.add_argument('--a-min', type=float, default=0.5, help='smallest A of the precession '
                   'sweep [m]')
    p.add_argument('--a-max', type=float, default=0.9, help='largest A [m]')
    p.add_argument('--n-a', type=int, default=9, help='number of A values')
    p.add_argument('--e', type=_floats, default=[0.1, 0.3, 0.5], help='eccentricities, '
                   'comma-separated')
    p.add_argument('--kepler-a-min', type=float, default=0.2, help='smallest A of the Kepler '
                   'sweep [m]')
    p.add_argument('--kepler-a-max', type=float, default=1.0, help='largest A [m]')
    p.add_argument('--kepler-n', type=int, default=9, help='number of Kepler orbits')
    p.add_argument('--kepler-e', type=float, default=0.3, help='eccentricity of the Kepler '
                   'orbits')
    p.add_argument('--periods', type=int, default=20, help='radial periods per orbit')
    p.add_argument('--r-edge', type=float, default=1.2, help='largest apoapsis kept [m] '
                   '(the membrane edge)')
    p.add_argument('--rtol', type=float, default=1e-12, help='integrator relative tolerance')
    p.add_argument('--quick', action='store_true', help='few orbits, 5 periods (smoke run)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--no-plot', action='store_true', help='skip the PNG figures')
    p.set_defaults(func=sweep_command)
    return p


def sweep_command(args) -> int:
    for name in ('r_s', 'a_min', 'a_max', 'kepler_a_min', 'kepler_a_max', 'r_edge', 'rtol'):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'--{name.replace("_", "-")} must be > 0, got {v}')
    if args.a_max < args.a_min or args.kepler_a_max < args.kepler_a_min:
        raise ValueError('--a-max/--kepler-a-max must not be below the minimum')
    if args.periods < 2 or args.n_a < 1 or args.kepler_n < 2:
        raise ValueError('--periods and --kepler-n must be >= 2, --n-a >= 1')
    if not all(0 < e < 1 for e in args.e) or not 0 < args.kepler_e < 1:
        raise ValueError('eccentricities must lie in (0, 1)')
    n_a, kep_n, periods, e_vals = args.n_a, args.kepler_n, args.periods, args.e
    if args.quick:
        n_a, kep_n, periods, e_vals = 3, 4, 5, e_vals[:2]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kinds = KINDS if args.metric == 'both' else (args.metric,)
    t0 = time.perf_counter()
    results = {}
    for kind in kinds:
        results[kind] = sweep(kind, args.r_s, np.linspace(args.a_min, args.a_max, n_a), e_vals,
                              np.geomspace(args.kepler_a_min, args.kepler_a_max, kep_n),
                              args.kepler_e, periods, args.rtol, args.r_edge,
                              progress=not args.no_progress)
    figures = []
    if not args.no_plot:
        figures.append(plot_precession(out / 'precession_vs_inv_latus.png', results).name)
        figures.append(plot_kepler(out / 'period_vs_semi_major_axis.png', results).name)
    doc = {'metrics': results, 'figures': figures, 'wall_time_s': time.perf_counter() - t0,
           'command': 'gr-orbit sweep'}
    (out / 'sweep.json').write_text(json.dumps(doc, indent=1))
    for kind, res in results.items():
        print(f"{kind}: weak-field precession slope {res['weak_field_slope_over_pi_r_s']:.4f} "
              f"π r_s/ℓ (straight line {res['precession_slope_over_pi_r_s']:.4f}), "
              f"Kepler exponent {res['kepler_exponent']:.4f}")
    print(f'wrote {out / "sweep.json"}')
    return 0
