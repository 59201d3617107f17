"""What gr-demo and its vehicle rehearsal report: the orbit figures, the start before a
periapsis, the plot over the predicted geodesic and the printed summary."""
from __future__ import annotations

import math
from pathlib import Path


ORBIT_KEYS = ('precession_rad_per_orbit', 'radial_period_s', 'semi_major_axis_m', 'eccentricity')


def figures(stats) -> dict:
    return {k: float(getattr(stats, k)) for k in ORBIT_KEYS}


def pre_periapsis_start(tables, r0_m: float, heading_deg: float, fraction: float):
    """(r, θ in degrees) of the orbit through (r0_m, heading_deg) `fraction` of a radial
    period before its next periapsis (orbits are axisymmetric: any point can be the start)."""
    import numpy as np

    from gr_membrane_model.core.dynamics import simulate_vehicle
    from gr_membrane_model.core.orbits import analyze_orbit
    res = simulate_vehicle(tables, r0_m, math.radians(heading_deg), t_end_s=400.0,
                           dense_output=True)
    st = analyze_orbit(res.t, res.x_m, res.y_m)
    later = [t for t in st.periapsis_times_s if t > (1.0 + fraction) * st.radial_period_s * 0.5]
    t_star = later[0] - fraction * st.radial_period_s
    x, y, psi = res.sol(t_star)
    return float(np.hypot(x, y)), math.degrees((psi - math.atan2(y, x) + math.pi)
                                               % (2 * math.pi) - math.pi)


def plot_orbit(path: Path, x, y, px, py, name: str, summary: dict) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    ax.plot(px, py, color='0.55', lw=2.5, label='predicted geodesic (gr_membrane_model)')
    ax.plot(x, y, color='tab:red', lw=1.0, label='closed-loop sim (ground truth)')
    ax.plot([0], [0], 'k+', ms=10)
    ax.plot([x[0]], [y[0]], 'o', color='tab:red', ms=5)
    m, p = summary['measured'], summary['predicted']
    ax.set_title(f'{name}: precession {m["precession_rad_per_orbit"]:.4f} vs '
                 f'{p["precession_rad_per_orbit"]:.4f} rad/orbit\n'
                 f'radial period {m["radial_period_s"]:.2f} vs {p["radial_period_s"]:.2f} s',
                 fontsize=10)
    ax.set_xlabel('x [m] (membrane frame)')
    ax.set_ylabel('y [m]')
    ax.set_aspect('equal')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def print_summary(summary: dict, run: dict) -> None:
    m, p = summary['measured'], summary['predicted']
    print(f'gr-demo: {summary["spacetime"]}, r0 = {summary["initial"]["r0_m"]} m, heading '
          f'{summary["initial"]["heading_deg"]}°: {run["orbits"]} orbits, '
          f'{run["sim_time_s"]:.1f} sim s in {run["wall_time_s"]:.1f} wall s '
          f'(x{run["real_time_factor"]:.2f})')
    print(f'  {"":28s} {"measured":>12s} {"predicted":>12s} {"diff":>8s}')
    for k in ORBIT_KEYS:
        d = (m[k] - p[k]) / p[k] * 100 if p[k] else float('nan')
        print(f'  {k:28s} {m[k]:12.5f} {p[k]:12.5f} {d:7.2f}%')
    if 'bag' in run:
        print(f'  bag: {run["bag"]}\n  gr-analyze report: {run["analysis"]["html"]}')
