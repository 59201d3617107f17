"""Plan an experiment before running it: where a robot can realise a law on a membrane, and
the orbit a start leads to (issue 11; `gr-spacetime reach`, the controller's start-up warning).

The law: speed v(r), normal acceleration a_n = k(r) sin θ. On a membrane the slope already
turns the vehicle by k_mem(r) = C g |z'| (docs/membrane.md), so the wheels add
    ω = k sin θ / max(v, v_min) − ω_mem(v),   ω_mem = k_mem sin θ / v at cruise
(`plant.membrane_turn_rate_radps`, the plant's and the controller's model). Worst case
sin θ = ±1; the outer wheel turns at (v + |ω| b/2)/R_w. A radius is **realizable** when

* |ω| ≤ max_omega_radps and the outer wheel ≤ max_wheel_speed_radps (else the wheels saturate:
  curvature kept, speed lost, the orbit leaves the programmed spacetime), and
* the vehicle can be there: outside the actuator disc (`membrane.actuator_radius_m` where the
  membrane file gives one) and inside the membrane edge.

`reach_map(tables, membrane, robot)` → `ReachMap` (per-radius figures, realizable intervals);
`orbit_reach(tables, membrane, robot, r0_m, heading_rad)` → `OrbitReach`: the orbit of the law
(the programmed geodesic, `dynamics.simulate_vehicle`) from that start with its periapsis,
apoapsis, precession, radial period and whether it enters the actuator, leaves the membrane or
crosses radii outside the reach map. The robot is anything with the robot-file fields
(`gr_robot_control.core.robot.RobotParams`, or `RobotLimits.from_file`).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np

from .plant import membrane_turn_rate_radps
from .spacetime_file import read_ros_parameters


@dataclass(frozen=True)
class RobotLimits:
    """The robot-file fields the reach needs (defaults: config/robots/lab_vehicle.yaml)."""

    name: str = 'lab_vehicle'
    wheel_separation_m: float = 0.08
    wheel_radius_m: float = 0.016
    max_wheel_speed_radps: float = 30.0
    max_omega_radps: float = 6.0
    v_min_mps: float = 0.02
    slope_turn_max_radps: float = 6.0

    @classmethod
    def from_file(cls, path: str | Path) -> 'RobotLimits':
        robot = read_ros_parameters(path, ValueError).get('robot')
        if not isinstance(robot, dict):
            raise ValueError(f'{path}: expected /**: ros__parameters: robot: {{...}}')
        out = {}
        for f in cls.__dataclass_fields__:
            if f in robot:
                v = robot[f]
                if f != 'name' and (not isinstance(v, (int, float)) or isinstance(v, bool)
                                    or not math.isfinite(v) or v <= 0):
                    raise ValueError(f'{path}: robot.{f} must be a positive number, got {v!r}')
                out[f] = v if f == 'name' else float(v)
        return cls(**out)


def _spans(r: np.ndarray, mask: np.ndarray) -> tuple[tuple[float, float], ...]:
    spans, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = r[i]
        if start is not None and (not m or i == len(mask) - 1):
            spans.append((float(start), float(r[i] if m else r[i - 1])))
            start = None
    return tuple(spans)


@dataclass(frozen=True)
class ReachMap:
    """Per-radius requirements of a law on a membrane for one robot."""

    r_m: np.ndarray
    omega_required_radps: np.ndarray
    wheel_required_radps: np.ndarray
    turning_ok: np.ndarray
    placeable: np.ndarray
    actuator_radius_m: float
    membrane_radius_m: float

    @property
    def realizable(self) -> np.ndarray:
        return self.turning_ok & self.placeable

    @property
    def realizable_intervals_m(self) -> tuple[tuple[float, float], ...]:
        return _spans(self.r_m, self.realizable)

    @property
    def short_intervals_m(self) -> tuple[tuple[float, float], ...]:
        """Where the robot cannot turn as the law asks (wheel or yaw-rate limit)."""
        return _spans(self.r_m, ~self.turning_ok)

    def contains(self, r_m: float) -> bool:
        """r_m is realizable (turning within the robot, the vehicle can be there)."""
        return self._at(self.realizable, r_m)

    def turning_ok_at(self, r_m: float) -> bool:
        return self._at(self.turning_ok, r_m)

    def _at(self, mask, r_m: float) -> bool:
        i = int(np.clip(np.searchsorted(self.r_m, r_m), 0, self.r_m.size - 1))
        return bool(mask[i]) and self.r_m[0] <= r_m <= self.r_m[-1]


def reach_map(tables, membrane, robot, n: int = 600) -> ReachMap:
    """The reach of `robot` for the law of `tables` on `membrane` (a MembraneProfile; flat ok)."""
    r = np.linspace(float(tables.r_min_m), float(tables.r_max_m), n)
    v = np.asarray(tables.v_mps(r), dtype=float)
    k = np.asarray(tables.k_mps2(r), dtype=float)
    flat = membrane is None or membrane.is_flat
    k_mem = np.zeros_like(r) if flat else np.asarray(membrane.k_mps2(r), dtype=float)
    cap = float(getattr(robot, 'slope_turn_max_radps', math.inf))
    w_mem = np.array([membrane_turn_rate_radps(km, vv, cap) for km, vv in zip(k_mem, v)])
    omega = np.abs(k / np.maximum(v, robot.v_min_mps) - w_mem)          # sin θ = 1
    wheel = (v + omega * robot.wheel_separation_m / 2.0) / robot.wheel_radius_m
    turning_ok = (omega <= robot.max_omega_radps) & (wheel <= robot.max_wheel_speed_radps)
    params = getattr(membrane, 'params', {}) or {}
    a = float(params.get('membrane.actuator_radius_m', 0.0) or 0.0) if not flat else 0.0
    edge = float(membrane.radius_m) if membrane is not None else math.inf
    placeable = (r >= a) & (r <= edge)
    return ReachMap(r, omega, wheel, turning_ok, placeable, a, edge)


@dataclass(frozen=True)
class OrbitReach:
    """The orbit a start leads to under the law, and whether the apparatus can host it."""

    r0_m: float
    heading_rad: float
    periapsis_m: float
    apoapsis_m: float
    precession_rad_per_orbit: float
    radial_period_s: float
    n_orbits: int
    enters_actuator: bool
    leaves_membrane: bool
    captured: bool
    outside_reach: bool
    outside_reach_radii_m: tuple[tuple[float, float], ...]
    # what the law asks of the robot along this orbit (its own headings, not the worst case)
    peak_omega_radps: float = 0.0
    peak_omega_r_m: float = math.nan
    peak_wheel_speed_radps: float = 0.0
    peak_wheel_r_m: float = math.nan
    max_omega_radps: float = math.inf
    max_wheel_speed_radps: float = math.inf

    @property
    def limits_exceeded(self) -> tuple[str, ...]:
        """The robot limits this start's orbit needs more than: 'wheel speed', 'yaw rate'."""
        out = []
        if self.peak_wheel_speed_radps > self.max_wheel_speed_radps:
            out.append('wheel speed')
        if self.peak_omega_radps > self.max_omega_radps:
            out.append('yaw rate')
        return tuple(out)

    @property
    def binding_limit(self) -> str:
        """The limit closest to binding (the larger share of its limit): 'wheel speed' or
        'yaw rate'."""
        w = self.peak_wheel_speed_radps / self.max_wheel_speed_radps
        o = self.peak_omega_radps / self.max_omega_radps
        return 'wheel speed' if w >= o else 'yaw rate'

    @property
    def ok(self) -> bool:
        """The apparatus can host the orbit and the robot can drive it: its own need along
        the orbit within the wheel-speed and yaw-rate limits. (The map's worst case,
        `outside_reach`, assumes a tangential heading there; a start is judged by its orbit.)"""
        return not (self.enters_actuator or self.leaves_membrane or self.captured
                    or self.limits_exceeded)

    def need(self) -> str:
        return (f'needs up to {self.peak_wheel_speed_radps:.3g} of '
                f'{self.max_wheel_speed_radps:.3g} rad/s wheel speed (at r = '
                f'{self.peak_wheel_r_m:.3f} m) and {self.peak_omega_radps:.3g} of '
                f'{self.max_omega_radps:.3g} rad/s yaw rate (at r = {self.peak_omega_r_m:.3f} '
                f'm); {self.binding_limit} binds first')

    def problems(self) -> list[str]:
        out = []
        if self.enters_actuator:
            out.append('enters the actuator')
        if self.leaves_membrane:
            out.append('leaves the membrane')
        if self.captured:
            out.append('is captured (reaches the inner end of the table)')
        for limit in self.limits_exceeded:
            peak, cap, r = ((self.peak_wheel_speed_radps, self.max_wheel_speed_radps,
                             self.peak_wheel_r_m) if limit == 'wheel speed' else
                            (self.peak_omega_radps, self.max_omega_radps, self.peak_omega_r_m))
            out.append(f'beyond the robot: the {limit} limit binds ({peak:.3g} > {cap:.3g} '
                       f'rad/s at r = {r:.3f} m; there the wheels saturate and the vehicle '
                       f'leaves the law)')
        if self.outside_reach and not self.limits_exceeded:
            spans = ', '.join(f'[{a:.3f}, {b:.3f}]' for a, b in self.outside_reach_radii_m)
            out.append(f'crosses radii beyond the robot at a tangential heading ({spans} m), '
                       f'within its limits at its own headings')
        return out

    def describe(self) -> str:
        head = (f'orbit from r0 = {self.r0_m:.4g} m, heading {math.degrees(self.heading_rad):.4g}'
                f'°: periapsis {self.periapsis_m:.4g} m, apoapsis {self.apoapsis_m:.4g} m, '
                f'precession {self.precession_rad_per_orbit:.5g} rad/orbit, radial period '
                f'{self.radial_period_s:.5g} s ({self.n_orbits} orbits simulated)')
        p = self.problems()
        head += f'; {self.need()}' if math.isfinite(self.peak_wheel_r_m) else ''
        return head + ('; ' + '; '.join(p) if p else '; stays within the reach map')


def orbit_reach(tables, membrane, robot, r0_m: float, heading_rad: float, orbits: int = 5,
                reach: ReachMap | None = None) -> OrbitReach:
    """The law's orbit from (r0_m, heading_rad) (flat-ground vehicle law = the programmed
    geodesic), checked against the reach map, the actuator and the membrane edge."""
    from .dynamics import simulate_vehicle
    from .orbits import analyze_orbit
    reach = reach if reach is not None else reach_map(tables, membrane, robot)
    if not (tables.r_min_m <= r0_m <= tables.r_max_m):
        raise ValueError(f'r0_m must lie in the table [{tables.r_min_m:.6g}, '
                         f'{tables.r_max_m:.6g}] m, got {r0_m!r}')
    t_probe = 2.0 * math.pi * r0_m / max(float(tables.v_mps(r0_m)), 1e-3)
    res = simulate_vehicle(tables, r0_m, heading_rad, n_orbits=orbits,
                           t_end_s=max(200.0 * t_probe, 1e3), n_samples=20000,
                           r_edge_m=min(float(tables.r_max_m), reach.membrane_radius_m),
                           r_capture_m=float(tables.r_min_m))
    r = res.r_m
    st = analyze_orbit(res.t, res.x_m, res.y_m, smooth=False)
    idx = np.clip(np.searchsorted(reach.r_m, r), 0, reach.r_m.size - 1)
    inside = reach.turning_ok[idx] & (r >= reach.r_m[0]) & (r <= reach.r_m[-1])
    bad_r = r[~inside]
    spans = ()
    if bad_r.size:
        grid = reach.r_m
        hit = np.zeros(grid.size, bool)
        lo, hi = float(bad_r.min()), float(bad_r.max())
        hit[(grid >= lo) & (grid <= hi) & ~reach.turning_ok] = True
        spans = _spans(grid, hit)
    edge = res.terminated_by == 'edge' or float(r.max()) >= reach.membrane_radius_m
    need = _orbit_need(tables, membrane, robot, res)
    return OrbitReach(float(r0_m), float(heading_rad), float(r.min()), float(r.max()),
                      float(st.precession_rad_per_orbit), float(st.radial_period_s),
                      int(st.n_orbits), bool(float(r.min()) < reach.actuator_radius_m),
                      bool(edge), bool(res.terminated_by == 'capture'),
                      bool(bad_r.size > 0), spans, *need,
                      float(robot.max_omega_radps), float(robot.max_wheel_speed_radps))


def _orbit_need(tables, membrane, robot, res) -> tuple[float, float, float, float]:
    """(peak |ω|, its r, peak outer wheel speed, its r) the controller's law commands along
    the orbit: ω = k sin θ / max(v, v_min) − ω_mem, wheel = (v + |ω| b/2) / R_w, with θ the
    orbit's own heading (from the path's direction) and v = v(r)."""
    x, y = np.asarray(res.x_m), np.asarray(res.y_m)
    if x.size < 3:
        return 0.0, math.nan, 0.0, math.nan
    r = np.hypot(x, y)
    psi = np.arctan2(np.gradient(y), np.gradient(x))
    sn = np.sin(psi - np.arctan2(y, x))
    r_c = np.clip(r, tables.r_min_m, tables.r_max_m)
    v = np.asarray(tables.v_mps(r_c), dtype=float)
    omega = np.asarray(tables.k_mps2(r_c), dtype=float) * sn / np.maximum(v, robot.v_min_mps)
    if membrane is not None and not membrane.is_flat:
        cap = float(getattr(robot, 'slope_turn_max_radps', math.inf))
        a = np.asarray(membrane.k_mps2(r_c), dtype=float) * sn
        # plant.membrane_turn_rate_radps, vectorised: (a / m)(v / m), m = max(v, |a| / cap)
        m = np.maximum(np.abs(v), np.abs(a) / cap if cap > 0 else np.inf)
        with np.errstate(invalid='ignore', divide='ignore'):
            w_mem = np.where(m > 0, (a / m) * (np.abs(v) / m), 0.0)
        omega = omega - w_mem
    wheel = (v + np.abs(omega) * robot.wheel_separation_m / 2.0) / robot.wheel_radius_m
    i, j = int(np.argmax(np.abs(omega))), int(np.argmax(wheel))
    return float(abs(omega[i])), float(r[i]), float(wheel[j]), float(r[j])


@dataclass(frozen=True)
class SweepStart:
    """One start of a reach-map sweep and the orbit it leads to."""

    r0_m: float
    heading_rad: float
    periapsis_m: float
    apoapsis_m: float

    @property
    def eccentricity(self) -> float:
        return (self.apoapsis_m - self.periapsis_m) / (self.apoapsis_m + self.periapsis_m)


def spread_starts(tables, membrane, robot, n: int = 24, e_max: float = 0.7,
                  periapsis_min_m: float | None = None, r0_m=None,
                  headings_deg=None) -> list[SweepStart]:
    """`n` starts spread over the reach map: orbits of eccentricity 0 up to e_max (as far as
    the law's one-energy family reaches above the periapsis floor), periapsis at least
    periapsis_min_m (default 1.5× the inner end of the realizable radii), each one the robot
    can drive (`orbit_reach(...).ok`), inward and outward starts at all radii of the grid.

    Deterministic: a grid of (r0, θ0) candidates scanned in one stacked solve, then per
    eccentricity bin over [0, e_max] the candidates in turn (the ends of the bin first), so the
    picks cover the eccentricities first and the start radii and headings next; each pick is
    checked with `orbit_reach`."""
    from .dynamics import simulate_vehicle_batch
    reach = reach_map(tables, membrane, robot)
    spans = reach.realizable_intervals_m
    if not spans:
        raise ValueError(f'{tables.name}: no realizable radii for robot {robot.name}')
    if periapsis_min_m is None:
        periapsis_min_m = 1.5 * spans[0][0]
    hi = min(float(tables.r_max_m), reach.membrane_radius_m)
    r_grid = np.linspace(max(periapsis_min_m, spans[0][0]) * 1.05, 0.9 * hi, 9) \
        if r0_m is None else np.asarray(r0_m, dtype=float)
    h_grid = np.linspace(30.0, 150.0, 13) if headings_deg is None else headings_deg
    r0s, hs = (a.ravel() for a in np.meshgrid(r_grid, np.radians(h_grid), indexing='ij'))
    t_scan = 2.5 * 2.0 * math.pi * float(np.max(r_grid)) / float(np.min(tables.v_mps(r_grid)))
    # a coarse scan (its periapsis and apoapsis only pick candidates; orbit_reach checks each)
    scan = simulate_vehicle_batch(tables, r0s, hs, t_end_s=t_scan, n_samples=2000, rtol=1e-6)
    r = np.hypot(scan['x_m'], scan['y_m'])
    rp, ra = r.min(axis=1), r.max(axis=1)
    cands = []
    for i in range(r0s.size):
        s = SweepStart(float(r0s[i]), float(hs[i]), float(rp[i]), float(ra[i]))
        if (s.periapsis_m >= periapsis_min_m and s.apoapsis_m < 0.98 * hi
                and s.eccentricity <= e_max):
            cands.append(s)
    bins = np.linspace(0.0, e_max, max(2, n // 3) + 1)
    queues = []
    for lo, hi_ in zip(bins[:-1], bins[1:]):
        order = sorted((c for c in cands if lo <= c.eccentricity < hi_),
                       key=lambda c: (c.r0_m, c.heading_rad))
        idx = [0, len(order) - 1, len(order) // 2] + list(range(1, len(order) - 1))
        q = []
        for j in idx:
            if 0 <= j < len(order) and order[j] not in q:
                q.append(order[j])
        queues.append(q)
    picks: list[SweepStart] = []
    while len(picks) < n and any(queues):
        for q in queues:
            while q and len(picks) < n:
                c = q.pop(0)
                o = orbit_reach(tables, membrane, robot, c.r0_m, c.heading_rad, orbits=3,
                                reach=reach)
                if o.ok and o.n_orbits >= 2:
                    picks.append(SweepStart(c.r0_m, c.heading_rad, o.periapsis_m,
                                            o.apoapsis_m))
                    break
    if not picks:
        raise ValueError(f'{tables.name}: no start within the reach and limits')
    return picks
