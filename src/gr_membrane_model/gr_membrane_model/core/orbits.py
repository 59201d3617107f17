"""Orbit analysis: periapses, precession, A, e, ℓ, periods, Kepler fit, residuals, references.

`analyze_orbit(t_s, x_m, y_m)` works on simulated and on measured (noisy) trajectories alike:
r(t) is smoothed (Savitzky–Golay, only when the data are noisy) before extrema are searched, and
each extremum is refined by a local polynomial fit, so periapsis times and angles fall between
samples. Definitions (paper, section "Programming an arbitrary spacetime"):
A = (r_max + r_min)/2, e = (r_max − r_min)/(r_max + r_min), ℓ = A (1 − e²); precession per orbit
Δφ_prec = |φ(periapsis n+1) − φ(periapsis n)| − 2π (positive: in the direction of motion).

References independent of any integrator:
* `precession_quadrature(metric, E, L)` — exact precession and radial period of a bound
  geodesic of a static metric, a 1-D quadrature between the turning points of
  R(r) = (E²/α² − 1 − L²/g_φφ)/g_rr (Eqs. E, L and the normalisation).
* `schwarzschild_precession(r_s_m, A_m, e)` — the same in Schwarzschild coordinates.
* `precession_sweep(metric, E, ...)` — batch mode: the orbit equation d²r/dφ² = W'(r)/2,
  W = (dr/dφ)², for many orbits stacked in one DOP853 solve (all orbits share the φ clock,
  which keeps their step sizes alike).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
import math
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.signal import find_peaks, savgol_filter

from .metrics import Metric

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class OrbitStats:
    """Orbit figures of one trajectory (SI; NaN where undefined, e.g. no two periapses)."""

    precession_rad_per_orbit: float
    precession_each_rad: tuple
    semi_major_axis_m: float
    eccentricity: float
    latus_rectum_m: float
    radial_period_s: float
    azimuthal_period_s: float
    periapsis_times_s: tuple
    apoapsis_times_s: tuple
    r_min_m: float
    r_max_m: float
    captured: bool
    n_orbits: int
    direction: int = 1        # +1 counter-clockwise, −1 clockwise
    smoothed: bool = False
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = asdict(self)
        for k, v in list(d.items()):
            if isinstance(v, tuple):
                d[k] = [float(x) for x in v]
            elif isinstance(v, (float, np.floating)):
                d[k] = float(v)
        return d


def _noise_level(r: np.ndarray) -> float:
    """RMS of r minus a short local cubic fit: ~ the measurement noise (0 for smooth data)."""
    if r.size < 15:
        return 0.0
    return float(np.sqrt(np.mean((r - savgol_filter(r, 7, 3)) ** 2)))


def _local_extremum(t: np.ndarray, f: np.ndarray, i: int, half: int) -> tuple[float, float]:
    """Refine the sampled extremum at index i by a quadratic/quartic fit of f(t) around it."""
    lo, hi = max(0, i - half), min(t.size, i + half + 1)
    if hi - lo < 3:
        return float(t[i]), float(f[i])
    tt = t[lo:hi] - t[i]
    deg = 4 if hi - lo >= 7 and half <= 3 else 2
    c = np.polyfit(tt, f[lo:hi], deg)
    dc = np.polyder(c)
    roots = np.roots(dc)
    roots = roots[np.isreal(roots)].real
    roots = roots[(roots >= tt[0]) & (roots <= tt[-1])]
    if roots.size == 0:
        return float(t[i]), float(f[i])
    tr = roots[np.argmin(np.abs(roots))]
    return float(t[i] + tr), float(np.polyval(c, tr))


def analyze_orbit(t_s, x_m, y_m, r_capture_m: float | None = None, smooth: str | bool = 'auto',
                  smooth_window_s: float | None = None,
                  periapsis_times_s: Sequence[float] | None = None,
                  periapsis_phi_rad: Sequence[float] | None = None) -> OrbitStats:
    """Orbit figures of a trajectory sampled at t_s (strictly increasing).

    smooth='auto' smooths r(t) only when its sample-to-sample noise exceeds 1e-9 m; the window
    (default: a tenth of the radial period estimated from the data) can be set. Exact periapses
    (e.g. from an integrator's events) may be passed to bypass the search.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    if not (t.ndim == x.ndim == y.ndim == 1 and t.size == x.size == y.size):
        raise ValueError(f't_s, x_m, y_m must be 1-D of equal length, got {t.shape}, {x.shape}, '
                         f'{y.shape}')
    if t.size < 5:
        raise ValueError(f'need at least 5 samples, got {t.size}')
    if np.any(np.diff(t) <= 0):
        raise ValueError('t_s must be strictly increasing')
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError('x_m and y_m must be finite')
    r = np.hypot(x, y)
    phi = np.unwrap(np.arctan2(y, x))
    direction = 1 if phi[-1] >= phi[0] else -1
    captured = bool(r_capture_m is not None and np.min(r) <= r_capture_m)
    noisy = smooth is True or (smooth == 'auto' and _noise_level(r) > 1e-9)
    rs = r
    dt = float(np.median(np.diff(t)))
    if noisy:
        if smooth_window_s is None:
            # crude radial period: spacing of crossings of the mean radius
            s = np.sign(r - np.mean(r))
            cross = np.flatnonzero(np.diff(s) != 0)
            period = 2.0 * np.median(np.diff(t[cross])) if cross.size > 3 else (t[-1] - t[0])
            smooth_window_s = 0.1 * period
        w = max(5, int(round(smooth_window_s / dt)) | 1)
        w = min(w, (t.size - 1) | 1 if t.size % 2 == 0 else t.size)
        if w > 3:
            rs = savgol_filter(r, w, 3 if w > 4 else 2)
    half = 3 if not noisy else max(3, int(0.02 * (smooth_window_s or dt) / dt) + 3)
    ptp = float(np.ptp(rs))
    prom = max(0.05 * ptp, 5.0 * (_noise_level(r) if noisy else 0.0), 1e-12)
    i_min, _ = find_peaks(-rs, prominence=prom)
    i_max, _ = find_peaks(rs, prominence=prom)
    peri = [_local_extremum(t, rs, i, half) for i in i_min]
    apo = [_local_extremum(t, rs, i, half) for i in i_max]
    if periapsis_times_s is not None:
        tp = np.asarray(periapsis_times_s, dtype=float)
        php = np.asarray(periapsis_phi_rad, dtype=float) if periapsis_phi_rad is not None \
            else np.interp(tp, t, phi)
        rp = np.interp(tp, t, r)
        if len(peri) == len(tp):
            rp = np.array([p[1] for p in peri])
    else:
        tp = np.array([p[0] for p in peri])
        rp = np.array([p[1] for p in peri])
        php = np.array([_interp_phi(t, phi, ti) for ti in tp])
    ta = np.array([a[0] for a in apo])
    ra = np.array([a[1] for a in apo])
    if rp.size and ra.size:
        r_min, r_max = float(np.mean(rp)), float(np.mean(ra))
    else:
        r_min, r_max = float(np.min(rs)), float(np.max(rs))
    A = 0.5 * (r_max + r_min)
    e = (r_max - r_min) / (r_max + r_min) if r_max + r_min > 0 else float('nan')
    each = tuple(float(direction * d - TWO_PI) for d in np.diff(php)) if php.size > 1 else ()
    prec = float(np.mean(each)) if each else float('nan')
    T_r = float(np.mean(np.diff(tp))) if tp.size > 1 else float('nan')
    if tp.size > 1:
        T_phi = TWO_PI * (tp[-1] - tp[0]) / abs(php[-1] - php[0])
    else:
        T_phi = TWO_PI * (t[-1] - t[0]) / abs(phi[-1] - phi[0]) if phi[-1] != phi[0] else math.inf
    return OrbitStats(precession_rad_per_orbit=prec, precession_each_rad=each,
                      semi_major_axis_m=A, eccentricity=e, latus_rectum_m=A * (1 - e * e),
                      radial_period_s=T_r, azimuthal_period_s=float(T_phi),
                      periapsis_times_s=tuple(float(v) for v in tp),
                      apoapsis_times_s=tuple(float(v) for v in ta), r_min_m=r_min,
                      r_max_m=r_max, captured=captured, n_orbits=max(0, int(tp.size) - 1),
                      direction=direction, smoothed=bool(noisy))


def _interp_phi(t, phi, ti):
    """φ at time ti by a local cubic through the 4 nearest samples."""
    j = int(np.clip(np.searchsorted(t, ti) - 2, 0, t.size - 4))
    c = np.polyfit(t[j:j + 4] - ti, phi[j:j + 4], 3)
    return float(c[-1])


def analyze_result(result, r_capture_m: float | None = None) -> OrbitStats:
    """analyze_orbit on a dynamics.OrbitResult, using its exact periapsis events if present."""
    tp = result.events('periapsis')
    php = None
    if tp.size:
        ye = np.asarray(result.y_events[result.event_names.index('periapsis')])
        if result.model == 'geodesic':
            php = np.arctan2(ye[:, 2], ye[:, 1])
        else:
            php = np.arctan2(ye[:, 1], ye[:, 0])
        phi_s = np.interp(tp, result.t, result.phi_rad)
        php = php + TWO_PI * np.round((phi_s - php) / TWO_PI)
    stats = analyze_orbit(result.t, result.x_m, result.y_m, r_capture_m=r_capture_m,
                          smooth=False, periapsis_times_s=tp if tp.size else None,
                          periapsis_phi_rad=php)
    if result.captured and not stats.captured:
        stats = OrbitStats(**{**stats.__dict__, 'captured': True})
    return stats


# ------------------------------------------------------------------ residuals and fits


def speed_residual(r_m, v_mps, V: Callable) -> np.ndarray:
    """|v²/V(r) − 1| along a trajectory (how well the speed law v(r) is held)."""
    v = np.asarray(v_mps, dtype=float)
    return np.abs(v * v / np.asarray(V(np.asarray(r_m, dtype=float))) - 1.0)


def tangential_residual(t_s, x_m, y_m) -> np.ndarray:
    """a·v − v̇ v from sampled positions (zero for any motion; large where data are inconsistent).

    With velocity and acceleration by second-order finite differences it measures how far the
    measured speed changes are explained by the tangential acceleration.
    """
    t = np.asarray(t_s, dtype=float)
    vx, vy = np.gradient(x_m, t), np.gradient(y_m, t)
    ax, ay = np.gradient(vx, t), np.gradient(vy, t)
    v = np.hypot(vx, vy)
    vdot = np.gradient(v, t)
    return ax * vx + ay * vy - vdot * v


def kepler_fit(A_m, T_s) -> tuple[float, float]:
    """Slope and intercept of log T vs log A (Kepler's third law: slope 3/2)."""
    A, T = np.log(np.asarray(A_m, dtype=float)), np.log(np.asarray(T_s, dtype=float))
    ok = np.isfinite(A) & np.isfinite(T)
    if ok.sum() < 2:
        raise ValueError('kepler_fit needs at least 2 finite (A, T) pairs')
    slope, icept = np.polyfit(A[ok], T[ok], 1)
    return float(slope), float(icept)


def precession_slope(inv_latus_per_m, precession_rad) -> float:
    """Least-squares slope through the origin of precession vs 1/ℓ (in units of r_s: /r_s)."""
    x, y = np.asarray(inv_latus_per_m, dtype=float), np.asarray(precession_rad, dtype=float)
    return float(np.sum(x * y) / np.sum(x * x))


# ------------------------------------------------------------------ exact references


LD = np.longdouble


def _midpoint(r_p, r_a, f: Callable, n: int) -> LD:
    """∫_{r_p}^{r_a} f(r)/√((r − r_p)(r_a − r)) dr with r = m − h cos χ, midpoint rule in χ.

    The integrand in χ is smooth, even and 2π-periodic, so the midpoint rule converges
    exponentially, and its nodes stay away from the turning points. f is evaluated on a
    long-double array.
    """
    m, h = (LD(r_a) + LD(r_p)) / 2, (LD(r_a) - LD(r_p)) / 2
    chi = (np.arange(n, dtype=LD) + LD(0.5)) * LD(np.pi) / n
    return LD(np.pi) / n * np.sum(f(m - h * np.cos(chi)))


def precession_from_turning_points(r_p: float, r_a: float, alpha2: Callable, g_rr: Callable,
                                   g_phiphi: Callable, n: int = 64) -> dict:
    """Exact precession of the bound geodesic with turning points r_p < r_a of a static metric.

    ds² = −α² dt² + g_rr dr² + g_φφ dφ² (the callables take long-double arrays). E², L² from
    R(r_p) = R(r_a) = 0, R = (E²/α² − 1 − L²/g_φφ)/g_rr; then Δφ = 2 ∫ (L/g_φφ)/√R dr and
    T_r = 2 ∫ (E/α²)/√R dr. R is a small difference of O(1) terms on nearly circular orbits, so
    everything runs in long double (~1e-19) and the reduced R/((r − r_p)(r_a − r)) is formed
    as F(r) − 1 with F = E²/α² − L²/g_φφ, F(r_p) = F(r_a) = 1. Returns precession_rad,
    radial_period_s, E, L, r_p_m, r_a_m; the n-point rule is checked against n/2 points.
    """
    rp, ra = LD(r_p), LD(r_a)
    ap, aa = 1 / alpha2(np.array([rp]))[0], 1 / alpha2(np.array([ra]))[0]
    cp, ca = 1 / g_phiphi(np.array([rp]))[0], 1 / g_phiphi(np.array([ra]))[0]
    # E² ap − L² cp = 1 = E² aa − L² ca  (Cramer)
    det = -ap * ca + aa * cp
    E2 = (-ca + cp) / det
    L2 = (ap - aa) / det
    if not (E2 > 0 and L2 > 0):
        raise ValueError(f'no bound orbit with turning points {r_p}, {r_a}')
    E, L = np.sqrt(E2), np.sqrt(L2)

    def inv_sqrt_reduced(r):
        R = (E2 / alpha2(r) - 1 - L2 / g_phiphi(r)) / g_rr(r)
        return 1 / np.sqrt(R / ((r - rp) * (ra - r)))

    def both(k):
        dphi = 2 * _midpoint(rp, ra, lambda r: L / g_phiphi(r) * inv_sqrt_reduced(r), k)
        T = 2 * _midpoint(rp, ra, lambda r: E / alpha2(r) * inv_sqrt_reduced(r), k)
        return dphi, T
    d1, _ = both(n // 2)
    dphi, T = both(n)
    if not abs(dphi - d1) <= 1e-13 * abs(dphi):
        dphi, T = both(4 * n)
    return {'precession_rad': float(dphi - 2 * LD(np.pi)), 'radial_period_s': float(T),
            'E': float(E), 'L': float(L), 'r_p_m': float(r_p), 'r_a_m': float(r_a)}


def schwarzschild_precession(r_s_m: float, A_m: float, e: float) -> float:
    """Exact precession per orbit in Schwarzschild coordinates for r_p, r_a = A(1 ∓ e)."""
    rs = LD(r_s_m)
    out = precession_from_turning_points(
        A_m * (1 - e), A_m * (1 + e), lambda r: 1 - rs / r, lambda r: 1 / (1 - rs / r),
        lambda r: r * r)
    return out['precession_rad']


def _R_diag(metric: Metric, E: float, L: float):
    def R(r):
        a2, p2 = float(metric.alpha2(r)), float(metric.phi2(r))
        return (E * E / a2 - 1.0 - L * L / (p2 * r * r)) / p2
    return R


def turning_points(metric: Metric, E: float, L: float, r_guess_m: float,
                   r_lo_m: float | None = None, r_hi_m: float = 10.0) -> tuple[float, float]:
    """Periapsis and apoapsis radii bracketing r_guess_m (where R(r_guess) > 0)."""
    R = _R_diag(metric, E, L)
    if not R(r_guess_m) > 0:
        raise ValueError(f'r_guess_m={r_guess_m} is not inside the radial motion (R <= 0)')
    lo = r_lo_m if r_lo_m is not None else max(metric.r_singular_m * (1 + 1e-9), 1e-9)
    grid_in = r_guess_m - (r_guess_m - lo) * np.geomspace(1e-6, 1.0, 3000)
    grid_out = r_guess_m + (r_hi_m - r_guess_m) * np.geomspace(1e-6, 1.0, 3000)

    def first_root(grid):
        prev = r_guess_m
        for r in grid:
            if not R(r) > 0:
                return brentq(R, min(prev, r), max(prev, r), xtol=1e-16, rtol=1e-15)
            prev = r
        raise ValueError('orbit is not bound inside the scanned interval')
    return first_root(grid_in), first_root(grid_out)


def precession_quadrature(metric: Metric, E: float, L: float,
                          r_guess_m: float | None = None) -> dict:
    """Exact precession/radial period of the bound geodesic (E, L) of a diagonal metric (Ψ = 1).

    r_guess_m: a radius inside the radial motion (e.g. the start radius); by default the middle
    of the outermost interval with R > 0 bounded on both sides, on a scan from the metric's
    singular radius to 10 m (the region next to a horizon, where R > 0 too, is a plunge).
    """
    if r_guess_m is None:
        R = _R_diag(metric, E, abs(L))
        lo = max(metric.r_singular_m * 1.0001, 1e-6)
        grid = np.geomspace(lo, 10.0, 6000)
        with np.errstate(all='ignore'):
            pos = np.array([R(float(r)) > 0 for r in grid])
        edges = np.flatnonzero(np.diff(pos.astype(int)))
        bound = [(edges[i] + 1, edges[i + 1]) for i in range(len(edges) - 1)
                 if pos[edges[i] + 1]]
        if not bound:
            raise ValueError(f'no bound radial motion for E={E}, L={L}')
        i0, i1 = bound[-1]
        r_guess_m = float(grid[(i0 + i1) // 2])
    r_p, r_a = turning_points(metric, E, abs(L), r_guess_m)
    return precession_from_turning_points(*turning_point_args(metric, r_p, r_a))


def turning_point_args(metric: Metric, r_p: float, r_a: float) -> tuple:
    """(r_p, r_a, α², g_rr, g_φφ) for precession_from_turning_points, long double where the
    metric's formulas allow it (the analytic kinds), float64 otherwise."""
    return (r_p, r_a, lambda r: metric._a2(r), lambda r: metric._p2(r),
            lambda r: metric._p2(r) * r * r)


# ------------------------------------------------------------------ batch sweep


def _binet_accel(metric: Metric, E2: float, L2, u):
    """u'' = ½ dG/du, G(u) = (du/dφ)² = Φ² (E²/α² − 1)/L² − u²  (r = 1/u, d/du = −r² d/dr).

    u'' = −r² [(Φ²)' (E²/α² − 1) − Φ² E² (α²)'/α⁴] / (2 L²) − u.
    """
    r = 1.0 / u
    a2 = metric._a2(r)
    p2 = metric._p2(r)
    bracket = metric._dp2(r) * (E2 / a2 - 1.0) - p2 * E2 * metric._da2(r) / (a2 * a2)
    return -(r * r) * bracket / (2.0 * L2) - u


binet_accel = _binet_accel      # public name (cli/orbit_sweep.py uses the private one)


def orbit_equation_rhs(metric: Metric, E: float, L) -> Callable:
    """fun(φ, y) of the orbit equation in u = 1/r (Binet form), y = (u₁..u_N, u'₁..u'_N).

    From Eqs. E, L and the normalisation −1 = g(u, u) with Ψ = 1, (du/dφ)² = G(u) =
    Φ² (E²/α² − 1)/L² − u², so u'' = G'(u)/2 (see `_binet_accel`). In the weak field this is
    nearly the harmonic u'' + u = M/L², so the integrator takes long steps on every orbit, and
    with φ as the clock all orbits of a batch advance in step.
    """
    L2 = np.asarray(L, dtype=float) ** 2
    E2 = float(E) ** 2

    def fun(phi, s):
        n = s.shape[0] // 2
        return np.concatenate((s[n:], _binet_accel(metric, E2, L2, s[:n])))
    return fun


def precession_sweep(metric: Metric, energy: float, r0_m, heading_rad, n_periods: int = 20,
                     rtol: float = 1e-12, atol: float | None = None) -> dict:
    """Batch mode: precession of many orbits (start (r₀, θ), all with energy E) in one solve.

    The coordinate speed at r₀ follows from E (v² = V(r₀) of the programmed metric). Integrates
    the orbit equation in φ (all orbits share the φ clock, so their step sizes are alike) for
    n_periods + 1 radial periods, finds each periapsis (r' = 0, r'' > 0) on the dense output,
    refines all of them together by Newton steps, and returns per orbit: the mean precession,
    every precession, r_min, r_max, A, e, ℓ and L.
    """
    r0 = np.atleast_1d(np.asarray(r0_m, dtype=float))
    th = np.atleast_1d(np.asarray(heading_rad, dtype=float))
    r0, th = np.broadcast_arrays(r0, th)
    r0, th = r0.copy(), th.copy()
    a2, p2 = metric.alpha2(r0), metric.phi2(r0)
    V = a2 / p2 * (1.0 - a2 / energy**2)
    if np.any(V <= 0):
        raise ValueError('some r0_m lie outside the realizable interval (V <= 0)')
    # L = Φ² r² φ̊ = Φ² r v sin θ · E/α² ;  dr/dφ = r cot θ
    L = p2 * r0 * np.sqrt(V) * np.sin(th) * energy / a2
    n = r0.size
    L2, E2 = L * L, energy * energy
    # u = 1/r, du/dφ = −(dr/dφ)/r² = −cot θ / r
    y0 = np.concatenate((1.0 / r0, -1.0 / (r0 * np.tan(th))))
    fun = orbit_equation_rhs(metric, energy, L)
    # a radial period in φ is 2π + precession; integrate until every orbit has n + 1 periapses
    span = TWO_PI * (n_periods + 2) * 1.15
    sol = solve_ivp(fun, (0.0, span), y0, method='DOP853', rtol=rtol,
                    atol=atol if atol is not None else rtol * 1e-3 / float(np.max(r0)),
                    dense_output=True)
    # periapsis: u maximal, u' goes from + to −, bracketed between solver steps
    grid = sol.t
    U, W = sol.y[:n], sol.y[n:]
    orbit_i, phis = [], []
    for i in range(n):
        j = np.flatnonzero((W[i, :-1] > 0) & (W[i, 1:] <= 0))[:n_periods + 1]
        orbit_i.append(np.full(j.size, i))
        # cubic Hermite root guess: linear in u' is enough for Newton to converge
        phis.append(grid[j] - W[i, j] * (grid[j + 1] - grid[j]) / (W[i, j + 1] - W[i, j]))
    oi = np.concatenate(orbit_i)
    ph = np.concatenate(phis)
    idx = np.arange(oi.size)
    for _ in range(3):                                   # Newton on u'(φ) = 0 for all at once
        S = sol.sol(ph)
        u_i, w_i = S[oi, idx], S[n + oi, idx]
        ph = ph - w_i / _binet_accel(metric, E2, L2[oi], u_i)
    r_peri = 1.0 / sol.sol(ph)[oi, idx]
    out_prec = np.full((n, n_periods), np.nan)
    rmin = np.full(n, np.nan)
    for i in range(n):
        sel = oi == i
        if sel.sum() >= n_periods + 1:
            out_prec[i] = np.diff(ph[sel]) - TWO_PI
        if sel.any():
            rmin[i] = float(np.mean(r_peri[sel]))
    rmax = 1.0 / U.min(axis=1)
    A = 0.5 * (rmin + rmax)
    e = (rmax - rmin) / (rmax + rmin)
    return {'precession_rad_per_orbit': np.mean(out_prec, axis=1),
            'precession_each_rad': out_prec, 'r_min_m': rmin, 'r_max_m': rmax,
            'semi_major_axis_m': A, 'eccentricity': e, 'latus_rectum_m': A * (1 - e * e),
            'L': L, 'nfev': sol.nfev, 'success': bool(sol.success), 'message': sol.message}


# ------------------------------------------------------------------ prediction


def predict_orbit(tables, r0_m: float, heading_rad: float | None = None,
                  t_end_s: float = 60.0, heading_deg: float | None = None,
                  n_samples: int = 4000, rtol: float = 1e-10):
    """Predicted geodesic from the same initial state as a vehicle run on `tables`.

    Uses the metric recorded in the tables' parameters (`spacetime.metric.kind` + constants)
    and its energy; the initial coordinate speed is v(r₀) from the tables. If the file carries
    no usable metric, the vehicle law on the tables is integrated instead (the same orbit).
    Returns a dynamics.OrbitResult sampled uniformly in coordinate time.
    """
    from .dynamics import simulate_geodesic, simulate_vehicle
    if (heading_rad is None) == (heading_deg is None):
        raise ValueError('give exactly one of heading_rad or heading_deg')
    th = float(heading_rad) if heading_rad is not None else math.radians(float(heading_deg))
    metric = metric_of_tables(tables)
    if metric is not None:
        v0 = float(tables.v_mps(r0_m))
        return simulate_geodesic(metric, r0_m, th, v0, t_end_s=t_end_s, rtol=min(rtol, 1e-10),
                                 n_samples=n_samples, r_capture_m=tables.r_min_m,
                                 r_edge_m=tables.r_max_m)
    return simulate_vehicle(tables, r0_m, th, t_end_s=t_end_s, rtol=rtol, n_samples=n_samples)


def metric_of_tables(tables) -> Metric | None:
    """The metric a spacetime file was generated from, or None if it does not say."""
    from .metrics import metric_from_mapping
    from .spacetime_file import nest
    params = getattr(tables, 'params', {}) or {}
    try:
        m = nest(params).get('spacetime', {}).get('metric')
        if not isinstance(m, dict) or m.get('kind') in (None, 'kerr_slow_equatorial'):
            return None
        return metric_from_mapping(m)
    except (ValueError, TypeError, KeyError, FileNotFoundError):
        return None
