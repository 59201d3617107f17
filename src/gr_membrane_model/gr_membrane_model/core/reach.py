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

    @property
    def ok(self) -> bool:
        return not (self.enters_actuator or self.leaves_membrane or self.captured
                    or self.outside_reach)

    def problems(self) -> list[str]:
        out = []
        if self.enters_actuator:
            out.append('enters the actuator')
        if self.leaves_membrane:
            out.append('leaves the membrane')
        if self.captured:
            out.append('is captured (reaches the inner end of the table)')
        if self.outside_reach:
            spans = ', '.join(f'[{a:.3f}, {b:.3f}]' for a, b in self.outside_reach_radii_m)
            out.append(f'crosses radii beyond the robot ({spans} m)')
        return out

    def describe(self) -> str:
        head = (f'orbit from r0 = {self.r0_m:.4g} m, heading {math.degrees(self.heading_rad):.4g}'
                f'°: periapsis {self.periapsis_m:.4g} m, apoapsis {self.apoapsis_m:.4g} m, '
                f'precession {self.precession_rad_per_orbit:.5g} rad/orbit, radial period '
                f'{self.radial_period_s:.5g} s ({self.n_orbits} orbits simulated)')
        p = self.problems()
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
    inside = np.array([reach.turning_ok_at(float(x)) for x in r])
    bad_r = r[~inside]
    spans = ()
    if bad_r.size:
        grid = reach.r_m
        hit = np.zeros(grid.size, bool)
        lo, hi = float(bad_r.min()), float(bad_r.max())
        hit[(grid >= lo) & (grid <= hi) & ~reach.turning_ok] = True
        spans = _spans(grid, hit)
    edge = res.terminated_by == 'edge' or float(r.max()) >= reach.membrane_radius_m
    return OrbitReach(float(r0_m), float(heading_rad), float(r.min()), float(r.max()),
                      float(st.precession_rad_per_orbit), float(st.radial_period_s),
                      int(st.n_orbits), bool(float(r.min()) < reach.actuator_radius_m),
                      bool(edge), bool(res.terminated_by == 'capture'),
                      bool(bad_r.size > 0), spans)
