"""Offline runs of the tilt filter: vehicle trajectories → simulated IMU → filter → errors.

Used by the tests and benchmarks/bench_tilt.py; no ROS. A `Trajectory` holds what
`ImuSimulator` needs per sample: horizontal position, heading azimuth ψ of the horizontal
projection of body x, surface speed v, v̇ and ψ̇.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

from gr_membrane_model.core.imu_model import body_frames, ImuNoise, ImuSimulator
from gr_membrane_model.core.membrane_profile import MembraneProfile
import numpy as np

from .estimator import TiltFilter


@dataclass
class Trajectory:
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    v_mps: np.ndarray
    dv_dt_mps2: np.ndarray
    heading_rate_radps: np.ndarray

    @property
    def r_m(self) -> np.ndarray:
        return np.hypot(self.x_m, self.y_m)

    def __len__(self) -> int:
        return len(self.t_s)

    def then(self, other: 'Trajectory') -> 'Trajectory':
        """This trajectory followed by `other` (its times shifted to follow on)."""
        dt = self.t_s[1] - self.t_s[0] if len(self) > 1 else 0.0
        shift = self.t_s[-1] + dt - other.t_s[0]
        return Trajectory(*(np.concatenate([a, b + (shift if i == 0 else 0.0)])
                            for i, (a, b) in enumerate(zip(self._fields(), other._fields()))))

    def _fields(self):
        return (self.t_s, self.x_m, self.y_m, self.heading_rad, self.v_mps, self.dv_dt_mps2,
                self.heading_rate_radps)


def rest(x_m: float, y_m: float, heading_rad: float, t_s: float, rate_hz: float) -> Trajectory:
    """Standing still (start-up bias estimation)."""
    n = max(int(round(t_s * rate_hz)), 1)
    z = np.zeros(n)
    return Trajectory(np.arange(n) / rate_hz, z + x_m, z + y_m, z + heading_rad, z, z, z)


def spin_in_place(x_m: float, y_m: float, omega_radps: float, t_s: float,
                  rate_hz: float, heading0_rad: float = 0.0) -> Trajectory:
    n = max(int(round(t_s * rate_hz)), 1)
    t = np.arange(n) / rate_hz
    z = np.zeros(n)
    return Trajectory(t, z + x_m, z + y_m, heading0_rad + omega_radps * t, z, z,
                      z + omega_radps)


def circle(membrane: MembraneProfile, r_m: float, v_mps: float, t_s: float,
           rate_hz: float, ccw: bool = True, phi0_rad: float = 0.0) -> Trajectory:
    """A steady tangential orbit of horizontal radius r at surface speed v."""
    n = max(int(round(t_s * rate_hz)), 1)
    t = np.arange(n) / rate_hz
    sign = 1.0 if ccw else -1.0
    omega = sign * v_mps / r_m              # tangential: horizontal speed = surface speed
    phi = phi0_rad + omega * t
    z = np.zeros(n)
    return Trajectory(t, r_m * np.cos(phi), r_m * np.sin(phi), phi + sign * math.pi / 2,
                      z + v_mps, z, z + omega)


def radial_leg(membrane: MembraneProfile, r0_m: float, r1_m: float, a_mps2: float,
               rate_hz: float, phi_rad: float = 0.0) -> Trajectory:
    """Straight along the meridian from r0 to r1: accelerate at a_mps2 (surface), then brake at
    the same rate to stop at r1 (v̇ ≠ 0 throughout; the heading is radial, ψ̇ = 0)."""
    from scipy.integrate import solve_ivp
    sign = 1.0 if r1_m > r0_m else -1.0
    # surface arc length between r0 and r1: ∫ Ψ dr
    rr = np.linspace(r0_m, r1_m, 2001)
    length = abs(float(np.trapezoid(np.asarray(membrane.psi(rr)), rr)))
    t_half = math.sqrt(length / a_mps2)

    def speed(t):
        return a_mps2 * np.where(t < t_half, t, np.maximum(2 * t_half - t, 0.0))

    def accel(t):
        return np.where(t < t_half, a_mps2, np.where(t < 2 * t_half, -a_mps2, 0.0))

    def fun(t, y):
        return [sign * float(speed(t)) / float(membrane.psi(y[0]))]   # ṙ = v / Ψ

    t = np.arange(0.0, 2 * t_half, 1.0 / rate_hz)
    sol = solve_ivp(fun, (0.0, 2 * t_half), [r0_m], t_eval=t, rtol=1e-10, atol=1e-12,
                    max_step=0.01)
    r = sol.y[0]
    heading = phi_rad if sign > 0 else phi_rad + math.pi
    z = np.zeros_like(t)
    return Trajectory(t, r * math.cos(phi_rad), r * math.sin(phi_rad), z + heading, speed(t),
                      accel(t), z)


def vehicle_trajectory(source, membrane: MembraneProfile, r0_m: float, heading_rad: float,
                       t_end_s: float, rate_hz: float) -> Trajectory:
    """The programmed vehicle (P1's `simulate_vehicle`, v(r), k(r) of a Program or tables).

    simulate_vehicle integrates the horizontal (Ψ = 1) law ẋ = v cos ψ; the surface speed the
    wheels hold is then v_s = v |X| with |X| = √(1 + (z' cos θ_h)²), so that v_s x_b projects on
    the same horizontal velocity.
    """
    from gr_membrane_model.core.dynamics import simulate_vehicle, speed_and_turning, vehicle_rhs
    res = simulate_vehicle(source, r0_m, heading_rad, t_end_s=t_end_s, rtol=1e-9,
                           dense_output=True)
    rhs = vehicle_rhs(source)
    v_of, _k, r_lo, r_hi = speed_and_turning(source)
    t = np.arange(0.0, float(res.t[-1]), 1.0 / rate_hz)

    def surface_speed(tt):
        x, y, psi = res.sol(tt)
        r = np.hypot(x, y)
        with np.errstate(invalid='ignore', divide='ignore'):
            ct = np.where(r > 0, (x * np.cos(psi) + y * np.sin(psi)) / r, 0.0)
        vh = v_of(np.clip(r, r_lo, r_hi))
        return vh * np.sqrt(1.0 + (np.asarray(membrane.dz_dr(r)) * ct) ** 2)

    x, y, psi = res.sol(t)
    n = len(t)
    dpsi = rhs(0.0, np.concatenate([x, y, psi]))[2 * n:]
    h = 1e-4
    tp, tm = np.minimum(t + h, res.t[-1]), np.maximum(t - h, 0.0)
    dv = (surface_speed(tp) - surface_speed(tm)) / (tp - tm)
    return Trajectory(t, x, y, psi, surface_speed(t), dv, dpsi)


def true_theta(membrane: MembraneProfile, traj: Trajectory) -> np.ndarray:
    """In-surface heading from the outward radial: cos θ = x_b·e_r, sin θ = x_b·(z_b × e_r)."""
    rot, _ = body_frames(membrane, traj.x_m, traj.y_m, traj.heading_rad)
    r = traj.r_m
    gam = np.asarray(membrane.gamma_rad(r))
    ux, uy = traj.x_m / np.maximum(r, 1e-12), traj.y_m / np.maximum(r, 1e-12)
    e_r = np.stack([ux * np.cos(gam), uy * np.cos(gam), np.sin(gam)], axis=-1)
    xb, zb = rot[..., 0], rot[..., 2]
    e_phi = np.cross(zb, e_r)
    return np.arctan2(np.sum(xb * e_phi, axis=-1), np.sum(xb * e_r, axis=-1))


@dataclass
class OfflineRun:
    t_s: np.ndarray
    r_true_m: np.ndarray
    theta_true_rad: np.ndarray
    gamma_true_rad: np.ndarray
    r_m: np.ndarray
    theta_rad: np.ndarray
    sigma_r_m: np.ndarray
    gamma_meas_rad: np.ndarray
    theta_horizontal_rad: np.ndarray     # the published yaw (physics.md θ)
    theta_horizontal_true_rad: np.ndarray
    filter: TiltFilter  # noqa: A003 - the filter that produced the run

    def mask(self, t_min_s: float = 0.0, r_lo_m: float = 0.0, r_hi_m: float = math.inf):
        return (self.t_s >= t_min_s) & (self.r_true_m >= r_lo_m) & (self.r_true_m <= r_hi_m)

    def r_rms_m(self, m) -> float:
        return float(np.sqrt(np.mean((self.r_m - self.r_true_m)[m] ** 2)))

    def theta_rms_rad(self, m) -> float:
        d = np.angle(np.exp(1j * (self.theta_rad - self.theta_true_rad)))
        return float(np.sqrt(np.mean(d[m] ** 2)))

    def theta_horizontal_rms_rad(self, m) -> float:
        d = np.angle(np.exp(1j * (self.theta_horizontal_rad - self.theta_horizontal_true_rad)))
        return float(np.sqrt(np.mean(d[m] ** 2)))

    def gamma_bias_rad(self, m) -> float:
        return float(np.mean((self.gamma_meas_rad - self.gamma_true_rad)[m]))


def simulate_imu(membrane: MembraneProfile, traj: Trajectory, noise: ImuNoise | None = None,
                 mount_rpy_rad=(0.0, 0.0, 0.0)):
    sim = ImuSimulator(membrane, noise, mount_rpy_rad)
    return sim.sample_batch(traj.x_m, traj.y_m, traj.heading_rad, traj.v_mps, traj.dv_dt_mps2,
                            traj.heading_rate_radps)


def run_filter(tilt: TiltFilter, traj: Trajectory, accel, gyro, t0_s: float = 0.0,
               speed_scale: float = 1.0, drop=None) -> OfflineRun:
    """Feed every sample (except indices where drop[i] is true) with the true surface speed
    (× speed_scale, a wheel-odometry scale error) and its derivative."""
    n = len(traj)
    r_est, th_est, sig, gam, th_h = (np.full(n, np.nan) for _ in range(5))
    v, dv, t = traj.v_mps * speed_scale, traj.dv_dt_mps2 * speed_scale, traj.t_s + t0_s
    last = None
    for i in range(n):
        if drop is not None and drop[i]:
            est = None
        else:
            est = tilt.update(float(t[i]), accel[i], gyro[i], float(v[i]), float(dv[i]))
        last = est or last
        if last is not None:
            r_est[i], th_est[i] = last.r_m, last.theta_rad
            sig[i], gam[i] = math.sqrt(max(last.var_r_m2, 0.0)), last.gamma_meas_rad
            th_h[i] = last.theta_horizontal_rad
    m = membrane_of(tilt)
    return OfflineRun(t_s=t, r_true_m=traj.r_m, theta_true_rad=true_theta(m, traj),
                      gamma_true_rad=np.asarray(m.gamma_rad(traj.r_m)), r_m=r_est,
                      theta_rad=th_est, sigma_r_m=sig, gamma_meas_rad=gam,
                      theta_horizontal_rad=th_h,
                      theta_horizontal_true_rad=np.angle(np.exp(1j * (
                          traj.heading_rad - np.arctan2(traj.y_m, traj.x_m)))),
                      filter=tilt)


def membrane_of(tilt: TiltFilter) -> MembraneProfile:
    return tilt.membrane
