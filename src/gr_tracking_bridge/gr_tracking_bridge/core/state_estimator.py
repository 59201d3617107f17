"""Mocap pose → planar state (pose, body velocity, covariance) by a filtered finite difference.

`PoseDifferentiator.update(t_s, x_m, y_m, z_m, yaw_rad)` accepts one pose sample; it returns a
`PlanarState` or None when the sample is rejected (non-finite, out of order, or a jump faster
than `max_speed_mps`); `None` as the sample means missing (counted, nothing else). The velocity is
a first-order low-pass of the finite difference (cutoff `velocity_cutoff_hz`):
    u_k = (p_k − p_{k−1}) / Δt,   v̂_k = v̂_{k−1} + a (u_k − v̂_{k−1}),   a = 1 − exp(−2π f_c Δt)
expressed in the body frame (forward, left) with the current yaw; the yaw rate the same way on
the unwrapped yaw. After `max_rejections_in_row` rejected jumps the filter re-initialises on the
new pose (a real relocation, e.g. the robot was carried).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields


@dataclass(frozen=True)
class StateConfig:
    """Parameters of the state node."""

    velocity_cutoff_hz: float = param(20.0, 'Hz', 'low-pass cutoff of the finite-difference '
                                      'velocity; low → lag, high → noise', min=0.0, min_open=True)
    max_speed_mps: float = param(3.0, 'm/s', 'a pose implying a faster jump is rejected',
                                 min=0.0, min_open=True)
    max_rejections_in_row: int = param(10, '', 'rejected jumps in a row after which the filter '
                                       're-initialises on the new pose', min=1)
    max_dt_s: float = param(0.5, 's', 'a longer gap between poses restarts the velocity filter',
                            min=0.0, min_open=True)
    position_sigma_m: float = param(0.0005, 'm', 'mocap position noise (pose covariance)',
                                    min=0.0, min_open=True)
    yaw_sigma_rad: float = param(0.005, 'rad', 'mocap yaw noise (pose covariance)',
                                 min=0.0, min_open=True)
    stale_timeout_s: float = param(0.1, 's', 'no pose for this long → diagnostics STALE',
                                   min=0.0, min_open=True)
    offered_deadline_s: float = param(0.1, 's', 'QoS deadline offered on state/odom (wall time); '
                                      '0 offers none', min=0.0)
    frame_id: str = param('membrane', '', 'frame of the output pose')
    child_frame_id: str = param('base_link', '', 'frame of the output twist')
    diagnostics_period_s: float = param(1.0, 's', 'period of /diagnostics',
                                        min=0.0, min_open=True)

    def __post_init__(self):
        validate_fields(self)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'StateConfig':
        return from_mapping(cls, mapping)


@dataclass(frozen=True)
class PlanarState:
    t_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    v_forward_mps: float
    v_left_mps: float
    yaw_rate_radps: float
    pose_var: tuple[float, float, float]     # x, y, yaw variances
    twist_var: tuple[float, float, float]    # forward, left, yaw-rate variances


class PoseDifferentiator:
    """Filtered finite-difference velocity from timestamped poses, with jump rejection."""

    def __init__(self, config: StateConfig):
        self.config = config
        self.accepted = 0
        self.rejected = 0
        self.missing = 0
        self._in_row = 0
        self._prev: tuple[float, float, float, float] | None = None  # t, x, y, yaw (unwrapped)
        self._vx = self._vy = self._wz = 0.0
        self._have_velocity = False

    def reset(self) -> None:
        self._prev = None
        self._have_velocity = False
        self._vx = self._vy = self._wz = 0.0

    def update(self, t_s, x_m=None, y_m=None, z_m=0.0, yaw_rad=None) -> PlanarState | None:
        if x_m is None or y_m is None or yaw_rad is None:
            self.missing += 1
            return None
        vals = (t_s, x_m, y_m, z_m, yaw_rad)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            self.rejected += 1
            return None
        c = self.config
        if self._prev is None:
            return self._accept(t_s, x_m, y_m, z_m, yaw_rad, yaw_rad, None)
        t0, x0, y0, yaw0 = self._prev
        dt = t_s - t0
        if dt <= 0.0:
            self.rejected += 1
            return None
        jump = math.hypot(x_m - x0, y_m - y0)
        if jump > c.max_speed_mps * dt + 6.0 * c.position_sigma_m:
            self._in_row += 1
            self.rejected += 1
            if self._in_row < c.max_rejections_in_row:
                return None
            self.reset()  # persistent: the robot really moved; start over there
            return self._accept(t_s, x_m, y_m, z_m, yaw_rad, yaw_rad, None)
        yaw_u = yaw0 + math.atan2(math.sin(yaw_rad - yaw0), math.cos(yaw_rad - yaw0))
        if dt > c.max_dt_s:
            self._have_velocity = False
            return self._accept(t_s, x_m, y_m, z_m, yaw_rad, yaw_u, None)
        return self._accept(t_s, x_m, y_m, z_m, yaw_rad, yaw_u, dt)

    def _accept(self, t, x, y, z, yaw, yaw_u, dt) -> PlanarState:
        c = self.config
        self._in_row = 0
        self.accepted += 1
        if dt is not None:
            t0, x0, y0, yaw0 = self._prev
            ux, uy, uw = (x - x0) / dt, (y - y0) / dt, (yaw_u - yaw0) / dt   # u = Δp / Δt
            a = 1.0 - math.exp(-2.0 * math.pi * c.velocity_cutoff_hz * dt)
            if not self._have_velocity:
                a = 1.0
            self._vx += a * (ux - self._vx)                                 # v̂ += a (u − v̂)
            self._vy += a * (uy - self._vy)
            self._wz += a * (uw - self._wz)
            self._have_velocity = True
            # EMA of the difference of white position noise σ: var = 2 a² σ² / ((2 − a) Δt²)
            var_u = 2.0 * a * a * c.position_sigma_m ** 2 / ((2.0 - a) * dt * dt)
            var_w = 2.0 * a * a * c.yaw_sigma_rad ** 2 / ((2.0 - a) * dt * dt)
        else:
            var_u = var_w = 1e6   # no velocity information yet
        self._prev = (t, x, y, yaw_u)
        cy, sy = math.cos(yaw), math.sin(yaw)
        fwd = cy * self._vx + sy * self._vy        # world → body (forward, left)
        left = -sy * self._vx + cy * self._vy
        ps, ys = c.position_sigma_m ** 2, c.yaw_sigma_rad ** 2
        return PlanarState(t, x, y, z, math.atan2(math.sin(yaw), math.cos(yaw)), fwd, left,
                           self._wz, (ps, ps, ys), (var_u, var_u, var_w))


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading of the body x axis projected on the horizontal plane (REP 103, z up)."""
    # first column of R(q): body x in the world frame
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r10 = 2.0 * (x * y + w * z)
    return math.atan2(r10, r00)
