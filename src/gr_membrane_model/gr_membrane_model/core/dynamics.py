"""Equations of motion in solve_ivp's vocabulary: the vehicle, the geodesic, the passive marble.

All states are Cartesian in the membrane frame (origin at the centre), so trajectories through
r = 0 need no special care. θ convention (the paper's): the angle from the outward radial
direction to the velocity, counter-clockwise positive; every run starts at (r₀, 0), so the
initial velocity direction is ψ₀ = θ₀ measured from the x axis.

* Vehicle (Eqs. reformulate1/2 with a = k sin θ; Methods E with v(r)): state (x, y, ψ), ψ the
  velocity direction. ẋ = v(r) cos ψ, ẏ = v(r) sin ψ, ψ̇ = a_n/v = k(r) sin θ / v(r),
  sin θ = (x sin ψ − y cos ψ)/r. The speed is v(r) by construction (a_t = v' ṙ exactly), and
  in polar form this is Methods E: r̈ − r φ̇² = (v'/v + k/v²) ṙ² − k,
  r φ̈ + 2 ṙ φ̇ = (v'/v + k/v²) r ṙ φ̇.
* Geodesic of a metric (Eqs. geo1–geo3, Ψ = 1 projection, independent of the vehicle law):
  affine parameter λ, state (t, x, y, ṫ, ẋ, ẏ) with ds² = −α² dt² + Φ² (dx² + dy²):
  ẗ = −(α²)' ṙ ṫ/α²,  ẍᵢ = −(α²)' x̂ᵢ ṫ²/(2Φ²) − 2 (ln Φ)' ṙ uᵢ + (ln Φ)' |u|² x̂ᵢ.
  E = α² ṫ and L = Φ² (x ẏ − y ẋ) are conserved.
* With Ψ (opt-in, `psi=True` / `membrane=`): the geodesic of the full Eq. metrics
  ds² = −α² dt² + Φ² (Ψ² dr² + r² dφ²) in the same Cartesian state (`geodesic_rhs_psi`: the
  spatial metric is Φ² (δ + ∇z ∇z), smooth through r = 0), and the vehicle on the surface z(r)
  (`membrane_vehicle_rhs`: Eqs. reformulate1/2 with surface speed v and surface heading θ).
  The default stays the Ψ = 1 projection: tables programmed with Eqs. prog1/2 (Ψ = 1) drive a
  vehicle on flat ground, which follows exactly that projection.
* Marble (Eqs. passive1/2): rolling sphere (factor 5/7) with Coulomb rolling friction μ g.

Events (callables with `.terminal`/`.direction`): `periapsis_event`, `capture_event`,
`edge_event`; the simulate_* functions add them from keyword arguments.
"""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
import math
from typing import Any, Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from .metrics import Metric
from .programming import closed_form_V, k_from_V, Program

# ------------------------------------------------------------------ results


@dataclass
class OrbitResult:
    """What a simulate_* call returns (solve_ivp's OdeResult, plus the trajectory in SI)."""

    t: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    status: int
    message: str
    success: bool
    model: str
    t_events: list = field(default_factory=list)
    y_events: list = field(default_factory=list)
    event_names: list = field(default_factory=list)
    v_mps: np.ndarray | None = None
    sol: Any = None
    nfev: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def r_m(self) -> np.ndarray:
        return np.hypot(self.x_m, self.y_m)

    @property
    def phi_rad(self) -> np.ndarray:
        """Unwrapped polar angle."""
        return np.unwrap(np.arctan2(self.y_m, self.x_m))

    def events(self, name: str) -> np.ndarray:
        """Times of the named event (e.g. 'periapsis', 'capture', 'edge')."""
        return np.asarray(self.t_events[self.event_names.index(name)]) \
            if name in self.event_names else np.empty(0)

    @property
    def captured(self) -> bool:
        return self.events('capture').size > 0

    @property
    def terminated_by(self) -> str | None:
        """Name of the terminal event that stopped the run, or None."""
        return self.extra.get('terminated_by')


def _event(fn: Callable, name: str, terminal, direction: float) -> Callable:
    fn.terminal = terminal
    fn.direction = direction
    fn.__name__ = name
    return fn


def periapsis_event(rdot_index: Callable[[np.ndarray], float], terminal=False) -> Callable:
    """ṙ crosses 0 from below (a periapsis); `rdot_index(y)` returns x·ẋ + y·ẏ (∝ ṙ)."""
    return _event(lambda t, y: rdot_index(y), 'periapsis', terminal, 1.0)


def capture_event(r_capture_m: float, terminal=True) -> Callable:
    """r falls to r_capture_m (the vehicle is captured)."""
    return _event(lambda t, y: math.hypot(y[0], y[1]) - r_capture_m if len(y) <= 4 else
                  math.hypot(y[1], y[2]) - r_capture_m, 'capture', terminal, -1.0)


def edge_event(r_edge_m: float, terminal=True) -> Callable:
    """r reaches the membrane edge (or the end of the tables)."""
    return _event(lambda t, y: math.hypot(y[0], y[1]) - r_edge_m if len(y) <= 4 else
                  math.hypot(y[1], y[2]) - r_edge_m, 'edge', terminal, 1.0)


def _finish(sol, model: str, names: list, x, y, t, v=None, extra=None) -> OrbitResult:
    extra = dict(extra or {})
    if sol.status == 1:
        for name, te in zip(names, sol.t_events):
            fn_terminal = extra.get('_terminal', {}).get(name)
            if fn_terminal and len(te) >= fn_terminal:
                extra['terminated_by'] = name
    extra.pop('_terminal', None)
    return OrbitResult(t=t, x_m=x, y_m=y, status=sol.status, message=sol.message,
                       success=bool(sol.success), model=model, t_events=list(sol.t_events or []),
                       y_events=list(sol.y_events or []), event_names=names, v_mps=v,
                       sol=sol.sol, nfev=sol.nfev, extra=extra)


def _terminal_count(ev) -> int:
    t = getattr(ev, 'terminal', False)
    return 0 if not t else (1 if t is True else int(t))


# ------------------------------------------------------------------ the vehicle


def speed_and_turning(source) -> tuple[Callable, Callable, float, float]:
    """(v(r), k(r), r_min, r_max) as fast numpy callables from a Program or SpacetimeTables."""
    if isinstance(source, Program):
        metric, energy = source.metric, source.energy

        def v(r):
            return np.sqrt(closed_form_V(metric, energy, r))

        def k(r):
            return k_from_V(metric, r, closed_form_V(metric, energy, r))
        return v, k, source.r_min_m, source.r_max_m
    if hasattr(source, '_v') and hasattr(source, '_k'):        # SpacetimeTables
        return source._v, source._k, source.r_min_m, source.r_max_m
    if hasattr(source, 'v_mps') and hasattr(source, 'k_mps2'):
        return source.v_mps, source.k_mps2, float(source.r_min_m), float(source.r_max_m)
    raise TypeError(f'expected a Program or SpacetimeTables, got {type(source).__name__}')


def _scalar_spline(spline) -> Callable[[float], float]:
    """Pure-float evaluation of a scipy CubicSpline (same coefficients, ~10x less overhead)."""
    x = spline.x.tolist()
    c = spline.c.T.tolist()                 # per interval: (c3, c2, c1, c0)
    last = len(x) - 2

    def f(r):
        i = min(max(bisect_right(x, r) - 1, 0), last)
        h = r - x[i]
        c3, c2, c1, c0 = c[i]
        return ((c3 * h + c2) * h + c1) * h + c0
    return f


def scalar_speed_and_turning(source) -> Callable[[float], tuple[float, float, float]]:
    """vkd(r) -> (v, k, δ) on one float radius (δ = 0 unless off-diagonal tables)."""
    if isinstance(source, Program):
        metric, energy = source.metric, source.energy
        parts, e2 = metric.parts, energy ** 2
        exact_deficit = type(metric).alpha2_deficit is not Metric.alpha2_deficit

        def vkd(r):
            a2, da2, p2, dp2 = parts(r)
            deficit = float(metric.alpha2_deficit(r, energy)) if exact_deficit else 1.0 - a2 / e2
            V = a2 / p2 * deficit                        # closed form of Eqs. prog1/2
            return math.sqrt(V), (da2 - dp2 * V) / (2.0 * p2), 0.0
        return vkd
    if hasattr(source, 'scalar_functions'):                  # SpacetimeTables: its interpolant
        fv, fk, fd = source.scalar_functions()
        if fd is None:
            return lambda r: (fv(r), fk(r), 0.0)
        return lambda r: (fv(r), fk(r), fd(r))
    if hasattr(source, '_v') and hasattr(source, '_k'):
        fv, fk = _scalar_spline(source._v), _scalar_spline(source._k)
        fd = _scalar_spline(source._delta) if getattr(source, 'has_delta', False) else None
        if fd is None:
            return lambda r: (fv(r), fk(r), 0.0)
        return lambda r: (fv(r), fk(r), fd(r))
    v_of, k_of, _lo, _hi = speed_and_turning(source)
    return lambda r: (float(v_of(r)), float(k_of(r)), 0.0)


def vehicle_rhs(source, membrane=None) -> Callable:
    """fun(t, y) of the vehicle law, y = (x, y, ψ) or stacked (x₁..x_N, y₁..y_N, ψ₁..ψ_N).

    r is clamped into the table/realizable interval when evaluating v and k (the `edge` and
    `capture` events stop a run before it leaves). One orbit takes a pure-float path.
    With `membrane` (anything with `dz_dr(r)`, `d2z_dr2(r)`: a MembraneProfile, the analytic
    adapters of core/metrics) the vehicle drives on the surface z(r) (`membrane_vehicle_rhs`).
    """
    if membrane is not None:
        return membrane_vehicle_rhs(source, membrane)
    v_of, k_of, r_lo, r_hi = speed_and_turning(source)
    vkd = scalar_speed_and_turning(source)
    # off-diagonal tables (Eqs. offDiag1/2): a_n = k (sin θ + δ)
    delta_of = source._delta if getattr(source, 'has_delta', False) else None
    cos, sin, hypot = math.cos, math.sin, math.hypot

    def fun(t, s):
        n = s.shape[0] // 3
        if n == 1:
            x, y, psi = float(s[0]), float(s[1]), float(s[2])
            r = hypot(x, y)
            v, k, d = vkd(min(max(r, r_lo), r_hi))
            c, sn = cos(psi), sin(psi)
            sin_theta = (x * sn - y * c) / r if r > 0.0 else 0.0
            # ψ̇ = a_n / v,  a_n = k (sin θ + δ)   (Eqs. reformulate1/2, Methods E, offDiag)
            return np.array((v * c, v * sn, k * (sin_theta + d) / v))
        x, y, psi = s[:n], s[n:2 * n], s[2 * n:]
        r = np.hypot(x, y)
        rc = np.clip(r, r_lo, r_hi)
        v = v_of(rc)
        k = k_of(rc)
        c, sn = np.cos(psi), np.sin(psi)
        with np.errstate(invalid='ignore', divide='ignore'):
            sin_theta = np.where(r > 0, (x * sn - y * c) / r, 0.0)
        if delta_of is not None:
            sin_theta = sin_theta + delta_of(rc)
        return np.concatenate((v * c, v * sn, k * sin_theta / v))
    return fun


def membrane_vehicle_rhs(source, membrane) -> Callable:
    """fun(t, y) of the vehicle on the membrane z(r) (Eqs. reformulate1/2, a = k (sin θ + δ)).

    State (x, y, ψ) as on flat ground: the horizontal projection of the position and ψ the
    direction of the horizontal velocity (regular at r = 0, where z' = 0). The speed v(r) is the
    speed along the surface, Ψ² ṙ² + r² φ̇² = v², and θ the heading on the surface:
    Ψ ṙ = v cos θ, r φ̇ = v sin θ. With β = ψ − φ (c = cos β, s = sin β), D² = 1 + z'² c²:
    horizontal speed h = v/D, sin θ = s/D, and eliminating r̈, φ̈ of Eqs. reformulate1/2 (the
    tangential v' ṙ terms cancel)
        ψ̇ = a D²/(Ψ v) + s h (z' z'' c² + z'² s²/r)/Ψ².
    z' ≡ 0 gives back `vehicle_rhs(source)` operation for operation (identical trajectories).
    """
    v_of, k_of, r_lo, r_hi = speed_and_turning(source)
    vkd = scalar_speed_and_turning(source)
    delta_of = source._delta if getattr(source, 'has_delta', False) else None
    dz, d2z = membrane.dz_dr, membrane.d2z_dr2
    cos, sin, hypot, sqrt = math.cos, math.sin, math.hypot, math.sqrt

    def fun(t, s):
        n = s.shape[0] // 3
        if n == 1:
            x, y, psi = float(s[0]), float(s[1]), float(s[2])
            r = hypot(x, y)
            v, k, d = vkd(min(max(r, r_lo), r_hi))
            zp, zpp = float(dz(r)), float(d2z(r))
            cp, sp = cos(psi), sin(psi)
            if r > 0.0:
                c, sn = (x * cp + y * sp) / r, (x * sp - y * cp) / r
            else:
                c = sn = 0.0
            zp2 = zp * zp
            q2 = 1.0 + zp2                                  # Ψ²
            dd = sqrt(1.0 + zp2 * c * c)                    # D
            h = v / dd
            a = k * (sn / dd + d)                           # a = k (sin θ + δ)
            geo = sn * h * (zp * zpp * c * c + (sn * sn * zp2 / r if r > 0.0 else 0.0)) / q2
            return np.array((h * cp, h * sp, a * dd * dd / (sqrt(q2) * v) + geo))
        x, y, psi = s[:n], s[n:2 * n], s[2 * n:]
        r = np.hypot(x, y)
        rc = np.clip(r, r_lo, r_hi)
        v, k = v_of(rc), k_of(rc)
        zp, zpp = np.asarray(dz(r), dtype=float), np.asarray(d2z(r), dtype=float)
        cp, sp = np.cos(psi), np.sin(psi)
        with np.errstate(invalid='ignore', divide='ignore'):
            c = np.where(r > 0, (x * cp + y * sp) / r, 0.0)
            sn = np.where(r > 0, (x * sp - y * cp) / r, 0.0)
            ang = np.where(r > 0, sn * sn * zp * zp / r, 0.0)
        zp2 = zp * zp
        q2 = 1.0 + zp2
        dd = np.sqrt(1.0 + zp2 * c * c)
        h = v / dd
        sin_theta = sn / dd
        if delta_of is not None:
            sin_theta = sin_theta + delta_of(rc)
        a = k * sin_theta
        geo = sn * h * (zp * zpp * c * c + ang) / q2
        return np.concatenate((h * cp, h * sp, a * dd * dd / (np.sqrt(q2) * v) + geo))
    return fun


@dataclass(frozen=True)
class MembraneDrive:
    """The paper's vehicle on a membrane (Sec. 2): constant surface speed v, turning from the
    slope k(r) = C g |z'| (`membrane.k_mps2`). A `source` for simulate_vehicle(..., membrane=)."""

    membrane: Any
    speed_mps: float

    @property
    def r_min_m(self) -> float:
        return 0.0

    @property
    def r_max_m(self) -> float:
        return float(self.membrane.radius_m)

    def v_mps(self, r_m):
        v = np.full(np.shape(r_m), float(self.speed_mps))
        return float(v) if v.ndim == 0 else v

    def k_mps2(self, r_m):
        return self.membrane.k_mps2(r_m)


def surface_heading_to_psi(membrane, r0_m: float, heading_rad: float) -> float:
    """Initial horizontal velocity direction ψ₀ at (r₀, 0) for the surface heading θ₀:
    tan ψ₀ = Ψ tan θ₀ (ψ₀ = θ₀ exactly where z'(r₀) = 0 or without a membrane)."""
    if membrane is None:
        return float(heading_rad)
    zp = float(membrane.dz_dr(float(r0_m)))
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return float(heading_rad) + (math.atan2(s, c / math.sqrt(1.0 + zp * zp)) - math.atan2(s, c))


def _rdot3(s):
    return s[0] * math.cos(s[2]) + s[1] * math.sin(s[2])


def simulate_vehicle(source, r0_m: float, heading_rad: float, t_end_s: float | None = None,
                     n_orbits: int | None = None, rtol: float = 1e-10, atol: float | None = None,
                     r_capture_m: float | None = None, r_edge_m: float | None = None,
                     events: Sequence[Callable] = (), t_eval=None, n_samples: int | None = None,
                     dense_output: bool = False, method: str = 'DOP853',
                     max_step: float = np.inf, membrane=None) -> OrbitResult:
    """Integrate the vehicle law with v(r), k(r) from a `Program` or `SpacetimeTables`.

    With `membrane` (a MembraneProfile or analytic adapter) the vehicle drives on z(r)
    (Eqs. reformulate1/2 with Ψ, `membrane_vehicle_rhs`): v is the speed along the surface and
    heading_rad the heading on the surface; x_m, y_m stay the horizontal projection.

    Starts at (r0_m, 0) with heading θ = heading_rad. Stops at t_end_s, after n_orbits radial
    periods (at the (n_orbits + 1)-th periapsis; t_end_s then caps the run, default 1e4 s), on
    capture (r ≤ r_capture_m, default: none) or at the edge (r ≥ r_edge_m, default the end of
    the interval where v, k are defined). Periapsis times are in `result.events('periapsis')`.
    """
    v_of, _k, r_lo, r_hi = speed_and_turning(source)
    if not (isinstance(r0_m, (int, float)) and r_lo <= r0_m <= r_hi):
        raise ValueError(f'r0_m must lie in [{r_lo}, {r_hi}] m, got {r0_m!r}')
    if t_end_s is None and n_orbits is None:
        raise ValueError('give t_end_s or n_orbits')
    if t_end_s is not None and not (t_end_s > 0):
        raise ValueError(f't_end_s must be > 0, got {t_end_s!r}')
    if n_orbits is not None and (int(n_orbits) != n_orbits or n_orbits < 1):
        raise ValueError(f'n_orbits must be an integer >= 1, got {n_orbits!r}')
    t_end = float(t_end_s) if t_end_s is not None else 1e4
    evs = [periapsis_event(_rdot3, terminal=(int(n_orbits) + 1) if n_orbits else False)]
    r_edge = r_hi if r_edge_m is None else min(float(r_edge_m), r_hi)
    evs.append(edge_event(r_edge * (1 - 1e-12)))
    if r_capture_m is not None or r_lo > 0:
        evs.append(capture_event(max(float(r_capture_m or 0.0), r_lo * (1 + 1e-12))))
    evs.extend(events)
    names = [getattr(e, '__name__', f'event{i}') for i, e in enumerate(evs)]
    y0 = np.array([float(r0_m), 0.0, surface_heading_to_psi(membrane, r0_m, heading_rad)])
    atol = atol if atol is not None else rtol * 1e-2
    if n_samples and t_eval is None and n_orbits is None:
        t_eval = np.linspace(0.0, t_end, int(n_samples))
    sol = solve_ivp(vehicle_rhs(source, membrane), (0.0, t_end), y0, method=method, rtol=rtol,
                    atol=atol, events=evs, t_eval=t_eval,
                    dense_output=dense_output or bool(n_samples), max_step=max_step)
    t, s = sol.t, sol.y
    if n_samples and n_orbits is not None:
        t = np.linspace(0.0, sol.t[-1], int(n_samples))
        s = sol.sol(t)
    r = np.hypot(s[0], s[1])
    v = v_of(np.clip(r, r_lo, r_hi))
    return _finish(sol, 'vehicle', names, s[0], s[1], t, v,
                   {'_terminal': {n: _terminal_count(e) for n, e in zip(names, evs)},
                    'psi_rad': s[2]})


def simulate_vehicle_batch(source, r0_m, heading_rad, t_end_s: float, rtol: float = 1e-10,
                           atol: float | None = None, n_samples: int = 2000,
                           method: str = 'DOP853', membrane=None) -> dict:
    """Many vehicle runs in one stacked solve (batch mode); no events (edge: r is clamped).

    `membrane` as in `simulate_vehicle` (the vehicle on z(r), headings on the surface).

    Returns {'t': (n_samples,), 'x_m': (N, n_samples), 'y_m': ..., 'psi_rad': ..., 'status',
    'message', 'success'}.
    """
    r0 = np.atleast_1d(np.asarray(r0_m, dtype=float))
    th = np.atleast_1d(np.asarray(heading_rad, dtype=float))
    r0, th = np.broadcast_arrays(r0, th)
    n = r0.size
    if membrane is not None:
        th = np.array([surface_heading_to_psi(membrane, a, b) for a, b in zip(r0, th)])
    y0 = np.concatenate((r0, np.zeros(n), th))
    t_eval = np.linspace(0.0, float(t_end_s), int(n_samples))
    sol = solve_ivp(vehicle_rhs(source, membrane), (0.0, float(t_end_s)), y0, method=method,
                    rtol=rtol, atol=atol if atol is not None else rtol * 1e-2, t_eval=t_eval)
    return {'t': sol.t, 'x_m': sol.y[:n], 'y_m': sol.y[n:2 * n], 'psi_rad': sol.y[2 * n:],
            'status': sol.status, 'message': sol.message, 'success': bool(sol.success),
            'nfev': sol.nfev}


# ------------------------------------------------------------------ the geodesic


def geodesic_rhs(metric: Metric, psi: bool = False) -> Callable:
    """fun(λ, y) of the geodesic equations, y = (t, x, y, ṫ, ẋ, ẏ) (derivatives in λ).

    psi=True honours the metric's Ψ² = 1 + z'² (`geodesic_rhs_psi`); the default is the Ψ = 1
    projection, the metric a flat-ground vehicle programmed from it follows.
    """
    if psi and type(metric).psi_parts is not Metric.psi_parts:
        return geodesic_rhs_psi(metric)                # (Ψ ≡ 1: the flat form below, exactly)

    def fun(lam, s):
        _t, x, y, ut, ux, uy = s
        r = math.hypot(x, y)
        a2, da2, p2, dp2 = metric.parts(r)
        dlnphi = 0.5 * dp2 / p2                       # (ln Φ)'
        if r > 0:
            nx, ny = x / r, y / r
        else:
            nx = ny = 0.0
        rdot = nx * ux + ny * uy                       # dr/dλ
        u2 = ux * ux + uy * uy
        g = -da2 * ut * ut / (2.0 * p2)                # −Γ^i_tt ṫ² along x̂
        ax = g * nx - 2.0 * dlnphi * rdot * ux + dlnphi * u2 * nx
        ay = g * ny - 2.0 * dlnphi * rdot * uy + dlnphi * u2 * ny
        at = -da2 / a2 * rdot * ut                     # Eq. geo1
        return np.array([ut, ux, uy, at, ax, ay])
    return fun


def geodesic_rhs_psi(metric: Metric) -> Callable:
    """Geodesics of ds² = −α² dt² + Φ² (Ψ² dr² + r² dφ²) (Eqs. geo1–geo3 with Ψ), Cartesian.

    In the horizontal coordinates the spatial metric is Φ² (δᵢⱼ + Zᵢ Zⱼ), Z = ∇z = z' x̂ (the
    surface's induced metric, smooth through r = 0). With m = Ψ² − 1 = z'², ṙ = x̂·u and
    q = ½ (Ψ²)' ṙ² + (m/r)(|u|² − ṙ²) = Z·(u·∇∇z·u), Euler–Lagrange gives
        (I + Z Zᵀ) ü = B x̂ − 2 (ln Φ)' ṙ u,
        B = −(α²)' ṫ²/(2Φ²) + (ln Φ)' (|u|² − m ṙ²) − q,
    solved by Sherman–Morrison: ü = b − (m/Ψ²)(x̂·b) x̂. ẗ as in Eq. geo1. Needs the metric's
    `psi_parts(r)` = (Ψ², (Ψ²)'); E = α² ṫ and L = Φ² (x ẏ − y ẋ) are conserved.
    """
    psi_parts = metric.psi_parts

    def fun(lam, s):
        _t, x, y, ut, ux, uy = s
        r = math.hypot(x, y)
        a2, da2, p2, dp2 = metric.parts(r)
        q2, dq2 = psi_parts(r)
        m = q2 - 1.0                                   # z'²
        dlnphi = 0.5 * dp2 / p2                        # (ln Φ)'
        if r > 0:
            nx, ny = x / r, y / r
        else:
            nx = ny = 0.0
        rdot = nx * ux + ny * uy
        u2 = ux * ux + uy * uy
        q = 0.5 * dq2 * rdot * rdot + (m / r * (u2 - rdot * rdot) if r > 0 else 0.0)
        big_b = -da2 * ut * ut / (2.0 * p2) + dlnphi * (u2 - m * rdot * rdot) - q
        bx = big_b * nx - 2.0 * dlnphi * rdot * ux
        by = big_b * ny - 2.0 * dlnphi * rdot * uy
        proj = m / q2 * (nx * bx + ny * by)
        at = -da2 / a2 * rdot * ut                     # Eq. geo1
        return np.array([ut, ux, uy, at, bx - proj * nx, by - proj * ny])
    return fun


def geodesic_initial_state(metric: Metric, r0_m: float, heading_rad: float,
                           v0_mps: float, psi: bool = False) -> np.ndarray:
    """(t, x, y, ṫ, ẋ, ẏ) at (r₀, 0) with coordinate speed v₀ along θ; ṫ from −1 = g(u, u).

    psi=True: v₀ is the speed along the surface (Ψ² ṙ² + r² φ̇²)^½ and θ the heading on it
    (Ψ ṙ = v₀ cos θ, r φ̇ = v₀ sin θ), as for `simulate_vehicle(..., membrane=)`.
    """
    a2, p2 = float(metric.alpha2(r0_m)), float(metric.phi2(r0_m))
    den = a2 - p2 * v0_mps**2
    if not den > 0:
        raise ValueError(f'v0_mps={v0_mps} at r0_m={r0_m} is not timelike for {metric!r}')
    ut = 1.0 / math.sqrt(den)
    cx = math.cos(heading_rad)
    if psi:
        cx = cx / math.sqrt(metric.psi_parts(float(r0_m))[0])
    return np.array([0.0, float(r0_m), 0.0, ut,
                     ut * v0_mps * cx, ut * v0_mps * math.sin(heading_rad)])


def geodesic_invariants(metric: Metric, s: np.ndarray, psi: bool = False) -> dict:
    """E = α² ṫ, L = Φ² (x ẏ − y ẋ), norm = −α² ṫ² + Φ² |u|² (−1) along a state array (6, n).

    psi=True: norm = −α² ṫ² + Φ² (|u|² + (Ψ² − 1) ṙ²) (Ψ² ṙ² + r² φ̇² in the paper's form).
    """
    s = np.asarray(s, dtype=float)
    r = np.hypot(s[1], s[2])
    a2, p2 = np.asarray(metric.alpha2(r)), np.asarray(metric.phi2(r))
    u2 = s[4] ** 2 + s[5] ** 2
    if psi:
        with np.errstate(invalid='ignore', divide='ignore'):
            rdot = np.where(r > 0, (s[1] * s[4] + s[2] * s[5]) / r, 0.0)
        u2 = u2 + (np.asarray(metric.psi2(r)) - 1.0) * rdot ** 2
    return {'E': a2 * s[3], 'L': p2 * (s[1] * s[5] - s[2] * s[4]),
            'norm': -a2 * s[3] ** 2 + p2 * u2}


def simulate_geodesic(metric: Metric, r0_m: float, heading_rad: float, v0_mps: float,
                      t_end_s: float | None = None, n_orbits: int | None = None,
                      rtol: float = 1e-11, atol: float | None = None,
                      r_capture_m: float | None = None, r_edge_m: float | None = None,
                      t_eval_s=None, n_samples: int | None = None,
                      method: str = 'DOP853', psi: bool = False) -> OrbitResult:
    """Timelike geodesic of `metric` from (r₀, 0), coordinate speed v₀ along θ (Eqs. geo1–geo3).

    Integrated in the affine parameter; the result's `t` is coordinate time. With `t_eval_s`
    (or n_samples) the trajectory is resampled at those coordinate times from the dense output
    (Newton on t(λ), dt/dλ = ṫ). `result.extra['state']` holds the 6-state at the samples.
    psi=True honours the metric's Ψ² (`geodesic_rhs_psi`; v₀, θ along the surface, and
    `result.v_mps` the surface speed); the default integrates the Ψ = 1 projection.
    """
    if t_end_s is None and n_orbits is None:
        raise ValueError('give t_end_s or n_orbits')
    y0 = geodesic_initial_state(metric, float(r0_m), float(heading_rad), float(v0_mps), psi)
    t_end = float(t_end_s) if t_end_s is not None else 1e4
    lam_end = 1e7 if t_end_s is None else t_end / y0[3] * 10.0 + 10.0

    def t_reached(lam, s):
        return s[0] - t_end
    t_reached.terminal, t_reached.direction = True, 1.0
    t_reached.__name__ = 't_end'
    evs = [periapsis_event(lambda s: s[1] * s[4] + s[2] * s[5],
                           terminal=(int(n_orbits) + 1) if n_orbits else False), t_reached]
    if r_capture_m is not None:
        evs.append(capture_event(float(r_capture_m)))
    if r_edge_m is not None:
        evs.append(edge_event(float(r_edge_m)))
    names = [e.__name__ for e in evs]
    sol = solve_ivp(geodesic_rhs(metric, psi), (0.0, lam_end), y0, method=method, rtol=rtol,
                    atol=atol if atol is not None else rtol * 1e-2, events=evs,
                    dense_output=True)
    # event times in coordinate time, not λ
    t_events = [np.asarray(ye)[:, 0] if len(ye) else np.empty(0) for ye in sol.y_events]
    sol.t_events = t_events
    if t_eval_s is None and n_samples:
        t_eval_s = np.linspace(0.0, float(sol.y[0, -1]), int(n_samples))
    if t_eval_s is not None:
        lam = sample_at_coordinate_time(sol, np.asarray(t_eval_s, dtype=float))
        s = sol.sol(lam)
    else:
        s = sol.y
    ev_term = {n: _terminal_count(e) for n, e in zip(names, evs)}
    ev_term['t_end'] = 0
    speed = np.hypot(s[4], s[5])
    if psi:
        r = np.hypot(s[1], s[2])
        with np.errstate(invalid='ignore', divide='ignore'):
            rdot = np.where(r > 0, (s[1] * s[4] + s[2] * s[5]) / r, 0.0)
        speed = np.sqrt(speed**2 + (np.asarray(metric.psi2(r)) - 1.0) * rdot ** 2)
    res = _finish(sol, 'geodesic', names, s[1], s[2], s[0],
                  speed / s[3], {'_terminal': ev_term, 'state': s, 'lambda': sol.t})
    return res


def sample_at_coordinate_time(sol, t_s: np.ndarray) -> np.ndarray:
    """λ at which the dense geodesic solution reaches coordinate times t_s (Newton, ṫ > 0)."""
    lam_grid = sol.t
    t_grid = sol.y[0]
    lam = np.interp(t_s, t_grid, lam_grid)
    for _ in range(6):
        s = sol.sol(lam)
        step = (t_s - s[0]) / s[3]
        lam = lam + step
        if np.max(np.abs(step * s[3])) < 1e-14 * max(1.0, float(np.max(np.abs(t_s)))):
            break
    return lam


# ------------------------------------------------------------------ the passive marble


def marble_rhs(profile, mu: float = 0.08, g_mps2: float | None = None,
               v_stop_mps: float = 1e-4) -> Callable:
    """fun(t, y), y = (x, y, ẋ, ẏ): rolling sphere with Coulomb friction (Eqs. passive1/2).

    (1 + z'²) r̈ + z' z'' ṙ² − r φ̇² + (5/7) g z' = −(5/7) μ g ṙ/v,
    r φ̈ + 2 ṙ φ̇ = −(5/7) μ g r φ̇ / v,   v = √(ṙ² + r² φ̇²).
    """
    g = float(g_mps2 if g_mps2 is not None else getattr(profile, 'g_mps2', 9.80665))
    c = 5.0 / 7.0

    def fun(t, s):
        x, y, vx, vy = s
        r = math.hypot(x, y)
        zp = float(profile.dz_dr(r))
        zpp = float(profile.d2z_dr2(r))
        v = math.hypot(vx, vy)
        vv = max(v, v_stop_mps)
        if r > 0:
            nx, ny = x / r, y / r
        else:
            nx, ny = 1.0, 0.0
        rdot = nx * vx + ny * vy
        w = nx * vy - ny * vx                           # r φ̇
        fr = c * mu * g * rdot / vv
        fphi = c * mu * g * w / vv
        # a_r = r̈ − r φ̇², with r̈ from Eq. passive1
        a_r = (w * w / max(r, 1e-300) * (1.0 - (1.0 + zp * zp)) - zp * zpp * rdot * rdot
               - c * g * zp - fr) / (1.0 + zp * zp) if r > 0 else -fr
        a_phi = -fphi                                   # Eq. passive2 divided by r
        return np.array([vx, vy, a_r * nx - a_phi * ny, a_r * ny + a_phi * nx])
    return fun


def simulate_marble(profile, r0_m: float, heading_rad: float, v0_mps: float,
                    t_end_s: float = 30.0, mu: float = 0.08, rtol: float = 1e-9,
                    atol: float | None = None, v_stop_mps: float = 1e-3,
                    r_edge_m: float | None = None, n_samples: int | None = None,
                    method: str = 'DOP853') -> OrbitResult:
    """Passive marble (Eqs. passive1/2) on a membrane profile z(r); stops when v < v_stop_mps."""
    if not 0 <= mu < 10:
        raise ValueError(f'mu must be in [0, 10), got {mu!r}')
    y0 = np.array([float(r0_m), 0.0, v0_mps * math.cos(heading_rad),
                   v0_mps * math.sin(heading_rad)])

    def stopped(t, s):
        return math.hypot(s[2], s[3]) - v_stop_mps
    stopped.terminal, stopped.direction = True, -1.0
    stopped.__name__ = 'stopped'
    r_edge = float(r_edge_m if r_edge_m is not None else getattr(profile, 'radius_m', 1.2))
    evs = [periapsis_event(lambda s: s[0] * s[2] + s[1] * s[3]), edge_event(r_edge), stopped]
    names = [e.__name__ for e in evs]
    t_eval = np.linspace(0.0, t_end_s, int(n_samples)) if n_samples else None
    sol = solve_ivp(marble_rhs(profile, mu, v_stop_mps=v_stop_mps), (0.0, float(t_end_s)), y0,
                    method=method, rtol=rtol, atol=atol if atol is not None else rtol * 1e-3,
                    events=evs, t_eval=t_eval, dense_output=True)
    if t_eval is not None and sol.status == 1:
        keep = sol.t <= sol.t[-1]
        sol.t, sol.y = sol.t[keep], sol.y[:, keep]
    s = sol.y
    return _finish(sol, 'marble', names, s[0], s[1], sol.t, np.hypot(s[2], s[3]),
                   {'_terminal': {n: _terminal_count(e) for n, e in zip(names, evs)}})
