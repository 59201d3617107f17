"""The error budget of a planned orbit (issue 24, item 4; `gr-spacetime budget`).

The precession per orbit is a small residual of large terms, so a robot that realises the
vehicle law with small errors can miss it by a lot. `budget(tables, membrane, r0_m,
heading_rad, ...)` integrates the law with one error source switched on at a time and returns
the relative change of the precession per orbit and of the radial period per unit of each
source (central finite differences), the tolerance each source needs for a target precession
accuracy, and the accuracy to expect from the calibration's 1σ (robot and membrane files).

The model (the law on the horizontal plane). State (x, y, ψ) as in `dynamics.vehicle_rhs`:
ẋ = v cos ψ, ẏ = v sin ψ, ψ̇ = a_n / v, start (r₀, 0) with ψ₀ = θ₀. The true state is r,
θ (θ = ψ − φ, from the outward radial, CCW positive); the law reads r̂, θ̂. Nominally
v = v(r), a_n = k(r) (sin θ + δ(r)) (δ = 0 unless off-diagonal tables), the planned orbit of
`gr-spacetime reach`. On a membrane the slope turns the robot by k_mem(r) sin θ at the true
state and the controller subtracts k_mem(r̂) sin θ̂ where it believes the robot is, so

    v   = (1 + speed_scale) v(r̂)
    a_n = (1 + turn_scale) A + wheel_turn_scale (A − k_mem(r̂) sin θ̂)
          + [(1 + k_coefficient_scale)(1 + membrane_depth_scale) k_mem(r) sin θ − k_mem(r̂) sin θ̂]
          + curvature_bias_per_m v²,          A = k(r̂) (sin θ̂ + δ(r̂))

(k_mem = C g |z'| of the membrane file; 0 on a flat floor). The surface geometry (Ψ, the
surface heading) is left out: the budget is about the law, and the terms it drops are the same
in the perturbed and the nominal run. Exact semantics of each source (`perturbed_orbit` applies
one of them at a given size):

* `speed_scale` s: true speed / commanded − 1; a_n unchanged.
* `turn_scale` s: the total normal acceleration is (1 + s) × the law's (membrane share included).
* `wheel_turn_scale` s: only the wheels' share (A − k_mem sin θ̂) is (1 + s)× (what a turn error
  of the robot does on a membrane; equal to `turn_scale` on a flat floor).
* `curvature_bias_per_m` c: an extra a_n = c v², a constant yaw-rate bias per speed (a left/right
  wheel radius mismatch ε_r − ε_l gives c = (ε_r − ε_l)/b).
* `radius_bias_m` b: r̂ = r + b, for the whole law (v, k, δ and the membrane subtraction).
* `speed_radius_bias_m` b (not in the printed budget; a diagnostic): only the speed reads
  r + b, the turning the true r. Issue 24's "radius estimate 1 mm off" column is this one
  (+42 % / −0.19 % on schwarzschild_isotropic from 0.42 m); the whole-law bias gives −22 %.
* `heading_bias_rad` b: θ̂ = θ + b.
* `k_coefficient_scale` s: the true C is (1 + s)× the file's: the slope's turning is (1 + s) k_mem
  while the controller subtracts k_mem (0 on a flat floor: sensitivity 0).
* `membrane_depth_scale` s: true z = (1 + s) z: the slope's turning is (1 + s)× too, and with
  state_source='tilt' the tilt estimate reads the radius r̂ where the file's slope equals the
  true one, z'(r̂) = (1 + s) z'(r) (Newton on the file's z'); with 'mocap' r̂ = r.
* `latency_s` L: the law reads the state L seconds old, to first order: r̂ = r − L ṙ,
  θ̂ = θ − L θ̇ with ṙ, θ̇ of the nominal law at the current state (exact in the small-L
  limit the finite difference takes; a true delay differs at O(L²)).
  Latency and the heading bias are odd under time reversal: the orbit no longer closes, its
  periapsis drifts every orbit (`periapsis_drift_m_per_orbit` in the sensitivity), and the
  precession change is the mean over the orbits simulated (3, as the closed-loop runs).
* `tilt_noise` σ: white noise on r̂, a new N(0, σ²) sample at every IMU tick (zero-order hold),
  integrated by fixed-step RK4 at the IMU rate, the same integrator with zero noise as the
  reference. Random: reported as the rms over seeds of the relative change of the mean
  precession (and period) over `noise_orbits` orbits, divided by σ, with the mean (bias) at the
  same σ. With mocap it stands for the mocap radius noise.

The deterministic runs use DOP853 (rtol 1e-10; 1e-9 on a membrane, whose PCHIP slope has
kinks) for `orbits` radial periods (default 3), periapses from the integrator's events;
precession and period come from `orbits.analyze_orbit`, the definition the closed-loop runs use.
Sensitivities: (P(+h) − P(−h)) / (2 h P(0)) at the steps `STEPS`, also at h/2; `nonlinearity`
is their relative difference (flagged above 10 %).

Expected accuracy: the calibration's independent errors are the relative wheel radii ε_l, ε_r,
the relative separation ε_b, C and the depth. A command (v, ω) through the file's geometry
gives v' = (1 + ε̄) v, ω' = (1 + ε̄ − ε_b) ω + (ε_r − ε_l) v / b (ε̄ = (ε_l + ε_r)/2), so
speed_scale = ε̄, wheel_turn_scale = ε_l + ε_r − ε_b (a_n = v' ω'), curvature_bias_per_m =
(ε_r − ε_l)/b: each ε contributes its own linear combination of the sensitivities, and the
contributions add in quadrature. σ not in the files (0 or absent) are taken from `ASSUMED_SIGMA`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.integrate import solve_ivp

from .dynamics import capture_event, edge_event, periapsis_event, speed_and_turning
from .orbits import analyze_orbit, TWO_PI
from .spacetime_file import read_ros_parameters

DETERMINISTIC = ('speed_scale', 'turn_scale', 'wheel_turn_scale', 'curvature_bias_per_m',
                 'radius_bias_m', 'heading_bias_rad', 'k_coefficient_scale',
                 'membrane_depth_scale', 'latency_s')
SOURCES = DETERMINISTIC + ('tilt_noise',)
STEPS = {'speed_scale': 1e-3, 'turn_scale': 1e-3, 'wheel_turn_scale': 1e-3,
         'curvature_bias_per_m': 1e-3, 'radius_bias_m': 1e-4, 'heading_bias_rad': 1e-3,
         'k_coefficient_scale': 1e-3, 'membrane_depth_scale': 1e-3, 'latency_s': 2e-3}
UNITS = {'speed_scale': '1', 'turn_scale': '1', 'wheel_turn_scale': '1',
         'curvature_bias_per_m': '1/m', 'radius_bias_m': 'm', 'heading_bias_rad': 'rad',
         'k_coefficient_scale': '1', 'membrane_depth_scale': '1', 'latency_s': 's',
         'tilt_noise': 'm (σ_r)'}
# 1σ assumed where the files give none (relative): lab tolerances before calibration
ASSUMED_SIGMA = {'wheel_radius_left_rel': 0.01, 'wheel_radius_right_rel': 0.01,
                 'wheel_separation_rel': 0.02, 'k_coefficient_rel': 0.10,
                 'membrane_depth_rel': 0.04}
NONLINEAR_LIMIT = 0.10


class BudgetError(ValueError):
    """The budget cannot be formed for this orbit; the message says which value and why."""


@dataclass(frozen=True)
class Perturbation:
    """Sizes of every error source (0: the law as programmed); semantics: module docstring."""

    speed_scale: float = 0.0
    turn_scale: float = 0.0
    wheel_turn_scale: float = 0.0
    curvature_bias_per_m: float = 0.0
    radius_bias_m: float = 0.0
    heading_bias_rad: float = 0.0
    k_coefficient_scale: float = 0.0
    membrane_depth_scale: float = 0.0
    latency_s: float = 0.0
    speed_radius_bias_m: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f'{f.name} must be a finite number, got {v!r}')


def _membrane_parts(membrane):
    """(k_mem(r) vectorised or None, z'(r) scalar, z''(r) scalar) of a membrane (None: flat)."""
    if membrane is None or getattr(membrane, 'is_flat', False):
        return None, None, None
    return membrane.k_mps2, membrane.dz_at, membrane.d2z_at


def tilt_radius_m(membrane, r_m: float, depth_scale: float) -> float:
    """The radius the tilt estimate reads on a membrane (1 + depth_scale) deeper than its file:
    r̂ with z'(r̂) = (1 + depth_scale) z'(r), Newton on the file's slope from r."""
    dz, d2z = membrane.dz_at, membrane.d2z_at
    target = (1.0 + depth_scale) * dz(r_m)
    rh = r_m
    for _ in range(8):
        c = d2z(rh)
        if c == 0.0:
            raise BudgetError(f'the slope of membrane {membrane.name!r} has an extremum at '
                              f'r_m={rh:.6g}: the tilt radius is not defined there')
        step = (dz(rh) - target) / c
        rh -= step
        if abs(step) < 1e-13:
            break
    return rh


def tilt_radius_map(membrane, depth_scale: float, r_lo_m: float, r_hi_m: float, n: int = 3000):
    """r ↦ `tilt_radius_m(membrane, r, depth_scale)` on [r_lo_m, r_hi_m] as a pure-float PCHIP
    of r̂ − r (built once per run: the law calls it at every step)."""
    from scipy.interpolate import PchipInterpolator
    from .splines import scalar_ppoly
    lo = max(r_lo_m, 1e-6)
    grid = np.linspace(lo, r_hi_m, n)
    shift = np.array([tilt_radius_m(membrane, float(r), depth_scale) for r in grid]) - grid
    f = scalar_ppoly(PchipInterpolator(grid, shift))
    return lambda r: r + f(min(max(r, lo), r_hi_m))


def law_rhs(tables, membrane=None, p: Perturbation = Perturbation(),
            state_source: str = 'mocap', tilt_range_m: tuple[float, float] | None = None):
    """fun(t, y), y = (x, y, ψ): the perturbed law on the horizontal plane (module docstring).

    tilt_range_m: the radii over which the tilt radius map of `membrane_depth_scale` is built
    (default: the table; it must not contain an extremum of the slope)."""
    v_of, k_of, r_lo, r_hi = speed_and_turning(tables)
    fv, fk, fd = tables.scalar_functions() if hasattr(tables, 'scalar_functions') else \
        (lambda r: float(v_of(r)), lambda r: float(k_of(r)), None)
    k_mem_vec, _dz, _d2z = _membrane_parts(membrane)
    k_mem = (lambda r: membrane.k_at_mps2(r)) if k_mem_vec is not None else (lambda r: 0.0)
    tilt_depth = (state_source == 'tilt' and k_mem_vec is not None
                  and p.membrane_depth_scale != 0.0)
    tilt_map = tilt_radius_map(membrane, p.membrane_depth_scale,
                               *(tilt_range_m or (r_lo, r_hi))) if tilt_depth else None
    mem_scale = (1.0 + p.k_coefficient_scale) * (1.0 + p.membrane_depth_scale)
    cos, sin, hypot = math.cos, math.sin, math.hypot
    L = p.latency_s
    sb = p.speed_radius_bias_m != 0.0

    def clamp(r):
        return min(max(r, r_lo), r_hi)

    def fun(t, s):
        x, y, psi = float(s[0]), float(s[1]), float(s[2])
        r = hypot(x, y)
        cp, sp = cos(psi), sin(psi)
        cos_t, sin_t = (x * cp + y * sp) / r, (x * sp - y * cp) / r
        theta = math.atan2(sin_t, cos_t)
        rh, th = r, theta
        if L != 0.0:
            rc = clamp(r)
            v0, k0 = fv(rc), fk(rc)
            d0 = fd(rc) if fd is not None else 0.0
            # θ̇ = ψ̇ − φ̇ of the nominal law, ṙ = v cos θ
            rh = r - L * v0 * cos_t
            th = theta - L * (k0 * (sin_t + d0) / v0 - v0 * sin_t / r)
        if tilt_depth:
            rh = tilt_map(rh)
        rh = clamp(rh + p.radius_bias_m)
        th = th + p.heading_bias_rad
        sth = sin(th)
        v = (1.0 + p.speed_scale) * fv(clamp(rh + p.speed_radius_bias_m) if sb else rh)
        a_law = fk(rh) * (sth + (fd(rh) if fd is not None else 0.0))
        km_hat = k_mem(rh) * sth
        a = ((1.0 + p.turn_scale) * a_law + p.wheel_turn_scale * (a_law - km_hat)
             + mem_scale * k_mem(r) * sin_t - km_hat + p.curvature_bias_per_m * v * v)
        return np.array((v * cp, v * sp, a / v))
    return fun


@dataclass(frozen=True)
class OrbitFigures:
    """Precession per orbit and radial period of one (perturbed) run, with the orbit's stats."""

    precession_rad_per_orbit: float
    radial_period_s: float
    periapsis_m: float
    apoapsis_m: float
    n_orbits: int
    duration_s: float
    periapsis_radii_m: tuple = ()

    @property
    def periapsis_drift_m_per_orbit(self) -> float:
        """Slope of the periapsis radius against the orbit count (0 for a closed law)."""
        r = np.asarray(self.periapsis_radii_m, dtype=float)
        return float(np.polyfit(np.arange(r.size), r, 1)[0]) if r.size > 1 else 0.0


def _check_start(tables, r0_m: float, heading_rad: float) -> None:
    if not (isinstance(r0_m, (int, float)) and tables.r_min_m <= r0_m <= tables.r_max_m):
        raise ValueError(f'r0_m must lie in the table [{tables.r_min_m:.6g}, '
                         f'{tables.r_max_m:.6g}] m of spacetime {tables.name!r}, got {r0_m!r}')
    if not (isinstance(heading_rad, (int, float)) and math.isfinite(heading_rad)):
        raise ValueError(f'heading_rad must be a finite number, got {heading_rad!r}')


def simulate_law(tables, membrane, r0_m: float, heading_rad: float,
                 p: Perturbation = Perturbation(), state_source: str = 'mocap',
                 orbits: int = 3, t_max_s: float | None = None,
                 rtol: float | None = None) -> OrbitFigures:
    """The perturbed law from (r₀, 0), heading θ₀, for `orbits` radial periods (DOP853, periapsis
    events) → OrbitFigures via `orbits.analyze_orbit`. BudgetError if it is captured, leaves
    the table or completes fewer than 2 orbits within t_max_s."""
    _check_start(tables, r0_m, heading_rad)
    r_lo, r_hi = float(tables.r_min_m), float(tables.r_max_m)
    if rtol is None:         # the membrane's PCHIP slope has kinks: 1e-9 halves the steps
        rtol = 1e-10 if _membrane_parts(membrane)[0] is None else 1e-9
    if t_max_s is None:
        t_max_s = 400.0 * TWO_PI * r0_m / max(float(tables.v_mps(r0_m)), 1e-3)
    peri = periapsis_event(lambda s: s[0] * math.cos(s[2]) + s[1] * math.sin(s[2]),
                           terminal=orbits + 1)
    evs = [peri, edge_event(r_hi * (1 - 1e-12)), capture_event(max(r_lo, 1e-9) * (1 + 1e-12))]
    y0 = np.array([float(r0_m), 0.0, float(heading_rad)])
    tilt_range = None
    if state_source == 'tilt' and p.membrane_depth_scale != 0.0:
        ref = simulate_law(tables, membrane, r0_m, heading_rad, orbits=2, rtol=1e-8)
        tilt_range = (max(r_lo, 0.8 * ref.periapsis_m), min(r_hi, 1.2 * ref.apoapsis_m))
    sol = solve_ivp(law_rhs(tables, membrane, p, state_source, tilt_range),
                    (0.0, float(t_max_s)), y0,
                    method='DOP853', rtol=rtol, atol=rtol * 1e-2, events=evs,
                    dense_output=True)
    if len(sol.t_events[1]) or len(sol.t_events[2]):
        where = 'leaves the table (r_max)' if len(sol.t_events[1]) else 'is captured (r_min)'
        raise BudgetError(f'the orbit from r0_m={r0_m:g}, heading {math.degrees(heading_rad):g}'
                          f'° {where} under {_describe(p)}')
    tp = np.asarray(sol.t_events[0])
    if tp.size < 3:
        raise BudgetError(f'the orbit from r0_m={r0_m:g}, heading {math.degrees(heading_rad):g}'
                          f'° completes {max(tp.size - 1, 0)} radial periods in {t_max_s:g} s '
                          f'(needs 2): not a bound orbit')
    ye = np.asarray(sol.y_events[0])
    t = np.linspace(0.0, float(sol.t[-1]), 400 * (tp.size + 1))
    s = sol.sol(t)
    php = np.arctan2(ye[:, 1], ye[:, 0])
    phi_s = np.interp(tp, t, np.unwrap(np.arctan2(s[1], s[0])))
    php = php + TWO_PI * np.round((phi_s - php) / TWO_PI)
    st = analyze_orbit(t, s[0], s[1], smooth=False, periapsis_times_s=tp, periapsis_phi_rad=php)
    return OrbitFigures(st.precession_rad_per_orbit, st.radial_period_s, st.r_min_m,
                        st.r_max_m, st.n_orbits, float(sol.t[-1]),
                        tuple(float(v) for v in np.hypot(ye[:, 0], ye[:, 1])))


def _describe(p: Perturbation) -> str:
    on = [f'{f.name}={getattr(p, f.name):g}' for f in fields(p) if getattr(p, f.name)]
    return ', '.join(on) or 'no perturbation'


def perturbed_orbit(tables, membrane, r0_m: float, heading_rad: float, source: str,
                    size: float, state_source: str = 'mocap', orbits: int = 3,
                    imu_rate_hz: float = 50.0, seed: int = 0) -> tuple[float, float]:
    """(precession_rad_per_orbit, radial_period_s) with one named error source of a given size
    (semantics: module docstring). For 'tilt_noise', size is σ_r [m] and the run is one seed of
    the fixed-step RK4 model at imu_rate_hz (`noise_orbits`, compare with size 0)."""
    _check_source(source)
    _check_state_source(state_source)
    if source == 'tilt_noise':
        out = noise_runs(tables, membrane, r0_m, heading_rad, float(size), [seed],
                         imu_rate_hz=imu_rate_hz, orbits=orbits, include_clean=False)
        return out[0]
    fig = simulate_law(tables, membrane, r0_m, heading_rad, Perturbation(**{source: size}),
                       state_source, orbits=orbits)
    return fig.precession_rad_per_orbit, fig.radial_period_s


def _check_source(source: str) -> None:
    names = [f.name for f in fields(Perturbation)] + ['tilt_noise']
    if source not in names:
        raise ValueError(f'source must be one of {", ".join(names)}, got {source!r}')


def _check_state_source(state_source: str) -> None:
    if state_source not in ('mocap', 'tilt'):
        raise ValueError(f"state_source must be 'mocap' or 'tilt', got {state_source!r}")


# ------------------------------------------------------------------ the noise row


def noise_runs(tables, membrane, r0_m: float, heading_rad: float, sigma_m: float, seeds,
               imu_rate_hz: float = 50.0, orbits: int = 3, include_clean: bool = True,
               t_end_s: float | None = None) -> list[tuple[float, float]]:
    """(precession, period) of runs with white radius noise σ held per IMU tick, one per seed,
    all in one vectorised fixed-step RK4 at the IMU rate (a noise-free member first when
    include_clean). t_end_s default: enough for `orbits` radial periods after the first
    periapsis of the nominal law (+ 5 %)."""
    if not (imu_rate_hz > 0 and math.isfinite(imu_rate_hz)):
        raise ValueError(f'imu_rate_hz must be > 0, got {imu_rate_hz!r}')
    if not (sigma_m >= 0 and math.isfinite(sigma_m)):
        raise ValueError(f'sigma_m must be >= 0, got {sigma_m!r}')
    _check_start(tables, r0_m, heading_rad)
    v_of, k_of, r_lo, r_hi = speed_and_turning(tables)
    d_of = tables._delta if getattr(tables, 'has_delta', False) else None
    k_mem_of = _membrane_parts(membrane)[0]
    if t_end_s is None:
        ref = simulate_law(tables, membrane, r0_m, heading_rad, orbits=orbits)
        t_end_s = ref.duration_s * 1.05 + 0.25 * ref.radial_period_s
    seeds = list(seeds)
    n = len(seeds) + (1 if include_clean else 0)
    dt = 1.0 / float(imu_rate_hz)
    n_steps = int(math.ceil(t_end_s / dt))
    noise = np.zeros((n_steps, n))
    for j, sd in enumerate(seeds):
        noise[:, j + (1 if include_clean else 0)] = \
            np.random.default_rng(sd).normal(0.0, sigma_m, n_steps)

    def rhs(x, y, psi, eta):
        r = np.hypot(x, y)
        cp, sp = np.cos(psi), np.sin(psi)
        sin_t = (x * sp - y * cp) / r
        rh = np.clip(r + eta, r_lo, r_hi)
        v = v_of(rh)
        a = k_of(rh) * (sin_t + (d_of(rh) if d_of is not None else 0.0))
        if k_mem_of is not None:        # the slope acts at r, the controller subtracts at r̂
            a = a + (k_mem_of(r) - k_mem_of(rh)) * sin_t
        return v * cp, v * sp, a / v

    x = np.full(n, float(r0_m))
    y = np.zeros(n)
    psi = np.full(n, float(heading_rad))
    X, Y = np.empty((n_steps + 1, n)), np.empty((n_steps + 1, n))
    X[0], Y[0] = x, y
    h = dt
    for i in range(n_steps):
        eta = noise[i]
        k1 = rhs(x, y, psi, eta)
        k2 = rhs(x + 0.5 * h * k1[0], y + 0.5 * h * k1[1], psi + 0.5 * h * k1[2], eta)
        k3 = rhs(x + 0.5 * h * k2[0], y + 0.5 * h * k2[1], psi + 0.5 * h * k2[2], eta)
        k4 = rhs(x + h * k3[0], y + h * k3[1], psi + h * k3[2], eta)
        x = x + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y = y + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        psi = psi + h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        X[i + 1], Y[i + 1] = x, y
    t = np.arange(n_steps + 1) * dt
    out = []
    for j in range(n):
        r = np.hypot(X[:, j], Y[:, j])
        if r.min() <= r_lo or r.max() >= r_hi:
            raise BudgetError(f'with radius noise σ={sigma_m:g} m the orbit from r0_m={r0_m:g} '
                              f'leaves the table [{r_lo:g}, {r_hi:g}] m')
        st = analyze_orbit(t, X[:, j], Y[:, j], smooth=False)
        out.append((st.precession_rad_per_orbit, st.radial_period_s))
    return out


# ------------------------------------------------------------------ calibration σ


@dataclass(frozen=True)
class CalibrationSigma:
    """Relative 1σ of the calibrated quantities and where each came from ('file'/'assumed')."""

    wheel_radius_left_rel: float = ASSUMED_SIGMA['wheel_radius_left_rel']
    wheel_radius_right_rel: float = ASSUMED_SIGMA['wheel_radius_right_rel']
    wheel_separation_rel: float = ASSUMED_SIGMA['wheel_separation_rel']
    k_coefficient_rel: float = ASSUMED_SIGMA['k_coefficient_rel']
    membrane_depth_rel: float = ASSUMED_SIGMA['membrane_depth_rel']
    wheel_separation_m: float = 0.08
    origin: Mapping[str, str] = field(default_factory=lambda: dict.fromkeys(ASSUMED_SIGMA,
                                                                            'assumed'))

    def as_dict(self) -> dict:
        return {k: {'value': float(getattr(self, k)), 'from': self.origin.get(k, 'assumed')}
                for k in ASSUMED_SIGMA}


def _num(robot: Mapping, key: str, path, default: float = 0.0) -> float:
    v = robot.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f'{path}: robot.{key} must be a number >= 0, got {v!r}')
    return float(v)


def calibration_sigma(robot_path: str | Path | None = None, membrane=None) -> CalibrationSigma:
    """The calibration's 1σ from a robot file (`wheel_radius_{left,right}_sigma_m` over the
    wheel's radius, `wheel_separation_sigma_m` over the separation; 0 or absent = not calibrated)
    and a membrane (`membrane.k_coefficient_sigma` absolute σ of C, `membrane.depth_scale_sigma`
    relative σ of z); everything else from `ASSUMED_SIGMA`."""
    vals = dict(ASSUMED_SIGMA)
    origin = dict.fromkeys(ASSUMED_SIGMA, 'assumed')
    b = 0.08
    if robot_path is not None:
        robot = read_ros_parameters(robot_path, ValueError).get('robot')
        if not isinstance(robot, Mapping):
            raise ValueError(f'{robot_path}: expected /**: ros__parameters: robot: {{...}}')
        r_nom = _num(robot, 'wheel_radius_m', robot_path, 0.016)
        b = _num(robot, 'wheel_separation_m', robot_path, 0.08)
        if r_nom <= 0 or b <= 0:
            raise ValueError(f'{robot_path}: robot.wheel_radius_m and robot.wheel_separation_m '
                             f'must be > 0, got {r_nom!r}, {b!r}')
        for side in ('left', 'right'):
            radius = _num(robot, f'wheel_radius_{side}_m', robot_path) or r_nom
            sig = _num(robot, f'wheel_radius_{side}_sigma_m', robot_path)
            if sig > 0:
                vals[f'wheel_radius_{side}_rel'] = sig / radius
                origin[f'wheel_radius_{side}_rel'] = 'file'
        sig = _num(robot, 'wheel_separation_sigma_m', robot_path)
        if sig > 0:
            vals['wheel_separation_rel'] = sig / b
            origin['wheel_separation_rel'] = 'file'
    params = getattr(membrane, 'params', {}) or {}
    c = float(getattr(membrane, 'k_coefficient', 0.0) or 0.0)
    sig_c = params.get('membrane.k_coefficient_sigma')
    if isinstance(sig_c, (int, float)) and not isinstance(sig_c, bool) and sig_c > 0 and c > 0:
        vals['k_coefficient_rel'] = float(sig_c) / c
        origin['k_coefficient_rel'] = 'file'
    sig_d = params.get('membrane.depth_scale_sigma')
    if isinstance(sig_d, (int, float)) and not isinstance(sig_d, bool) and sig_d > 0:
        vals['membrane_depth_rel'] = float(sig_d)
        origin['membrane_depth_rel'] = 'file'
    return CalibrationSigma(**vals, wheel_separation_m=b, origin=origin)


# ------------------------------------------------------------------ the budget


@dataclass(frozen=True)
class Sensitivity:
    """Relative change of precession and radial period per unit of one source."""

    precession_rel: float
    period_rel: float
    step: float = 0.0
    nonlinearity: float = 0.0
    note: str = ''
    extra: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = {'precession_rel': float(self.precession_rel), 'period_rel': float(self.period_rel),
             'unit': '', 'step': float(self.step), 'nonlinearity': float(self.nonlinearity),
             'linear': bool(self.nonlinearity <= NONLINEAR_LIMIT)}
        if self.note:
            d['note'] = self.note
        d.update(self.extra)
        return d


@dataclass(frozen=True)
class Budget:
    """`budget()`'s result; `.as_dict()` is the JSON of `gr-spacetime budget --json`."""

    orbit: Mapping[str, Any]
    sensitivity: Mapping[str, Sensitivity]
    tolerance: Mapping[str, float]
    expected: Mapping[str, Any]
    target_precession_pct: float
    state_source: str
    notes: tuple = ()

    def as_dict(self) -> dict:
        sens = {}
        for k, s in self.sensitivity.items():
            d = s.as_dict()
            d['unit'] = f'relative change per {UNITS[k]}'
            sens[k] = d
        return {'sensitivity': sens,
                'tolerance': {k: (None if math.isinf(v) else float(v))
                              for k, v in self.tolerance.items()},
                'expected': dict(self.expected), 'orbit': dict(self.orbit),
                'state_source': self.state_source,
                'target_precession_pct': float(self.target_precession_pct),
                'notes': list(self.notes)}


def tolerance_for(target_precession_pct: float, precession_rel: float) -> float:
    """|tolerance| = P/100 / |precession change per unit| (inf for a source without effect)."""
    s = abs(float(precession_rel))
    return math.inf if s == 0.0 else float(target_precession_pct) / 100.0 / s


def rss(values) -> float:
    """Root sum of squares."""
    return float(math.sqrt(sum(float(v) ** 2 for v in values)))


def expected_accuracy(sensitivity: Mapping[str, Sensitivity], sigma: CalibrationSigma) -> dict:
    """1σ of the relative precession and period changes from the calibration's independent
    errors (module docstring: each ε's combination of the sensitivities; quadrature sum)."""
    b = sigma.wheel_separation_m

    def s(name, which):
        return getattr(sensitivity[name], which)
    contrib = {}
    for which in ('precession_rel', 'period_rel'):
        sp, wt, cb = s('speed_scale', which), s('wheel_turn_scale', which), \
            s('curvature_bias_per_m', which)
        per_eps = {'wheel_radius_left': (0.5 * sp + wt - cb / b, sigma.wheel_radius_left_rel),
                   'wheel_radius_right': (0.5 * sp + wt + cb / b, sigma.wheel_radius_right_rel),
                   'wheel_separation': (-wt, sigma.wheel_separation_rel),
                   'k_coefficient': (s('k_coefficient_scale', which), sigma.k_coefficient_rel),
                   'membrane_depth': (s('membrane_depth_scale', which), sigma.membrane_depth_rel)}
        for name, (coef, sig) in per_eps.items():
            contrib.setdefault(name, {})[which] = float(coef * sig)
    sl, sr = sigma.wheel_radius_left_rel, sigma.wheel_radius_right_rel
    return {'sigma': sigma.as_dict(),
            'source_sigma': {'speed_scale': 0.5 * math.hypot(sl, sr),
                             'wheel_turn_scale': math.sqrt(sl * sl + sr * sr
                                                           + sigma.wheel_separation_rel ** 2),
                             'curvature_bias_per_m': math.hypot(sl, sr) / b,
                             'k_coefficient_scale': sigma.k_coefficient_rel,
                             'membrane_depth_scale': sigma.membrane_depth_rel},
            'contributions': contrib,
            'precession_rel': rss(c['precession_rel'] for c in contrib.values()),
            'period_rel': rss(c['period_rel'] for c in contrib.values())}


def _central(tables, membrane, r0_m, heading_rad, source, h, state_source, orbits, p0, T0):
    plus = simulate_law(tables, membrane, r0_m, heading_rad, Perturbation(**{source: h}),
                        state_source, orbits=orbits)
    minus = simulate_law(tables, membrane, r0_m, heading_rad, Perturbation(**{source: -h}),
                         state_source, orbits=orbits)
    return ((plus.precession_rad_per_orbit - minus.precession_rad_per_orbit) / (2 * h * p0),
            (plus.radial_period_s - minus.radial_period_s) / (2 * h * T0),
            (plus.periapsis_drift_m_per_orbit - minus.periapsis_drift_m_per_orbit) / (2 * h))


def budget(tables, membrane, r0_m: float, heading_rad: float, state_source: str = 'mocap',
           robot_sigma: CalibrationSigma | None = None,
           target_precession_pct: float = 3.0, imu_rate_hz: float = 50.0,
           noise_sigma_m: float = 1e-3, noise_seeds: int = 8, noise_orbits: int = 3,
           orbits: int = 3, steps: Mapping[str, float] | None = None) -> Budget:
    """The error budget of the orbit from (r0_m, heading_rad) under the law of `tables` on
    `membrane` (a MembraneProfile; None or a flat one: a flat floor). robot_sigma: the
    calibration's 1σ (`calibration_sigma(robot_file, membrane)`; default all assumed).
    noise_seeds = 0 skips the noise row."""
    _check_state_source(state_source)
    _check_start(tables, r0_m, heading_rad)
    if not (isinstance(target_precession_pct, (int, float)) and target_precession_pct > 0):
        raise ValueError(f'target_precession_pct must be > 0, got {target_precession_pct!r}')
    flat = _membrane_parts(membrane)[0] is None
    if state_source == 'tilt' and flat:
        raise ValueError("state_source='tilt' needs a membrane with a slope, got a flat floor")
    steps = {**STEPS, **(steps or {})}
    nominal = simulate_law(tables, membrane, r0_m, heading_rad, state_source=state_source,
                           orbits=orbits)
    p0, T0 = nominal.precession_rad_per_orbit, nominal.radial_period_s
    if not abs(p0) > 1e-6:
        raise BudgetError(f'the planned orbit precesses {p0:.3g} rad/orbit: a relative '
                          f'precession budget is undefined')
    notes = []
    sens: dict[str, Sensitivity] = {}
    for src in DETERMINISTIC:
        h = float(steps[src])
        if flat and src in ('k_coefficient_scale', 'membrane_depth_scale'):
            sens[src] = Sensitivity(0.0, 0.0, h, 0.0, 'flat floor: no membrane turning, '
                                    'sensitivity 0')
            continue
        if flat and src == 'wheel_turn_scale':
            s = sens['turn_scale']
            sens[src] = replace(s, note='flat floor: the wheels carry all of the turning, '
                                'equal to turn_scale')
            continue
        dp, dT, drift = _central(tables, membrane, r0_m, heading_rad, src, h, state_source,
                                 orbits, p0, T0)
        dp2, _dT2, _ = _central(tables, membrane, r0_m, heading_rad, src, h / 2, state_source,
                                orbits, p0, T0)
        nl = abs(dp - dp2) / abs(dp) if dp != 0 else 0.0
        note = ''
        if src == 'membrane_depth_scale':
            note = ("tilt: the slope turns (1+s)x and the tilt radius reads z'(r̂) = (1+s) z'(r)"
                    if state_source == 'tilt' else
                    'mocap: the slope turns (1+s)x; r is measured directly')
        if abs(drift * h) > 1e-5 * (nominal.apoapsis_m - nominal.periapsis_m):
            note = (note + '; ' if note else '') + (
                'secular: the orbit does not close under this error (the periapsis drifts by '
                f'{drift:.3g} m/orbit per {UNITS[src]}); the precession is the mean over '
                f'{orbits} orbits')
        if nl > NONLINEAR_LIMIT:
            notes.append(f'{src}: nonlinear at step {h:g} (h and h/2 differ by {100 * nl:.0f} %)')
        sens[src] = Sensitivity(dp, dT, h, nl, note, {'periapsis_drift_m_per_orbit': drift})
    if noise_seeds > 0:
        runs = noise_runs(tables, membrane, r0_m, heading_rad, noise_sigma_m,
                          range(1, noise_seeds + 1), imu_rate_hz=imu_rate_hz,
                          orbits=noise_orbits)
        (pc, Tc), rest = runs[0], runs[1:]
        dp = np.array([(p - pc) / pc for p, _ in rest])
        dT = np.array([(T - Tc) / Tc for _, T in rest])
        rms_p, rms_T = float(np.sqrt(np.mean(dp ** 2))), float(np.sqrt(np.mean(dT ** 2)))
        label = 'tilt estimate' if state_source == 'tilt' else \
            "mocap radius noise (the row is the tilt estimate's; mocap: same model)"
        sens['tilt_noise'] = Sensitivity(
            rms_p / noise_sigma_m, rms_T / noise_sigma_m, noise_sigma_m, 0.0,
            f'{label}: rms over {noise_seeds} seeds of the mean over {noise_orbits} orbits, '
            f'white r̂ noise at {imu_rate_hz:g} Hz, per metre of σ_r',
            {'sigma_m': noise_sigma_m, 'imu_rate_hz': float(imu_rate_hz),
             'seeds': int(noise_seeds), 'orbits': int(noise_orbits),
             'precession_rel_rms': rms_p, 'period_rel_rms': rms_T,
             'precession_rel_mean': float(np.mean(dp)), 'period_rel_mean': float(np.mean(dT))})
    tol = {k: tolerance_for(target_precession_pct, s.precession_rel) for k, s in sens.items()}
    sigma = robot_sigma if robot_sigma is not None else CalibrationSigma()
    if flat:
        sigma = replace(sigma, k_coefficient_rel=0.0, membrane_depth_rel=0.0,
                        origin={**sigma.origin, 'k_coefficient_rel': 'flat floor',
                                'membrane_depth_rel': 'flat floor'})
    expected = expected_accuracy(sens, sigma)
    orbit = {'r0_m': float(r0_m), 'heading_deg': math.degrees(heading_rad),
             'precession_rad_per_orbit': p0, 'radial_period_s': T0,
             'periapsis_m': nominal.periapsis_m, 'apoapsis_m': nominal.apoapsis_m,
             'orbits_simulated': nominal.n_orbits, 'spacetime': tables.name,
             'membrane': getattr(membrane, 'name', 'flat_floor') if membrane is not None
             else 'flat_floor'}
    return Budget(orbit, sens, tol, expected, float(target_precession_pct), state_source,
                  tuple(notes))
