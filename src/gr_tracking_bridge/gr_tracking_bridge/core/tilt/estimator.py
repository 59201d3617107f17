"""Tilt IMU → (r, θ): kinematic compensation, AHRS, slope and heading, EKF on [r, θ].

Pipeline per IMU sample (imu_tilt_and_control.md §2–§6):
1. sensor → base_link: f = R_mount f_imu, ω = R_mount ω_imu; gyro bias subtracted (start-up
   stationary mean, then a slow stationary update).
2. compensation: f_g = f − a_kin, a_kin = (v̇, ω_z v, −ω_y v) (IMU at the base_link origin).
3. attitude: imufusion AHRS on (ω in °/s, f_g in g); g_b = its gravity direction (body frame).
4. γ = atan2(hypot(g_x, g_y), g_z); β = atan2(−g_y, −g_x); θ = wrap(π − β).
5. EKF on x = [r, θ]: predict ṙ = v cos θ cos γ(r), θ̇ = ω_z − v sin θ cos γ(r) / max(r, r_min);
   update z = [γ, θ], h(x) = [γ(r), θ] from the membrane profile (no table inversion);
   θ row dropped when γ < γ_min; χ² gating; dt from stamps clamped; P inflated on gaps.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math

from gr_membrane_model.core.imu_model import mount_rotation
from gr_membrane_model.core.membrane_profile import MembraneProfile
import imufusion
import numpy as np

from .params import TiltFilterParams

_DEG_PER_RAD = 180.0 / math.pi
TIME_JUMP_S = 1.0      # a stamp this far behind the last one resets the filter


def wrap_pi(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return math.atan2(math.sin(a), math.cos(a))


def kinematic_acceleration(v_mps: float, dv_dt_mps2: float, omega_b) -> tuple:
    """a_kin = v̇ x̂ + ω × (v x̂) = (v̇, ω_z v, −ω_y v) in the body frame [m/s²]."""
    return (dv_dt_mps2, omega_b[2] * v_mps, -omega_b[1] * v_mps)


def slope_and_heading(g_b) -> tuple[float, float]:
    """(γ, θ) from the gravity direction in the body frame (pointing away from the Earth).

    γ = atan2(hypot(g_x, g_y), g_z); downslope bearing β = atan2(−g_y, −g_x) (CCW from body x);
    θ = wrap(π − β), the heading from the outward radial, CCW positive.
    """
    gx, gy, gz = float(g_b[0]), float(g_b[1]), float(g_b[2])
    gamma = math.atan2(math.hypot(gx, gy), gz)
    beta = math.atan2(-gy, -gx)
    return gamma, wrap_pi(math.pi - beta)


def surface_to_horizontal_heading(theta_rad: float, gamma_rad: float) -> tuple[float, float]:
    """(θ_h, dθ_h/dθ): the in-surface heading from the outward meridian, projected on the
    horizontal plane. With x_b = (h, z′ cos θ_h)/|X| and e_r = (r̂, z′)/Ψ:
    cos θ = cos θ_h Ψ/|X|, sin θ = sin θ_h/|X|, so tan θ_h = Ψ tan θ (Ψ = 1/cos γ)."""
    psi = 1.0 / math.cos(gamma_rad)
    s, c = math.sin(theta_rad), math.cos(theta_rad)
    th_h = math.atan2(psi * s, c)
    return th_h, psi / (c * c + psi * psi * s * s)


class SlopeTable:
    """γ(r) and γ′(r) of a membrane profile on a uniform grid, for fast lookups in the EKF."""

    def __init__(self, membrane: MembraneProfile, n: int = 1201):
        self.r_max_m = float(membrane.radius_m)
        self.r_m = np.linspace(0.0, self.r_max_m, n)
        self.dr = float(self.r_m[1] - self.r_m[0])
        self.gamma_rad = np.asarray(membrane.gamma_rad(self.r_m), dtype=float)
        # γ′ = z'' / (1 + z'²), analytic from the profile's interpolant
        dz = np.asarray(membrane.dz_dr(self.r_m), dtype=float)
        self.dgamma_dr = np.asarray(membrane.d2z_dr2(self.r_m), dtype=float) / (1.0 + dz * dz)
        self._g = self.gamma_rad.tolist()
        self._dg = self.dgamma_dr.tolist()
        self._n = n

    def lookup(self, r_m: float) -> tuple[float, float]:
        """(γ(r), γ′(r)) by linear interpolation; r clamped to the table."""
        u = min(max(r_m, 0.0), self.r_max_m) / self.dr
        i = min(int(u), self._n - 2)
        w = u - i
        g, dg = self._g, self._dg
        return g[i] + w * (g[i + 1] - g[i]), dg[i] + w * (dg[i + 1] - dg[i])

    def invert(self, gamma_rad: float, near_r_m: float | None = None) -> float:
        """A radius with γ(r) ≈ gamma_rad (the closest to near_r_m among near-ties)."""
        err = np.abs(self.gamma_rad - gamma_rad)
        if near_r_m is not None:
            err = err + 1e-3 * np.abs(self.r_m - near_r_m)
        return float(self.r_m[int(np.argmin(err))])


@dataclass
class TiltEstimate:
    """One output of the filter (azimuth-free: the robot on +x at r, heading θ).

    theta_rad is the EKF state, the heading measured in the surface (angle between body x and
    the outward meridian tangent); theta_horizontal_rad is the same heading projected on the
    horizontal plane, the θ of physics.md and the controller (sin θ = r φ̇ / v_h):
    tan θ_h = Ψ tan θ, Ψ = √(1 + z′²). var/cov_*_horizontal carry the covariance through it.
    """

    t_s: float
    r_m: float
    theta_rad: float
    var_r_m2: float
    var_theta_rad2: float
    cov_r_theta: float
    theta_horizontal_rad: float
    var_theta_horizontal_rad2: float
    cov_r_theta_horizontal: float
    gamma_meas_rad: float
    gamma_model_rad: float
    theta_meas_rad: float
    v_mps: float
    omega_z_radps: float
    initialized: bool
    updated: bool


@dataclass
class TiltCounters:
    samples: int = 0
    nonfinite: int = 0
    out_of_order: int = 0
    gaps: int = 0
    ahrs_rejected: int = 0
    gated_2dof: int = 0
    gated_1dof: int = 0
    theta_row_dropped: int = 0
    updates: int = 0
    resets: int = 0
    time_jumps: int = 0
    nis_sum: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def nis_mean(self) -> float:
        return self.nis_sum / self.updates if self.updates else float('nan')


class RThetaEkf:
    """EKF on x = [r, θ] (imu_tilt_and_control.md §4), on Python floats (2×2 closed forms).

    `x` and `P` are numpy views built on demand; the state lives in r, th, p00, p01, p11.
    """

    def __init__(self, table: SlopeTable, params: TiltFilterParams):
        self.table = table
        self.p = params
        self.r, self.th = 0.0, 0.0
        self.p00, self.p01, self.p11 = params.initial_sigma_r_m ** 2, 0.0, math.pi ** 2
        self.initialized = False

    @property
    def x(self) -> np.ndarray:
        return np.array([self.r, self.th])

    @property
    def P(self) -> np.ndarray:
        return np.array([[self.p00, self.p01], [self.p01, self.p11]])

    def initialize(self, r_m: float, theta_rad: float, var_r: float, var_theta: float) -> None:
        self.r = min(max(r_m, 0.0), self.table.r_max_m)
        self.th = wrap_pi(theta_rad)
        self.p00, self.p01, self.p11 = var_r, 0.0, var_theta
        self.initialized = True

    def predict(self, dt_s: float, v_mps: float, omega_z_radps: float,
                moving: bool = True) -> None:
        r, th = self.r, self.th
        gam, _ = self.table.lookup(r)
        c = math.cos(gam)
        s_th, c_th = math.sin(th), math.cos(th)
        r_eff = max(r, self.p.r_min_m)
        # x⁻ = x + Δt f(x + Δt/2 f(x)),  f = [v cos θ cos γ, ω_z − v sin θ cos γ / r]
        r_m = r + 0.5 * dt_s * v_mps * c_th * c
        th_m = th + 0.5 * dt_s * (omega_z_radps - v_mps * s_th * c / r_eff)
        c_m = math.cos(self.table.lookup(r_m)[0])
        self.r = min(max(r + dt_s * v_mps * math.cos(th_m) * c_m, 0.0), self.table.r_max_m)
        self.th = wrap_pi(th + dt_s * (omega_z_radps - v_mps * math.sin(th_m) * c_m
                                       / max(r_m, self.p.r_min_m)))
        # F = I + Δt [[0, −v c sin θ], [v c sin θ / r², −v c cos θ / r]]
        f01 = -dt_s * v_mps * c * s_th
        f10 = dt_s * v_mps * c * s_th / (r_eff * r_eff) if r > self.p.r_min_m else 0.0
        f11 = 1.0 - dt_s * v_mps * c * c_th / r_eff
        a, b, d = self.p00, self.p01, self.p11
        fp00, fp01 = a + f01 * b, b + f01 * d
        fp10, fp11 = f10 * a + f11 * b, f10 * b + f11 * d
        # P⁻ = F P Fᵀ + Q,  Q = diag(q_r², q_θ²) Δt (q_r only while the robot can move: a robot
        # held still does not change its radius, so its estimate must not drift)
        self.p00 = fp00 + fp01 * f01 + (self.p.q_r_mps ** 2 * dt_s if moving else 0.0)
        self.p01 = fp00 * f10 + fp01 * f11
        self.p11 = fp10 * f10 + fp11 * f11 + self.p.q_theta_radps ** 2 * dt_s

    def inflate(self, var_r: float, var_theta: float) -> None:
        """A dropout: grow P by what the robot could have done meanwhile."""
        self.p00 += var_r
        self.p11 += var_theta

    def update(self, gamma_meas: float, theta_meas: float | None, var_gamma: float,
               var_theta: float | None) -> tuple[bool, float, int]:
        """One correction; returns (applied, d², rows). θ row omitted when theta_meas is None."""
        g_r, h = self.table.lookup(self.r)
        a, b, d = self.p00, self.p01, self.p11
        y0 = gamma_meas - g_r                              # y = z − h(x)
        if theta_meas is None:
            # H = [γ′, 0]: S = γ′² P₀₀ + R_γ, K = P Hᵀ / S
            s = h * h * a + var_gamma
            d2 = y0 * y0 / s                               # d² = yᵀ S⁻¹ y
            if d2 > self.p.gate_chi2_1dof:
                return False, d2, 1
            k0, k1 = a * h / s, b * h / s
            self.r += k0 * y0
            self.th += k1 * y0
            # P = P − K S Kᵀ
            self.p00, self.p01, self.p11 = a - k0 * k0 * s, b - k0 * k1 * s, d - k1 * k1 * s
            rows = 1
        else:
            y1 = wrap_pi(theta_meas - self.th)
            # H = [[γ′, 0], [0, 1]];  M = P Hᵀ;  S = H P Hᵀ + R
            m00, m01, m10, m11 = a * h, b, b * h, d
            s00, s01, s11 = h * h * a + var_gamma, h * b, d + var_theta
            det = s00 * s11 - s01 * s01
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det          # S⁻¹
            d2 = y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1)
            if d2 > self.p.gate_chi2_2dof:
                return False, d2, 2
            # K = M S⁻¹;  x += K y;  P −= K Mᵀ
            k00, k01 = m00 * i00 + m01 * i01, m00 * i01 + m01 * i11
            k10, k11 = m10 * i00 + m11 * i01, m10 * i01 + m11 * i11
            self.r += k00 * y0 + k01 * y1
            self.th += k10 * y0 + k11 * y1
            self.p00 = a - (k00 * m00 + k01 * m01)
            self.p01 = b - (k00 * m10 + k01 * m11)
            self.p11 = d - (k10 * m10 + k11 * m11)
            rows = 2
        self.r = min(max(self.r, 0.0), self.table.r_max_m)
        self.th = wrap_pi(self.th)
        return True, d2, rows


class TiltFilter:
    """The whole pipeline; `update()` once per IMU sample, with the current speed input."""

    def __init__(self, membrane: MembraneProfile, params: TiltFilterParams | None = None):
        self.p = params if params is not None else TiltFilterParams()
        self.membrane = membrane
        self.g_mps2 = float(membrane.g_mps2)
        self.table = SlopeTable(membrane)
        self._mount = mount_rotation(self.p.mount_rpy_rad)
        self._mount_is_identity = bool(np.allclose(self._mount, np.eye(3)))
        self.counters = TiltCounters()
        self.reset()

    def reset(self) -> None:
        """Back to the start-up state (bias, attitude, EKF); the counters are kept."""
        self.ekf = RThetaEkf(self.table, self.p)
        self.gyro_bias_radps = np.zeros(3)
        self._bias_sum = np.zeros(3)
        self._bias_n = 0
        self._accel_sum = np.zeros(3)
        self._attitude_from_rest = False
        self._t0: float | None = None
        self._t_prev: float | None = None
        self._dt_nominal = 1.0 / self.p.imu_rate_hz
        self._dt_max = self.p.gap_factor / self.p.imu_rate_hz
        self._consecutive_gated = 0
        self._prev_input: tuple[float, float] | None = None
        self.ahrs = imufusion.Ahrs()
        self.ahrs.set_settings(imufusion.AhrsSettings(
            sample_rate=int(round(self.p.imu_rate_hz)), convention=imufusion.CONVENTION_NWU,
            gain=self.p.ahrs_gain, gyroscope_range=2000.0,
            acceleration_rejection=self.p.acceleration_rejection_deg, magnetic_rejection=0.0,
            rejection_timeout=int(round(self.p.rejection_timeout_s * self.p.imu_rate_hz))))
        self.last: TiltEstimate | None = None

    def initial_surface_theta(self, r_m: float) -> float:
        """The operator's start heading (horizontal, physics.md) as the EKF's surface heading:
        tan θ_s = tan θ_h / Ψ."""
        th_h = self.p.initial_theta_rad
        psi = 1.0 / math.cos(self.table.lookup(r_m)[0])
        return math.atan2(math.sin(th_h), math.cos(th_h) * psi)

    def gate_open(self, est: 'TiltEstimate | None' = None) -> bool:
        """The covariance gate: the estimate is trustworthy (σ_r, σ_θ within the gates)."""
        est = self.last if est is None else est
        if est is None or not est.initialized:
            return False
        p = self.p
        return ((p.gate_sigma_r_m <= 0 or est.var_r_m2 <= p.gate_sigma_r_m ** 2)
                and (p.gate_sigma_theta_rad <= 0
                     or est.var_theta_horizontal_rad2 <= p.gate_sigma_theta_rad ** 2))

    @property
    def in_startup(self) -> bool:
        return self._t0 is None or (self._t_prev - self._t0) < self.p.startup_bias_s

    def _set_attitude(self, accel) -> None:
        """AHRS attitude from one gravity direction (yaw 0): R = Ry(pitch) Rx(roll), R ĝ = ẑ.

        Replaces imufusion's 3 s start-up ramp: the filter starts from the (mean) reading."""
        gx, gy, gz = (float(a) for a in accel)
        n = math.sqrt(gx * gx + gy * gy + gz * gz)
        if not n > 0:
            return
        roll = math.atan2(gy, gz)
        pitch = math.atan2(-gx, math.hypot(gy, gz))
        cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), \
            math.sin(pitch / 2)
        self.ahrs.set_quaternion(np.array([cp * cr, cp * sr, sp * cr, -sp * sr]))   # w x y z

    def _learn_bias(self, gyro: np.ndarray, stationary: bool, dt: float) -> None:
        # |ω − b| small and a zero command: the robot is still, the gyro reads its bias
        if not stationary or float(np.linalg.norm(gyro - self.gyro_bias_radps)) > \
                self.p.stationary_gyro_radps:
            return
        if self.in_startup:
            self._bias_sum += gyro
            self._bias_n += 1
            self.gyro_bias_radps = self._bias_sum / self._bias_n
            self._accel_sum += self._last_accel
        else:
            self.gyro_bias_radps += (dt / self.p.bias_tau_s) * (gyro - self.gyro_bias_radps)

    def update(self, t_s: float, accel_mps2, gyro_radps, v_mps: float = 0.0,
               dv_dt_mps2: float = 0.0, stationary: bool | None = None) -> TiltEstimate | None:
        """One IMU sample (sensor frame, t_s from its header stamp); returns the estimate, or
        None when the sample is dropped (non-finite, or not newer than the previous one)."""
        c = self.counters
        ax, ay, az = float(accel_mps2[0]), float(accel_mps2[1]), float(accel_mps2[2])
        wx, wy, wz = float(gyro_radps[0]), float(gyro_radps[1]), float(gyro_radps[2])
        if not (math.isfinite(t_s) and math.isfinite(ax + ay + az) and math.isfinite(wx + wy + wz)
                and math.isfinite(v_mps) and math.isfinite(dv_dt_mps2)):
            c.nonfinite += 1
            return None
        if self._t_prev is not None and t_s < self._t_prev - TIME_JUMP_S:
            c.time_jumps += 1               # the clock went back (sim restart, bag loop)
            self.reset()
        if self._t_prev is not None and t_s <= self._t_prev:
            c.out_of_order += 1
            return None
        c.samples += 1
        gap = False
        first = self._t_prev is None
        if first:
            dt = self._dt_nominal
            self._t0 = t_s
        else:
            dt = t_s - self._t_prev
            if dt > self._dt_max:
                gap = True
                c.gaps += 1
        self._t_prev = t_s
        if not self._mount_is_identity:     # sensor axes → base_link
            m = self._mount
            ax, ay, az = (m[0, 0] * ax + m[0, 1] * ay + m[0, 2] * az,
                          m[1, 0] * ax + m[1, 1] * ay + m[1, 2] * az,
                          m[2, 0] * ax + m[2, 1] * ay + m[2, 2] * az)
            wx, wy, wz = (m[0, 0] * wx + m[0, 1] * wy + m[0, 2] * wz,
                          m[1, 0] * wx + m[1, 1] * wy + m[1, 2] * wz,
                          m[2, 0] * wx + m[2, 1] * wy + m[2, 2] * wz)
        if stationary is None:
            stationary = abs(v_mps) < 1e-6
        if first:
            self._set_attitude((ax, ay, az))
            self.ahrs.skip_startup()
        if stationary:
            self._last_accel = (ax, ay, az)
            self._learn_bias(np.array([wx, wy, wz]), stationary, min(dt, self._dt_max))
        if not self._attitude_from_rest and not self.in_startup:
            self._attitude_from_rest = True
            if self._bias_n > 0 and stationary:   # still at rest: the mean reading is the best
                # start attitude
                self._set_attitude(self._accel_sum / self._bias_n)
        b = self.gyro_bias_radps
        omega = (wx - b[0], wy - b[1], wz - b[2])
        if self.p.compensate:
            kx, ky, kz = kinematic_acceleration(v_mps, dv_dt_mps2, omega)
            ax, ay, az = ax - kx, ay - ky, az - kz          # f_g = f − a_kin
        step = self._dt_nominal if gap else dt
        self.ahrs.set_sample_period(step)
        k = _DEG_PER_RAD
        g_inv = 1.0 / self.g_mps2
        self.ahrs.update_no_magnetometer(np.array([omega[0] * k, omega[1] * k, omega[2] * k]),
                                         np.array([ax * g_inv, ay * g_inv, az * g_inv]))
        gamma_m, theta_m = slope_and_heading(self.ahrs.get_gravity())
        ignored = self.ahrs.get_internal_states().accelerometer_ignored
        startup = self.in_startup or self.ahrs.get_flags().startup
        ekf = self.ekf
        updated = False
        if ekf.initialized:
            # inputs at the interval's midpoint (mean of this and the previous sample) and a
            # midpoint state step: the Euler step at the new sample's rates ran dt/2 ahead
            # (at 50 Hz on a 10 s orbit: r RMS 7.5 → 4 mm, θ 1.7° → 0.8°)
            pv, pw = self._prev_input if self._prev_input is not None else (v_mps, omega[2])
            ekf.predict(step, 0.5 * (v_mps + pv), 0.5 * (omega[2] + pw),
                        moving=not stationary)
            if gap:
                gap_s = dt
                ekf.inflate((self.p.gap_sigma_r_mps * gap_s) ** 2,
                            (self.p.gap_sigma_theta_radps * gap_s) ** 2)
        if ignored:
            c.ahrs_rejected += 1
        elif not startup:
            var_gamma = self.p.sigma_gamma_rad ** 2
            theta_row = gamma_m >= self.p.gamma_min_rad
            sin_g = max(math.sin(gamma_m), 1e-6)
            var_theta = (self.p.sigma_h / sin_g) ** 2         # σ_θ ≈ σ_h / sin γ
            if not ekf.initialized:
                r0 = self.p.initial_r_m if self.p.initial_r_m >= 0 else \
                    self.table.invert(gamma_m)
                th0, var_th0 = (theta_m, var_theta) if theta_row else (0.0, math.pi ** 2)
                if abs(self.p.initial_theta_rad) <= math.pi:      # the operator's known start
                    th0 = self.initial_surface_theta(r0)
                    var_th0 = self.p.initial_sigma_theta_rad ** 2
                ekf.initialize(r0, th0, self.p.initial_sigma_r_m ** 2, var_th0)
            else:
                if not theta_row:
                    c.theta_row_dropped += 1
                applied, d2, rows = ekf.update(gamma_m, theta_m if theta_row else None,
                                               var_gamma, var_theta if theta_row else None)
                if applied:
                    updated = True
                    c.updates += 1
                    c.nis_sum += d2
                    self._consecutive_gated = 0
                else:
                    if rows == 2:
                        c.gated_2dof += 1
                    else:
                        c.gated_1dof += 1
                    self._consecutive_gated += 1
                    if self._consecutive_gated >= self.p.gate_reset_count:
                        c.resets += 1
                        self._consecutive_gated = 0
                        ekf.initialize(self.table.invert(gamma_m, ekf.r),
                                       theta_m if theta_row else ekf.th,
                                       self.p.initial_sigma_r_m ** 2,
                                       var_theta if theta_row else math.pi ** 2)
        self._prev_input = (v_mps, omega[2])
        r, th = ekf.r, ekf.th
        th_h, dth = surface_to_horizontal_heading(th, self.table.lookup(r)[0])
        est = TiltEstimate(
            t_s=t_s, r_m=r, theta_rad=th, var_r_m2=ekf.p00,
            var_theta_rad2=ekf.p11, cov_r_theta=ekf.p01, theta_horizontal_rad=th_h,
            var_theta_horizontal_rad2=dth * dth * ekf.p11, cov_r_theta_horizontal=dth * ekf.p01,
            gamma_meas_rad=gamma_m, gamma_model_rad=self.table.lookup(r)[0],
            theta_meas_rad=theta_m, v_mps=v_mps, omega_z_radps=omega[2],
            initialized=ekf.initialized, updated=updated)
        self.last = est
        return est


class SpeedInput:
    """Turns a stream of (stamp, speed) commands or odometry into v and dv/dt at IMU times.

    A first-order low-pass of time constant tau_s stands in for the drive's response:
    v̇ = (v_in − v)/τ, v ← v + v̇ Δt. With tau_s = 0 the input is used as it is and v̇ = 0.
    An input older than timeout_s counts as v_in = 0 (the drive brakes on stale commands).
    |v̇| is capped at max_accel_mps2 (what the drive can do).
    """

    def __init__(self, tau_s: float, timeout_s: float, max_accel_mps2: float = math.inf):
        self.tau_s = tau_s
        self.max_accel_mps2 = max_accel_mps2
        self.timeout_s = timeout_s
        self.v_in = 0.0
        self.omega_in = 0.0
        self.t_in: float | None = None
        self.v = 0.0
        self.dv = 0.0
        self._t: float | None = None

    def set(self, t_s: float, v_mps: float, omega_radps: float = 0.0) -> bool:  # noqa: A003
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps) and math.isfinite(t_s)):
            return False
        self.v_in, self.omega_in, self.t_in = v_mps, omega_radps, t_s
        return True

    def at(self, t_s: float) -> tuple[float, float, bool]:
        """(v, v̇, commanded-stationary) at time t_s."""
        # stale: too old, or from before a clock jump back (stamped well in the future)
        stale = (self.t_in is None or (t_s - self.t_in) > self.timeout_s
                 or (self.t_in - t_s) > TIME_JUMP_S)
        target = 0.0 if stale else self.v_in
        omega = 0.0 if stale else self.omega_in
        if self.tau_s <= 0.0:
            self.v, self.dv = target, 0.0
        else:
            dt = 0.0 if self._t is None else min(max(t_s - self._t, 0.0), 1.0)
            lim = self.max_accel_mps2
            self.dv = min(max((target - self.v) / self.tau_s, -lim), lim)
            a = 1.0 - math.exp(-dt / self.tau_s)
            step = (target - self.v) * a
            self.v += min(max(step, -lim * dt), lim * dt)
        self._t = t_s
        stationary = abs(target) < 1e-6 and abs(omega) < 1e-6 and abs(self.v) < 1e-3
        return self.v, self.dv, stationary
