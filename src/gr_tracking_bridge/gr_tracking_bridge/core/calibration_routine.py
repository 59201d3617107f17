"""A wheel-calibration routine: a pure schedule of drive commands, as a lab runs it.

The anchor is UMBmark (Borenstein & Feng 1996: square paths driven clockwise and
counter-clockwise, so that the two systematic errors, unequal wheel radii and an uncertain
track, show with opposite signs). Here each repeat drives, from a start near the membrane
centre:

1. straight passes, forward `straight_m` and back the same way, at each of `speeds_mps`
   (mean radius; their slight curvature gives the radius imbalance),
2. spins in place, `spin_turns` counter-clockwise then clockwise, at each of `spin_radps`
   (the track over the mean radius),
3. circles of `circle_radius_m`, `circle_turns` counter-clockwise and clockwise, each driven
   forward and then back along itself, at each of `speeds_mps` (both at once; circle_turns
   = 0 leaves them out),

each segment ramped up and down with a raised cosine s(u) = (1 − cos πu)/2 over `ramp_s`, so
the wheel acceleration (π/2) V_wheel / ramp_s and jerk (π²/2) V_wheel / ramp_s² stay within
the robot's limits, with a pause at rest between segments. Every pair returns (on the believed
geometry) to the start pose, and each pair is driven forward and then backward along itself
((v, ω) then (−v, −ω)), which cancels a wrong geometry's drift in heading and position to first
order (the radius imbalance turns the robot ∝ v), so the routine drifts little however often
it repeats: `repeats` trades length for
precision (docs/tilt.md, "gr-calibrate wheels"). The planned path must keep within
`fence_radius_m − margin_m` of the membrane centre; the margin is for the true geometry's drift.

A segment's path: the raised-cosine ramps each cover half their length at cruise, so a
straight of length L at speed v cruises for L/|v| − ramp_s; a spin of angle Δψ at rate ω for
Δψ/|ω| − ramp_s. v and ω share one profile, so a circle's curvature ω/v is constant.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .wheel_calibration import DriveGeometry

KINDS = ('straight', 'spin', 'circle', 'pause')


@dataclass(frozen=True)
class Segment:
    """One piece of the routine: (v, ω) at cruise, ramped up over ramp_s, held for cruise_s,
    ramped down over ramp_s (a pause: zero for cruise_s)."""

    kind: str
    v_mps: float
    omega_radps: float
    cruise_s: float
    ramp_s: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f'kind must be one of {", ".join(KINDS)}, got {self.kind!r}')
        for name in ('v_mps', 'omega_radps', 'cruise_s', 'ramp_s'):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f'{name} must be finite, got {v!r}')
        if self.cruise_s < 0 or self.ramp_s < 0:
            raise ValueError(f'cruise_s and ramp_s must be ≥ 0, got {self.cruise_s!r}, '
                             f'{self.ramp_s!r}')

    @property
    def duration_s(self) -> float:
        return self.cruise_s + 2.0 * self.ramp_s

    def scale(self, t_s):
        """Profile in [0, 1] at local time t_s (array or float); 0 outside the segment."""
        t = np.asarray(t_s, dtype=float)
        T, c = self.ramp_s, self.cruise_s
        s = np.zeros_like(t)
        if T > 0:
            up = (t >= 0) & (t < T)
            s[up] = 0.5 * (1.0 - np.cos(math.pi * t[up] / T))
            down = (t >= T + c) & (t < 2 * T + c)
            s[down] = 0.5 * (1.0 + np.cos(math.pi * (t[down] - T - c) / T))
        s[(t >= T) & (t < T + c)] = 1.0
        return s


@dataclass(frozen=True)
class Routine:
    """A schedule of segments from t = 0, and the believed geometry that turns its (v, ω)
    into wheel speeds (as the vehicle's firmware would)."""

    segments: tuple[Segment, ...]
    geometry: DriveGeometry
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    start_yaw_rad: float = 0.0

    @property
    def starts_s(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])])

    @property
    def duration_s(self) -> float:
        return float(self.starts_s[-1])

    def twist_at(self, t_s):
        """(v_mps, omega_radps) commanded at t_s (floats or arrays); zero outside."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        v, w = np.zeros_like(t), np.zeros_like(t)
        starts = self.starts_s
        idx = np.searchsorted(starts, t, side='right') - 1
        for i, seg in enumerate(self.segments):
            sel = idx == i
            if sel.any() and (seg.v_mps or seg.omega_radps):
                s = seg.scale(t[sel] - starts[i])
                v[sel], w[sel] = seg.v_mps * s, seg.omega_radps * s
        if np.ndim(t_s) == 0:
            return float(v[0]), float(w[0])
        return v, w

    def command_at(self, t_s):
        """(left_radps, right_radps) at t_s, through the believed geometry."""
        v, w = self.twist_at(t_s)
        return self.geometry.wheel_speeds_radps(v, w)

    def commands(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, left_radps, right_radps) sampled at rate_hz over the whole routine."""
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f'rate_hz must be > 0, got {rate_hz!r}')
        t = np.arange(0.0, self.duration_s + 0.5 / rate_hz, 1.0 / rate_hz)
        left, right = self.command_at(t)
        return t, left, right

    def planned_path(self, rate_hz: float = 500.0):
        """(t_s, x_m, y_m, yaw_rad) of the believed geometry driving the routine (exact arcs
        between samples: chord = v dt sinc(Δψ/2) along the mid heading)."""
        t = np.arange(0.0, self.duration_s + 0.5 / rate_hz, 1.0 / rate_hz)
        v, w = self.twist_at(t)
        dt = np.diff(t)
        ds = 0.5 * (v[1:] + v[:-1]) * dt
        dpsi = 0.5 * (w[1:] + w[:-1]) * dt
        yaw = self.start_yaw_rad + np.concatenate([[0.0], np.cumsum(dpsi)])
        mid = yaw[:-1] + 0.5 * dpsi
        chord = ds * np.sinc(dpsi / (2 * math.pi))       # np.sinc(x) = sin(πx)/(πx)
        x = self.start_x_m + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
        y = self.start_y_m + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
        return t, x, y, yaw

    def max_radius_m(self) -> float:
        """Farthest the planned path gets from the membrane centre."""
        _, x, y, _ = self.planned_path()
        return float(np.hypot(x, y).max())

    @property
    def path_length_m(self) -> float:
        return float(sum(abs(s.v_mps) * (s.cruise_s + s.ramp_s) for s in self.segments))

    @property
    def turned_rad(self) -> float:
        return float(sum(abs(s.omega_radps) * (s.cruise_s + s.ramp_s) for s in self.segments))


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f'{name} must be > 0, got {value!r}')
    return float(value)


def routine(geometry: DriveGeometry, repeats: int = 1,
            speeds_mps: Sequence[float] = (0.1, 0.2), straight_m: float = 0.5,
            spin_radps: Sequence[float] = (1.5, 3.0), spin_turns: float = 2.0,
            circle_radius_m: float = 0.25, circle_turns: float = 1.0, pause_s: float = 0.5,
            start_x_m: float = 0.0, start_y_m: float = 0.0, start_yaw_rad: float = 0.0,
            fence_radius_m: float = 1.1, margin_m: float = 0.1,
            max_wheel_speed_radps: float = 30.0, max_accel_mps2: float = 0.5,
            max_jerk_mps3: float = 5.0) -> Routine:
    """The calibration routine (module docstring), `repeats` times over.

    ValueError names the argument when the routine cannot be driven as asked: a wheel faster
    than max_wheel_speed_radps, a segment too short for its ramps, or a planned path beyond
    fence_radius_m − margin_m from the membrane centre."""
    if not (isinstance(repeats, int) and not isinstance(repeats, bool) and repeats >= 1):
        raise ValueError(f'repeats must be an integer ≥ 1, got {repeats!r}')
    for name, seq in (('speeds_mps', speeds_mps), ('spin_radps', spin_radps)):
        if len(seq) == 0:
            raise ValueError(f'{name} must name at least one value, got {list(seq)!r}')
        for v in seq:
            _positive(name, v)
    for name in ('straight_m', 'spin_turns', 'circle_radius_m', 'fence_radius_m',
                 'max_wheel_speed_radps', 'max_accel_mps2', 'max_jerk_mps3'):
        _positive(name, locals()[name])
    if not (math.isfinite(circle_turns) and circle_turns >= 0):
        raise ValueError(f'circle_turns must be ≥ 0 (0: no circles), got {circle_turns!r}')
    if not (math.isfinite(pause_s) and pause_s >= 0):
        raise ValueError(f'pause_s must be ≥ 0, got {pause_s!r}')
    if not (math.isfinite(margin_m) and 0 <= margin_m < fence_radius_m):
        raise ValueError(f'margin_m must be in [0, fence_radius_m), got {margin_m!r}')
    half_b = 0.5 * geometry.wheel_separation_m
    r_min = min(geometry.wheel_radius_left_m, geometry.wheel_radius_right_m)

    def moving(kind: str, v: float, w: float, amount: float, rate: float, what: str) -> Segment:
        v_wheel = abs(v) + abs(w) * half_b            # fastest wheel's ground speed at cruise
        if v_wheel / r_min > max_wheel_speed_radps:
            raise ValueError(f'{what}: wheel speed {v_wheel / r_min:.3g} rad/s exceeds '
                             f'max_wheel_speed_radps {max_wheel_speed_radps!r}')
        ramp = max(math.pi * v_wheel / (2.0 * max_accel_mps2),
                   math.pi * math.sqrt(v_wheel / (2.0 * max_jerk_mps3)))
        cruise = amount / rate - ramp
        if cruise < 0:
            raise ValueError(f'{what} is too short for its {ramp:.3g} s ramps '
                             f'(needs {rate * ramp:.3g}, got {amount:.3g})')
        return Segment(kind, v, w, cruise, ramp)

    rest = [Segment('pause', 0.0, 0.0, pause_s)] if pause_s > 0 else []
    one: list[Segment] = []
    for v in speeds_mps:
        for sign in (1.0, -1.0):
            one += [moving('straight', sign * v, 0.0, straight_m, v,
                           f'straight_m {straight_m!r} at {v!r} m/s'), *rest]
    for w in spin_radps:
        for sign in (1.0, -1.0):
            one += [moving('spin', 0.0, sign * w, 2 * math.pi * spin_turns, w,
                           f'spin_turns {spin_turns!r} at {w!r} rad/s'), *rest]
    for v in speeds_mps if circle_turns > 0 else ():
        w = v / circle_radius_m
        for turn in (1.0, -1.0):              # counter-clockwise, clockwise
            for drive in (1.0, -1.0):         # forward, then back along the same circle
                one += [moving('circle', drive * v, drive * turn * w, 2 * math.pi * circle_turns,
                               w, f'circle_turns {circle_turns!r} at {v!r} m/s'), *rest]
    out = Routine(tuple(rest + one * repeats), geometry, float(start_x_m), float(start_y_m),
                  float(start_yaw_rad))
    reach = out.max_radius_m()
    if reach > fence_radius_m - margin_m:
        raise ValueError(f'the planned path reaches r = {reach:.3f} m from the membrane centre, '
                         f'beyond fence_radius_m − margin_m = {fence_radius_m - margin_m:.3f} m '
                         '(start nearer the centre or shorten straight_m / circle_radius_m)')
    return out
