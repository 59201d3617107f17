"""Orbit integration speed and accuracy, each beside a baseline measured in the same run.

1. One orbit of 20 radial periods at rtol 1e-10 (paper Schwarzschild program, A ≈ 0.32 m):
   `core.dynamics.simulate_vehicle` vs a plain hand-written scipy DOP853 script of Methods E
   (polar state, analytic V and k, periapsis event). Both errors against the exact quadrature.
2. Sweep: 200 orbits × 20 radial periods, precession error ≤ 1e-8 rad against the quadrature
   reference (`core.orbits.precession_quadrature`): `core.orbits.precession_sweep` (stacked
   Binet-form orbit equation in φ) vs (a) looping the scalar DOP853 script over the orbits and
   (b) a stacked-state DOP853 baseline (all orbits' Methods E states in one time-domain solve,
   periapses from the dense output). Each method runs at the loosest rtol of 1e-10 … 1e-13
   that meets 1e-8/4 on the 8 most eccentric orbits; the achieved error on all 200 is reported.
   With --quick the scalar loop runs 20 orbits and is scaled to 200 (stated in the figure).
3. EinsteinPy 0.5.0 (fixed-step symplectic, dual numbers) on the same orbit in Schwarzschild
   coordinates: seconds per step measured over a few hundred steps, extrapolated to 20 radial
   periods at its step δλ = 1 M (its default-like setting; larger steps diverge here).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402

from gr_membrane_model.core.dynamics import simulate_vehicle  # noqa: E402
from gr_membrane_model.core.metrics import make_metric  # noqa: E402
from gr_membrane_model.core.orbits import analyze_result, LD  # noqa: E402
from gr_membrane_model.core.orbits import precession_from_turning_points  # noqa: E402
from gr_membrane_model.core.orbits import precession_quadrature, precession_sweep  # noqa: E402
from gr_membrane_model.core.programming import program_metric  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

RS = 0.0031
N_PERIODS = 20
GOAL_ERR = 1e-8
RTOLS = (1e-10, 1e-11, 1e-12, 1e-13)


# ----------------------------------------------------------------- the plain script baseline

def plain_rhs_factory(C: float):
    """Methods E in polar form with the paper's analytic V, k (Methods C), nothing else."""
    def rhs(t, y):
        r, _phi, rd, phid = y
        x = 1.0 - RS / r
        V = RS * (r - RS) ** 2 / r**3 + C * x**3
        dV = RS * (2 * (r - RS) / r**3 - 3 * (r - RS) ** 2 / r**4) + 3 * C * x * x * RS / r**2
        k = RS * (r - RS) * (r + C * r + RS - C * RS) / (2 * r**4)
        g = dV / (2 * V) + k / V                     # v'/v + k/v²
        return [rd, phid, r * phid * phid + g * rd * rd - k,
                (g * r * rd * phid - 2 * rd * phid) / r]
    return rhs


def plain_orbit(C: float, r0: float, th: float, v0: float, rtol: float) -> float:
    rhs = plain_rhs_factory(C)

    def peri(t, y):
        return y[2]
    peri.direction = 1.0
    peri.terminal = N_PERIODS + 1
    sol = solve_ivp(rhs, (0.0, 1e4), [r0, 0.0, v0 * math.cos(th), v0 * math.sin(th) / r0],
                    method='DOP853', rtol=rtol, atol=rtol * 1e-2, events=peri)
    ph = sol.y_events[0][:, 1]
    return float(np.mean(np.abs(np.diff(ph)) - 2 * math.pi))


def stacked_baseline(C: float, r0: np.ndarray, th: np.ndarray, v0: np.ndarray, T_r: float,
                     rtol: float) -> np.ndarray:
    """All orbits' polar Methods E states in one DOP853 solve; periapses from dense output."""
    n = r0.size

    def rhs(t, y):
        r, rd, phid = y[:n], y[2 * n:3 * n], y[3 * n:]
        x = 1.0 - RS / r
        V = RS * (r - RS) ** 2 / r**3 + C * x**3
        dV = RS * (2 * (r - RS) / r**3 - 3 * (r - RS) ** 2 / r**4) + 3 * C * x * x * RS / r**2
        k = RS * (r - RS) * (r + C * r + RS - C * RS) / (2 * r**4)
        g = dV / (2 * V) + k / V
        return np.concatenate((rd, phid, r * phid**2 + g * rd**2 - k,
                               (g * r * rd * phid - 2 * rd * phid) / r))
    y0 = np.concatenate((r0, np.zeros(n), v0 * np.cos(th), v0 * np.sin(th) / r0))
    t_end = T_r * (N_PERIODS + 2.2)
    sol = solve_ivp(rhs, (0.0, t_end), y0, method='DOP853', rtol=rtol, atol=rtol * 1e-2,
                    dense_output=True)
    grid = np.linspace(0.0, t_end, 64 * (N_PERIODS + 3))
    Y = sol.sol(grid)
    oi, ts = [], []
    for i in range(n):
        rd = Y[2 * n + i]
        j = np.flatnonzero((rd[:-1] < 0) & (rd[1:] >= 0))[:N_PERIODS + 1]
        oi.append(np.full(j.size, i))
        ts.append(grid[j] - rd[j] * (grid[j + 1] - grid[j]) / (rd[j + 1] - rd[j]))
    oi, t = np.concatenate(oi), np.concatenate(ts)
    m = np.arange(oi.size)
    for _ in range(4):                                  # Newton on ṙ(t) = 0, all at once
        S = sol.sol(t)
        r, rd, phid = S[oi, m], S[2 * n + oi, m], S[3 * n + oi, m]
        x = 1.0 - RS / r
        V = RS * (r - RS) ** 2 / r**3 + C * x**3
        dV = RS * (2 * (r - RS) / r**3 - 3 * (r - RS) ** 2 / r**4) + 3 * C * x * x * RS / r**2
        k = RS * (r - RS) * (r + C * r + RS - C * RS) / (2 * r**4)
        g = dV / (2 * V) + k / V
        t = t - rd / (r * phid**2 + g * rd**2 - k)
    ph = sol.sol(t)[n + oi, m]
    prec = np.full(n, np.nan)
    for i in range(n):
        p = ph[oi == i]
        if p.size == N_PERIODS + 1:
            prec[i] = np.mean(np.abs(np.diff(p)) - 2 * math.pi)
    return prec


# ----------------------------------------------------------------- the runs

def one_orbit(prog, C):
    th = math.radians(80.0)
    r0 = 0.3
    ref = precession_quadrature(prog.metric, prog.energy, prog.angular_momentum(r0, th), r0)
    v0 = prog.v_mps(r0)
    t_ours, _ = benchlib.best_of(lambda: simulate_vehicle(prog, r0, th, n_orbits=N_PERIODS,
                                                          rtol=1e-10), 3)
    t_plain, _ = benchlib.best_of(lambda: plain_orbit(C, r0, th, v0, 1e-10), 3)
    ours = analyze_result(simulate_vehicle(prog, r0, th, n_orbits=N_PERIODS, rtol=1e-10))
    err_ours = abs(ours.precession_rad_per_orbit - ref['precession_rad'])
    err_plain = abs(plain_orbit(C, r0, th, v0, 1e-10) - ref['precession_rad'])
    return t_ours, t_plain, err_ours, err_plain, ref


def orbit_set(prog, n: int):
    rng = np.random.default_rng(0)
    r0 = rng.uniform(0.22, 0.42, n)
    th = np.radians(rng.uniform(55.0, 125.0, n)) * np.where(rng.random(n) < 0.5, 1.0, -1.0)
    return r0, th


def pick_rtol(run, refs, hard) -> float:
    """Loosest rtol meeting GOAL_ERR/4 on the hardest orbits (margin for the other 192)."""
    for rt in RTOLS:
        err = np.nanmax(np.abs(run(hard, rt) - refs[hard]))
        if err <= GOAL_ERR / 4:
            return rt
    return RTOLS[-1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='scalar loop on 20 orbits, scaled')
    ap.add_argument('--einsteinpy-steps', type=int, default=None)
    args = ap.parse_args(argv)
    prog = program_metric(make_metric('schwarzschild_paper', r_s_m=RS), 0.05, 0.225)
    C = 1.0 - 1.0 / prog.energy**2
    figures = []

    # 1. one orbit
    t_ours, t_plain, e_ours, e_plain, ref1 = one_orbit(prog, C)
    figures.append(benchlib.figure(
        'one orbit, 20 radial periods, rtol 1e-10: wall time', t_ours, 's',
        baseline='plain scipy DOP853 script (polar Methods E, analytic V, k)',
        baseline_value=t_plain, ratio=t_plain / t_ours, ratio_meaning='speed-up (baseline/ours)',
        goal='reported', precession_error_rad=e_ours, baseline_precession_error_rad=e_plain))

    # 2. sweep
    n = 200
    r0, th = orbit_set(prog, n)
    v0 = np.sqrt(prog.V(r0))
    t0 = time.perf_counter()
    refs = np.array([precession_quadrature(prog.metric, prog.energy,
                                           prog.angular_momentum(r, t), r)['precession_rad']
                     for r, t in zip(r0, th)])
    t_ref = time.perf_counter() - t0
    T_r = precession_quadrature(prog.metric, prog.energy, prog.angular_momentum(r0[0], th[0]),
                                r0[0])['radial_period_s']
    sw0 = precession_sweep(prog.metric, prog.energy, r0, th, n_periods=2, rtol=1e-10)
    hard = np.argsort(sw0['eccentricity'])[-8:]

    def run_ours(idx, rt):
        return precession_sweep(prog.metric, prog.energy, r0[idx], th[idx], N_PERIODS,
                                rtol=rt)['precession_rad_per_orbit']

    def run_loop(idx, rt):
        return np.array([plain_orbit(C, r0[i], th[i], v0[i], rt) for i in np.atleast_1d(idx)])

    def run_stacked(idx, rt):
        return stacked_baseline(C, r0[idx], th[idx], v0[idx], T_r, rt)

    rt_ours = pick_rtol(run_ours, refs, hard)
    rt_loop = pick_rtol(run_loop, refs, hard)
    rt_stack = pick_rtol(run_stacked, refs, hard)
    allidx = np.arange(n)
    t0 = time.perf_counter()
    p_ours = run_ours(allidx, rt_ours)
    t_sweep = time.perf_counter() - t0
    t0 = time.perf_counter()
    p_stack = run_stacked(allidx, rt_stack)
    t_stack = time.perf_counter() - t0
    n_loop = 20 if args.quick else n
    t0 = time.perf_counter()
    p_loop = run_loop(allidx[:n_loop], rt_loop)
    t_loop = (time.perf_counter() - t0) * n / n_loop
    err_ours = float(np.nanmax(np.abs(p_ours - refs)))
    err_stack = float(np.nanmax(np.abs(p_stack - refs)))
    err_loop = float(np.nanmax(np.abs(p_loop - refs[:n_loop])))
    figures.append(benchlib.figure(
        '200 orbits x 20 periods sweep: wall time', t_sweep, 's',
        baseline=f'looping scalar DOP853 script ({n_loop} orbits timed'
                 f'{", scaled to 200" if n_loop < n else ""}; rtol {rt_loop:g})',
        baseline_value=t_loop, ratio=t_loop / t_sweep, ratio_meaning='speed-up (baseline/ours)',
        goal='>= 20x', met=bool(t_loop / t_sweep >= 20 and err_ours <= GOAL_ERR),
        precession_error_max_rad=err_ours, baseline_precession_error_max_rad=err_loop,
        rtol=rt_ours))
    figures.append(benchlib.figure(
        '200 orbits x 20 periods sweep vs stacked-state DOP853', t_sweep, 's',
        baseline=f'stacked-state DOP853, time domain (rtol {rt_stack:g})',
        baseline_value=t_stack, ratio=t_stack / t_sweep, ratio_meaning='speed-up (baseline/ours)',
        goal='>= 1x (no slower)', met=bool(t_stack >= t_sweep and err_ours <= GOAL_ERR),
        precession_error_max_rad=err_ours, baseline_precession_error_max_rad=err_stack))
    figures.append(benchlib.figure(
        'sweep precession error (max over 200 orbits)', err_ours, 'rad',
        goal='<= 1e-8', met=bool(err_ours <= GOAL_ERR),
        reference='exact quadrature (long double), computed in %.2f s' % t_ref))

    # 3. EinsteinPy reference point
    steps = args.einsteinpy_steps or (150 if args.quick else 600)
    try:
        from einsteinpy.geodesic import Timelike
        M = RS / 2
        A, e = 0.3, 0.3
        q = precession_from_turning_points(A * (1 - e) / M, A * (1 + e) / M,
                                           lambda r: 1 - LD(2) / r, lambda r: 1 / (1 - LD(2) / r),
                                           lambda r: r * r)
        t0 = time.perf_counter()
        g = Timelike(metric='Schwarzschild', metric_params=(),
                     position=[A * (1 - e) / M, math.pi / 2, 0.0], momentum=[0.0, 0.0, q['L']],
                     steps=steps, delta=1.0, return_cartesian=True, suppress_warnings=True)
        _ = g.trajectory
        per_step = (time.perf_counter() - t0) / steps
        # λ per radial period ≈ ∫ dλ = T_r α²/E on average; use T_r/E as the step count
        steps_20 = N_PERIODS * q['radial_period_s'] / q['E']
        t_einstein = per_step * steps_20
        ours_sch = t_ours
        figures.append(benchlib.figure(
            'EinsteinPy 0.5.0, one orbit of 20 radial periods (extrapolated)', t_einstein, 's',
            baseline='ours: one orbit, 20 periods, rtol 1e-10', baseline_value=ours_sch,
            ratio=t_einstein / ours_sch, ratio_meaning='EinsteinPy time / ours',
            goal='reference point', seconds_per_step=per_step, steps_measured=steps,
            steps_for_20_periods=steps_20))
    except Exception as exc:  # noqa: BLE001 - benchmark-only dependency may be missing
        figures.append(benchlib.figure('EinsteinPy 0.5.0 reference', None, 's',
                                       goal='reference point', error=str(exc)))
    benchlib.write_result('orbits', figures, quick=args.quick, rtol_ours=rt_ours,
                          rtol_loop=rt_loop, rtol_stacked=rt_stack,
                          reference_precession_rad=ref1['precession_rad'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
