"""Off-diagonal metrics (paper section "non-diagonal metric", Methods D): slow-rotation Kerr.

Metric (2+1, equatorial, Lense–Thirring slow rotation on either Schwarzschild form)::

    ds² = −α²(r) dt² + 2 g_tφ(r) dt dφ + Φ²(r) (dr² + r² dφ²),   g_tφ = −r_s a / r

with α², Φ² from `metrics.make_metric(base, r_s_m=...)` and a = J/(M c) the spin length [m]
(a = χ r_s / 2, χ = dimensionless spin); O(a²) terms of Kerr are dropped (slow rotation), and
a > 0 means the hole turns counter-clockwise (φ increasing, prograde = sin θ > 0).

**Matching** the vehicle law a_n = k(r) (sin θ + δ(r)), speed v(r) (eqs. offDiag1/2, with v'):
timelike geodesics of energy E, as curves in the plane, are the geodesics of the Jacobi–Randers
metric (Maupertuis with the mass shell g^{μν} p_μ p_ν = −1, p_t = −E)

    F = n(r) sqrt(dr² + (1 + ε) r² dφ²) + b_φ(r) dφ,
    n² = (E²/α² − 1) Φ²,   b_φ = E g_tφ / α²,   ε = g_tφ² / (α² Φ² r²),

whose signed path curvature is κ = −(ln n)' sin θ − B/n + O(ε), B = b_φ'/r: a heading-even
"gravitomagnetic" term the symmetric law a = k sin θ cannot give, and exactly what δ supplies.
With V = v² = α²(E² − α²)/(E² Φ²) (the diagonal closed form) the vehicle's path curvature
κ = (k/v²)(sin θ + δ) matches it for

    k = −V (ln n)'          (the diagonal closed form, unchanged by the rotation)
    δ = B / (n (ln n)')      (dimensionless, O(a)).

**Exactness** (stated precisely, measured by `match_residuals`):

* paths: exact except for the O(a²) anisotropy ε of the Jacobi metric; the relative curvature
  residual is O(ε) (measured 2–4 ε: 3e-6 at r = 0.05 m, 2e-7 at 0.1 m for r_s = 3.1 mm,
  χ = 0.5). Periapsis precession, a property of the path, is reproduced to that order (vehicle
  vs geodesic vs quadrature agree to ~1e-7 relative at A ≈ 0.3 m). With a = 0 it is the
  diagonal program and the match is exact (residual at round-off).
* timing: not exact, at first order in a. The geodesic's coordinate speed depends on its
  heading, 1/v_g = 1/v(r) · sqrt(1 + ε sin²θ) + g_tφ sin θ / (α² r), while the vehicle's speed
  v(r) cannot; the relative speed residual is |g_tφ| v / (α² r) at most (~1e-4), so radial
  periods differ at that level while the orbit shapes agree.

Chirality: prograde and retrograde orbits precess differently; in the weak field the difference
is the Lense–Thirring term, Δφ_retro − Δφ_pro ≈ 16 π a sqrt(M) / ℓ^{3/2}, M = r_s/2.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import warnings

import numpy as np
from scipy.integrate import IntegrationWarning, quad, solve_ivp
from scipy.optimize import brentq

from .metrics import make_metric
from .programming import program_metric

BASE_FORMS = ('schwarzschild_paper', 'schwarzschild_isotropic')


class OffDiagonalError(ValueError):
    """Bad off-diagonal metric constants, or a point outside the programmable region."""


def _out(a):
    return float(a) if np.ndim(a) == 0 else a


@dataclass(frozen=True)
class SlowKerrEquatorial:
    """Equatorial slow-rotation Kerr with g_tφ = −r_s a / r on a Schwarzschild base form."""

    r_s_m: float = 0.0031
    a_m: float = 0.000775
    base: str = 'schwarzschild_paper'

    kind = 'kerr_slow_equatorial'

    def __post_init__(self):
        if not (math.isfinite(self.r_s_m) and self.r_s_m > 0):
            raise OffDiagonalError(f'r_s_m must be > 0, got {self.r_s_m}')
        if not (math.isfinite(self.a_m) and abs(self.a_m) <= self.r_s_m / 2):
            raise OffDiagonalError(f'a_m must satisfy |a_m| <= r_s_m/2 = {self.r_s_m / 2}, '
                                   f'got {self.a_m}')
        if self.base not in BASE_FORMS:
            raise OffDiagonalError(f'base must be one of {BASE_FORMS}, got {self.base!r}')
        object.__setattr__(self, '_m', make_metric(self.base, r_s_m=self.r_s_m))

    @property
    def spin(self) -> float:
        """χ = a / M, M = r_s / 2."""
        return 2.0 * self.a_m / self.r_s_m

    def constants(self) -> dict:
        return {'r_s_m': self.r_s_m, 'a_m': self.a_m, 'base': self.base}

    # metric components ------------------------------------------------------------------
    def alpha2(self, r):
        return self._m.alpha2(r)

    def dalpha2_dr(self, r):
        return self._m.dalpha2_dr(r)

    def phi2(self, r):
        return self._m.phi2(r)

    def dphi2_dr(self, r):
        return self._m.dphi2_dr(r)

    def g_tphi(self, r):
        """g_tφ = −r_s a / r [m] (slow-rotation Kerr, equatorial)."""
        return _out(-self.r_s_m * self.a_m / np.asarray(r, dtype=float))

    def dg_tphi_dr(self, r):
        return _out(self.r_s_m * self.a_m / np.asarray(r, dtype=float) ** 2)

    def block(self, r):
        """(t, φ) block G = [[g_tt, g_tφ], [g_tφ, g_φφ]] and dG/dr, shape (..., 2, 2)."""
        r = np.asarray(r, dtype=float)
        gtt, dgtt = -np.asarray(self.alpha2(r)), -np.asarray(self.dalpha2_dr(r))
        w, dw = np.asarray(self.g_tphi(r)), np.asarray(self.dg_tphi_dr(r))
        p2, dp2 = np.asarray(self.phi2(r)), np.asarray(self.dphi2_dr(r))
        gpp, dgpp = p2 * r ** 2, dp2 * r ** 2 + 2 * p2 * r
        g = np.stack([np.stack([gtt, w], -1), np.stack([w, gpp], -1)], -2)
        dg = np.stack([np.stack([dgtt, dw], -1), np.stack([dw, dgpp], -1)], -2)
        return g, dg


def make_offdiagonal(kind: str, **constants) -> SlowKerrEquatorial:
    if kind != 'kerr_slow_equatorial':
        raise OffDiagonalError(f'off-diagonal kind must be kerr_slow_equatorial, got {kind!r}')
    return SlowKerrEquatorial(**constants)


# --------------------------------------------------------------------------------------------
# The vehicle program: v(r), k(r), δ(r)
# --------------------------------------------------------------------------------------------
def energy_for(metric: SlowKerrEquatorial, r0_m: float, v0_mps: float) -> float:
    """E from v(r0) = v0 with V = α²(E² − α²)/(E² Φ²)  ⇒  E² = α² / (1 − v0² Φ²/α²)."""
    a2, p2 = metric.alpha2(r0_m), metric.phi2(r0_m)
    den = 1.0 - v0_mps ** 2 * p2 / a2
    if not (a2 > 0 and den > 0):
        raise OffDiagonalError(f'v0_mps={v0_mps} at r0_m={r0_m} is not realizable '
                               f'(needs α² > 0 and v0² < α²/Φ² = {a2 / p2:.6g})')
    return math.sqrt(a2 / den)


@dataclass(frozen=True)
class OffDiagonalProgram:
    """v(r), k(r), δ(r) of the vehicle law a_n = k (sin θ + δ) for one energy E."""

    metric: SlowKerrEquatorial
    energy: float

    def _parts(self, r):
        r = np.asarray(r, dtype=float)
        m, e2 = self.metric, self.energy ** 2
        a2, da2 = np.asarray(m.alpha2(r)), np.asarray(m.dalpha2_dr(r))
        p2, dp2 = np.asarray(m.phi2(r)), np.asarray(m.dphi2_dr(r))
        if np.any(~(a2 > 0)) or np.any(~(a2 < e2)):
            i = int(np.flatnonzero(~((a2 > 0) & (a2 < e2)))[0]) if r.ndim else 0
            raise OffDiagonalError(f'r={np.ravel(r)[i]:.6g} m outside the programmable region '
                                   f'(needs 0 < α² < E²): V would be <= 0')
        V = a2 * (e2 - a2) / (e2 * p2)
        n = np.sqrt((e2 / a2 - 1.0) * p2)
        dlnn = 0.5 * (-da2 / (e2 - a2) + dp2 / p2 - da2 / a2)
        w, dw = np.asarray(m.g_tphi(r)), np.asarray(m.dg_tphi_dr(r))
        db = self.energy * (dw / a2 - w * da2 / a2 ** 2)          # b_φ' , b_φ = E g_tφ / α²
        B = db / r
        return V, n, dlnn, B, a2, p2, w

    def V(self, r):
        return _out(self._parts(r)[0])

    def v_mps(self, r):
        return _out(np.sqrt(self._parts(r)[0]))

    def dv_dr_per_s(self, r):
        """v' = V'/(2v), V' = [(α²)'(E² − 2α²) Φ² − α²(E² − α²)(Φ²)'] / (E² Φ⁴) [1/s]."""
        return _out(self.law(r)[1])

    def law(self, r):
        """(v, v', k, δ) at r in one evaluation (what the vehicle's controller needs)."""
        V, n, dlnn, B, a2, p2, _w = self._parts(r)
        m, e2 = self.metric, self.energy ** 2
        da2, dp2 = np.asarray(m.dalpha2_dr(r)), np.asarray(m.dphi2_dr(r))
        dV = (da2 * (e2 - 2 * a2) * p2 - a2 * (e2 - a2) * dp2) / (e2 * p2 ** 2)
        v = np.sqrt(V)
        return _out(v), _out(dV / (2 * v)), _out(-V * dlnn), _out(B / (n * dlnn))

    def k_mps2(self, r):
        """k = −V (ln n)' [m/s²] (equals the diagonal closed form ((α²)' − (Φ²)' V)/(2Φ²))."""
        V, _, dlnn, *_ = self._parts(r)
        return _out(-V * dlnn)

    def delta(self, r):
        """δ = B / (n (ln n)') (dimensionless): the heading-even part of the turning."""
        _, n, dlnn, B, *_ = self._parts(r)
        return _out(B / (n * dlnn))

    def anisotropy(self, r):
        """ε = g_tφ²/(α² Φ² r²): the O(a²) part the vehicle law cannot represent."""
        *_, a2, p2, w = self._parts(r)
        return _out(w ** 2 / (a2 * p2 * np.asarray(r, float) ** 2))

    def geodesic_speed(self, r, heading_rad):
        """Coordinate speed of the energy-E geodesic at r heading θ (Jacobi–Randers timing)."""
        V, n, dlnn, B, a2, p2, w = self._parts(r)
        eps = w ** 2 / (a2 * p2 * np.asarray(r, float) ** 2)
        s = np.sin(heading_rad)
        return _out(1.0 / (np.sqrt(1.0 + eps * s ** 2) / np.sqrt(V) + w * s / (a2 * r)))


def program_of_params(p, kind: str = 'kerr_slow_equatorial') -> 'OffDiagonalProgram':
    """The program a spacetime file's flat parameters define: its `spacetime.metric.*`
    constants (all but `kind`) and its `spacetime.energy`."""
    constants = {k[len('spacetime.metric.'):]: v for k, v in p.items()
                 if k.startswith('spacetime.metric.') and k != 'spacetime.metric.kind'}
    return OffDiagonalProgram(make_offdiagonal(kind, **constants), float(p['spacetime.energy']))


def program_offdiagonal(metric: SlowKerrEquatorial, r0_m: float, v0_mps: float
                        ) -> OffDiagonalProgram:
    return OffDiagonalProgram(metric, energy_for(metric, r0_m, v0_mps))


def match_residuals(program: OffDiagonalProgram, r_m, n_headings: int = 73) -> dict:
    """Largest residuals of the vehicle law against the geodesics over r_m and all headings.

    `curvature_rel`: max |κ_vehicle − κ_geodesic| / max|κ_geodesic| (paths);
    `speed_rel`: max |v(r)/v_g(r, θ) − 1| (timing along the path).
    """
    r = np.asarray(r_m, dtype=float)
    th = np.linspace(-np.pi, np.pi, n_headings)
    R, TH = np.meshgrid(r, th, indexing='ij')
    V, _, dlnn, *_ = program._parts(R)
    kg = _geodesic_curvature(program, R, TH)        # from the geodesic equations themselves
    kv = -dlnn * (np.sin(TH) + program.delta(R))
    speed = np.abs(np.sqrt(V) / _geodesic_speed_from_metric(program, R, TH) - 1.0)
    return {'curvature_rel': float(np.max(np.abs(kv - kg)) / np.max(np.abs(kg))),
            'speed_rel': float(np.max(speed))}


def _geodesic_curvature(program: OffDiagonalProgram, r, th):
    """Signed path curvature of the geodesic through (r, 0) heading θ, from the Hamiltonian.

    Independent of the Jacobi–Randers derivation: uses the geodesic equations (Hamiltonian
    form, `geodesic_rhs`) at the start of the energy-E geodesic and κ = (ẋ ÿ − ẏ ẍ)/|ẋ|³.
    """
    r = np.asarray(r, dtype=float)
    th = np.asarray(th, dtype=float)
    out = np.empty(r.shape)
    for idx in np.ndindex(r.shape):
        s0 = geodesic_initial_state(program, float(r[idx]), float(th[idx]))
        rhs = geodesic_rhs(program.metric, program.energy, s0[4])
        d = rhs(0.0, s0[:4])
        rr = s0[1]
        r_dot, phi_dot = d[1], d[2]
        # second derivatives w.r.t. λ by differentiating along the flow (finite step)
        hstep = 1e-5 * rr / max(abs(r_dot) + abs(rr * phi_dot), 1e-300)
        dd = (rhs(0.0, s0[:4] + hstep * d) - rhs(0.0, s0[:4] - hstep * d)) / (2 * hstep)
        # coordinates in time: x' = dx/dt; compute polar → Cartesian velocity and acceleration
        phi = s0[2]
        x_l = np.array([r_dot * np.cos(phi) - rr * phi_dot * np.sin(phi),
                        r_dot * np.sin(phi) + rr * phi_dot * np.cos(phi)])
        rd2, phid2 = dd[1], dd[2]
        x_ll = np.array([
            rd2 * np.cos(phi) - 2 * r_dot * phi_dot * np.sin(phi)
            - rr * phid2 * np.sin(phi) - rr * phi_dot ** 2 * np.cos(phi),
            rd2 * np.sin(phi) + 2 * r_dot * phi_dot * np.cos(phi)
            + rr * phid2 * np.cos(phi) - rr * phi_dot ** 2 * np.sin(phi)])
        out[idx] = (x_l[0] * x_ll[1] - x_l[1] * x_ll[0]) / np.hypot(*x_l) ** 3
    return out


def _geodesic_speed_from_metric(program, r, th):
    """Coordinate speed of the energy-E geodesic from its initial state (mass shell + E)."""
    out = np.empty(np.shape(r))
    for idx in np.ndindex(out.shape):
        rr, tt = float(r[idx]), float(th[idx])
        st = geodesic_initial_state(program, rr, tt)
        g, _ = program.metric.block(rr)
        ut = np.linalg.solve(g, np.array([-program.energy, st[4]]))[0]
        out[idx] = math.hypot(st[3] / program.metric.phi2(rr) / ut,
                              rr * np.linalg.solve(g, np.array([-program.energy, st[4]]))[1] / ut)
    return out


# --------------------------------------------------------------------------------------------
# Geodesics of the off-diagonal metric (independent of the vehicle law)
# --------------------------------------------------------------------------------------------
def geodesic_rhs(metric: SlowKerrEquatorial, energy: float, ang_mom: float):
    """Hamiltonian geodesic flow in affine λ, state (t, r, φ, p_r); p_t = −E, p_φ = L fixed.

    H = ½ g^{μν} p_μ p_ν;  (ṫ, φ̇) = G⁻¹ (p_t, p_φ),  ṙ = p_r / g_rr,
    ṗ_r = −∂_r H = ½ uᵀ G' u + ½ (g_rr'/g_rr²) p_r²,  u = (ṫ, φ̇).
    """
    p = np.array([-energy, ang_mom])

    def fun(lam, s):
        r = s[1]
        g, dg = metric.block(r)
        u = np.linalg.solve(g, p)
        grr, dgrr = metric.phi2(r), metric.dphi2_dr(r)
        pr = s[3]
        return np.array([u[0], pr / grr, u[1], 0.5 * u @ dg @ u + 0.5 * dgrr / grr ** 2 * pr ** 2])

    return fun


def geodesic_initial_state(program: OffDiagonalProgram, r0_m: float, heading_rad: float
                           ) -> np.ndarray:
    """(t, r, φ, p_r, L) of the energy-E geodesic leaving (r0, 0) at heading θ (from the metric).

    The coordinate velocity (dr/dt, r dφ/dt) = s (cos θ, sin θ); s solves E(s) = E where
    u^t = (−(g_tt + 2 g_tφ φ̇ + g_rr ṙ² + g_φφ φ̇²))^{-1/2} and E = −u^t (g_tt + g_tφ φ̇).
    """
    m = program.metric
    g, _ = m.block(r0_m)
    grr = m.phi2(r0_m)
    c, sn = math.cos(heading_rad), math.sin(heading_rad)

    def parts(spd):
        rd, phid = spd * c, spd * sn / r0_m
        norm = -(g[0, 0] + 2 * g[0, 1] * phid + grr * rd ** 2 + g[1, 1] * phid ** 2)
        if not norm > 0:                       # at or beyond the light cone
            return rd, phid, math.inf, math.inf
        ut = 1.0 / math.sqrt(norm)
        return rd, phid, ut, -ut * (g[0, 0] + g[0, 1] * phid)

    v_guess = math.sqrt(program.V(r0_m))

    def miss(spd):
        return parts(spd)[3] - program.energy

    spd = brentq(miss, 0.5 * v_guess, 1.5 * v_guess, xtol=1e-15, rtol=1e-15)
    rd, phid, ut, _ = parts(spd)
    ang_mom = ut * (g[0, 1] + g[1, 1] * phid)
    return np.array([0.0, r0_m, 0.0, grr * ut * rd, ang_mom])


# --------------------------------------------------------------------------------------------
# Orbits: vehicle vs geodesic, precession by quadrature, chirality
# --------------------------------------------------------------------------------------------
def vehicle_rhs(program: OffDiagonalProgram):
    """Vehicle law in Cartesian state (x, y, vx, vy), time t (eqs. offDiag1/2 with v'(r)).

    a = v'(r) ṙ v̂ + k(r) (sin θ + δ(r)) J v̂,  J v̂ = (−v̂_y, v̂_x),  sin θ = (r̂ × v̂)_z.
    """
    def fun(t, s):
        x, y, vx, vy = s
        r = math.hypot(x, y)
        spd = math.hypot(vx, vy)
        ux, uy = vx / spd, vy / spd
        rdot = (x * vx + y * vy) / r
        sin_th = (x * uy - y * ux) / r
        _v, dv, k, delta = program.law(r)
        an = k * (sin_th + delta)
        at = dv * rdot
        return np.array([vx, vy, at * ux - an * uy, at * uy + an * ux])

    return fun


def _per_phi(fun, phidot):
    def g(phi, s):
        d = fun(phi, s)
        return d / phidot(s, d)
    return g


def orbit_by_phi(program: OffDiagonalProgram, r0_m: float, heading_rad: float, orbits: float,
                 n_samples: int = 2000, rtol: float = 1e-11, model: str = 'vehicle') -> dict:
    """Integrate the vehicle or the geodesic with |φ| as the independent variable.

    Returns phi (unwrapped, |φ| increasing), r, t and the precession per orbit (mean) from the
    periapses (dr/dφ = 0, r minimal) — a path property both models should share.
    """
    sign = 1.0 if math.sin(heading_rad) >= 0 else -1.0
    span = 2.0 * np.pi * orbits
    grid = np.linspace(0.0, span, n_samples)
    if model == 'vehicle':
        v0 = program.v_mps(r0_m)
        s0 = np.array([r0_m, 0.0, v0 * math.cos(heading_rad), v0 * math.sin(heading_rad), 0.0])
        base = vehicle_rhs(program)

        def fun(p, s):
            d = base(0.0, s[:4])
            phidot = (s[0] * s[3] - s[1] * s[2]) / (s[0] ** 2 + s[1] ** 2)
            return np.r_[d, 1.0] / (sign * phidot)

        def r_of(s):
            return np.hypot(s[0], s[1])

        def rphi(p, s):
            x, y, vx, vy = s[:4]
            return (x * vx + y * vy)          # ∝ dr/dφ (sign-fixed)
    elif model == 'geodesic':
        st = geodesic_initial_state(program, r0_m, heading_rad)
        base = geodesic_rhs(program.metric, program.energy, st[4])
        s0 = np.array([st[1], st[3], st[0]])      # r, p_r, t

        def fun(p, s):
            d = base(0.0, np.array([s[2], s[0], 0.0, s[1]]))
            return np.array([d[1], d[3], d[0]]) / (sign * d[2])

        def r_of(s):
            return s[0]

        def rphi(p, s):
            return s[1]
    else:
        raise ValueError(f"model must be 'vehicle' or 'geodesic', got {model!r}")
    rphi.direction = 1.0
    sol = solve_ivp(fun, (0.0, span), s0, method='DOP853', rtol=rtol, atol=1e-13,
                    t_eval=grid, events=rphi, dense_output=True)
    if not sol.success:
        raise RuntimeError(sol.message)
    peri = sol.t_events[0]
    peri = peri[peri > 1e-9]
    prec = np.diff(peri) - 2.0 * np.pi if peri.size >= 2 else np.array([])
    r = r_of(sol.y)
    t = sol.y[-1] if model == 'vehicle' else sol.y[2]
    return {'phi_rad': sign * sol.t, 'r_m': r, 't_s': t, 'periapsis_phi_rad': sign * peri,
            'precession_rad_per_orbit': float(np.mean(prec)) if prec.size else float('nan'),
            'precession_each_rad': prec, 'r_min_m': float(np.min(r)),
            'r_max_m': float(np.max(r))}


def precession_quadrature(program: OffDiagonalProgram, r0_m: float, heading_rad: float) -> dict:
    """Exact periapsis precession per orbit of the geodesic: 2 ∫ (dφ/dr) dr − 2π.

    dφ/dr = u^φ / (p_r/g_rr) with p_r² = g_rr (−1 − (G⁻¹ p)·p) the radial mass shell;
    the turning points are the roots of p_r² = 0 bracketing r0.
    """
    st = geodesic_initial_state(program, r0_m, heading_rad)
    m, p = program.metric, np.array([-program.energy, st[4]])

    def pr2(r):
        g, _ = m.block(r)
        return m.phi2(r) * (-1.0 - p @ np.linalg.solve(g, p))

    def root(lo, hi):
        return brentq(pr2, lo, hi, xtol=1e-15, rtol=1e-15)

    r_grid = np.geomspace(max(3 * m.r_s_m, 1e-4), 50.0, 4000)
    vals = np.array([pr2(r) for r in r_grid])
    i0 = int(np.searchsorted(r_grid, r0_m))
    lo_i = max(i for i in range(i0) if vals[i] < 0) if np.any(vals[:i0] < 0) else None
    hi_i = min(i for i in range(i0, vals.size) if vals[i] < 0) if np.any(vals[i0:] < 0) else None
    if lo_i is None or hi_i is None:
        raise OffDiagonalError('orbit is not bound (no turning points around r0)')
    r1 = root(r_grid[lo_i], r_grid[lo_i + 1])
    r2 = root(r_grid[hi_i - 1], r_grid[hi_i])

    def integrand(psi):
        r = 0.5 * (r1 + r2) - 0.5 * (r2 - r1) * math.cos(psi)
        g, _ = m.block(r)
        u = np.linalg.solve(g, p)
        q = pr2(r) / ((r - r1) * (r2 - r))            # regular at the turning points
        return u[1] * m.phi2(r) / math.sqrt(max(q, 1e-300))

    with warnings.catch_warnings():          # quad flags round-off at its 1e-13 target
        warnings.simplefilter('ignore', IntegrationWarning)
        val, _ = quad(integrand, 0.0, np.pi, epsabs=1e-14, epsrel=1e-13, limit=200)
    sign = 1.0 if st[4] >= 0 else -1.0
    a_m, e = 0.5 * (r1 + r2), (r2 - r1) / (r2 + r1)
    return {'precession_rad_per_orbit': sign * (2.0 * val) - 2.0 * np.pi,
            'r_min_m': r1, 'r_max_m': r2, 'semi_major_axis_m': a_m, 'eccentricity': e,
            'latus_rectum_m': a_m * (1 - e ** 2)}


def lense_thirring_split(metric: SlowKerrEquatorial, latus_rectum_m: float) -> float:
    """Weak-field Δφ_retro − Δφ_pro ≈ 16 π a sqrt(M) / ℓ^{3/2} (M = r_s/2) [rad/orbit]."""
    return 16.0 * np.pi * metric.a_m * math.sqrt(metric.r_s_m / 2) / latus_rectum_m ** 1.5


# --------------------------------------------------------------------------------------------
# Tables for a spacetime parameter file (P1's spacetime_file format + spacetime.delta_table)
# --------------------------------------------------------------------------------------------
def offdiagonal_tables(r_s_m: float = 0.0031, a_m: float = 0.000775,
                       base: str = 'schwarzschild_paper', r0_m: float = 0.05,
                       v0_mps: float = 0.225, r_min_m: float | None = None,
                       r_max_m: float = 1.2, n: int = 1200) -> dict:
    """Dotted parameters of an off-diagonal spacetime file (tables + `spacetime.delta_table`).

    The r grid is geometric (dense near the hole), n points; the controller drives
    a_n = k(r) (sin θ + δ(r)) with the same not-a-knot cubic spline as v and k.
    """
    metric = SlowKerrEquatorial(r_s_m, a_m, base)
    prog = program_offdiagonal(metric, r0_m, v0_mps)
    # realizable interval of the diagonal part (same E, V, k): P1's scan, then a 0.1 % margin
    diag = program_metric(metric._m, r0_m, v0_mps)
    lo = max(r_min_m if r_min_m is not None else 1.5 * r_s_m, diag.r_min_m * (1 + 1e-3))
    hi = min(r_max_m, diag.r_max_m * (1 - 1e-3))
    r = np.geomspace(lo, hi, n)
    eps = prog.anisotropy(r)
    res = match_residuals(prog, np.geomspace(max(lo, 2 * r_s_m), hi, 6))
    return {
        'spacetime.name': 'kerr_slow_equatorial',
        'spacetime.description': (
            f'Equatorial slow-rotation Kerr (Lense-Thirring g_tphi = -r_s a/r) on the {base} '
            f'form, r_s = {r_s_m} m, a = {a_m} m (spin {metric.spin:g}); vehicle law '
            'a_n = k (sin theta + delta): paths exact to O(a^2), timing residual O(a)'),
        'spacetime.metric.kind': 'kerr_slow_equatorial',
        'spacetime.metric.base': base,
        'spacetime.metric.r_s_m': r_s_m,
        'spacetime.metric.a_m': a_m,
        'spacetime.r0_m': r0_m,
        'spacetime.v0_mps': v0_mps,
        'spacetime.energy': prog.energy,
        'spacetime.r_s_m': r_s_m,
        'spacetime.r_min_m': float(r[0]),
        'spacetime.r_max_m': float(r[-1]),
        'spacetime.match.anisotropy_max': float(np.max(eps)),
        'spacetime.match.curvature_residual_rel': res['curvature_rel'],
        'spacetime.match.speed_residual_rel': res['speed_rel'],
        'spacetime.r_table_m': r.tolist(),
        'spacetime.v_table_mps': np.asarray(prog.v_mps(r)).tolist(),
        'spacetime.k_table_mps2': np.asarray(prog.k_mps2(r)).tolist(),
        'spacetime.delta_table': np.asarray(prog.delta(r)).tolist(),
    }
