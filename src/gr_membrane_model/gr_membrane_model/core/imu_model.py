"""The IMU on the robot on the membrane: attitude, specific force and angular velocity.

The robot sits on the axisymmetric surface z(r) of a `MembraneProfile`. Its body frame is FLU
(REP 103): z_b is the unit surface normal, x_b the heading, tangent to the surface,
y_b = z_b × x_b.
The heading is given as the azimuth ψ (CCW from membrane +x) of the horizontal projection of x_b.

With p = (x, y), ∇z = z'(r) r̂ and the Hessian of z, H = z'' r̂ r̂ᵀ + (z'/r)(I − r̂ r̂ᵀ):

    N = (−∇z, 1),            z_b = N / |N|              (surface normal)
    X = (h, ∇z·h),           x_b = X / |X|,  h = (cos ψ, sin ψ)
    ṗ = v h / |X|            (the horizontal part of v x_b)
    Ṅ = (−H ṗ, 0),           Ẋ = (ḣ, (H ṗ)·h + ∇z·ḣ),   ḣ = ψ̇ (−sin ψ, cos ψ)
    d(u/|u|)/dt = (I − û ûᵀ) u̇ / |u|
    ω_b = (ẏ_b·z_b, ż_b·x_b, ẋ_b·y_b)                  (ė_i = ω × e_i)

The kinematic acceleration of the base_link origin moving at speed v along x_b is
a = v̇ x_b + v ẋ_b, i.e. a_b = (v̇, v ω_z, −v ω_y) in the body frame, and the accelerometer
reads the specific force (REP 145: gravity included, +g on z at rest on a flat floor)

    f_b = a_b + g Rᵀ ẑ.

The IMU is at the base_link origin (no lever arm); its sensor axes are rotated from base_link by
`mount_rpy_rad` (R_mount = Rz(yaw) Ry(pitch) Rx(roll)), so it reads R_mountᵀ f_b and R_mountᵀ ω_b.

Noise model (`ImuNoise`): per-sample white noise, a constant bias per axis, saturation at the
range.
The defaults describe a BMI088/ICM-42688-class MEMS IMU sampled at 200 Hz (see `ImuNoise`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np
from scipy.spatial.transform import Rotation

from .membrane_profile import MembraneProfile

G_MPS2 = 9.80665


@dataclass(frozen=True)
class ImuNoise:
    """A MEMS IMU's errors at 200 Hz.

    Defaults (BMI088 / ICM-42688 class, 200 Hz output, ≈ 100 Hz bandwidth):
    - accel_noise_mps2 0.02: white noise σ per sample (≈ 200 µg/√Hz × √100 Hz; BMI088 datasheet
      175 µg/√Hz, ICM-42688 70 µg/√Hz);
    - gyro_noise_radps 0.0025: σ per sample (≈ 0.014 °/s/√Hz × √100 Hz, BMI088);
    - accel_bias_mps2: residual offset after a factory/6-position calibration (≈ 1–3 mg);
      an uncalibrated chip can be ±20 mg, which tilts γ by ≈ 1°: calibrate with
      `gr-calibrate imu-mount`, which absorbs it into the mount angles;
    - gyro_bias_radps: zero-rate offset ≈ 0.2–0.5 °/s (BMI088 ±1 °/s max); the tilt filter
      estimates it at start-up;
    - accel_range_mps2 58.8 (±6 g), gyro_range_radps 34.9 (±2000 °/s): readings saturate there.
    """

    accel_noise_mps2: float = 0.02
    gyro_noise_radps: float = 0.0025
    accel_bias_mps2: tuple = (0.012, -0.008, 0.02)
    gyro_bias_radps: tuple = (0.004, -0.003, 0.006)
    accel_range_mps2: float = 6.0 * G_MPS2
    gyro_range_radps: float = math.radians(2000.0)
    seed: int = 0

    def __post_init__(self):
        for name in ('accel_noise_mps2', 'gyro_noise_radps'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be a finite number >= 0, got {v!r}')
        for name in ('accel_range_mps2', 'gyro_range_radps'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v!r}')
        for name in ('accel_bias_mps2', 'gyro_bias_radps'):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f'{name} must be 3 finite numbers, got {getattr(self, name)!r}')

    @classmethod
    def none(cls) -> 'ImuNoise':
        """Noise-free, bias-free, unsaturated (infinite range): deterministic readings."""
        return cls(accel_noise_mps2=0.0, gyro_noise_radps=0.0, accel_bias_mps2=(0.0, 0.0, 0.0),
                   gyro_bias_radps=(0.0, 0.0, 0.0), accel_range_mps2=math.inf,
                   gyro_range_radps=math.inf)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in the sensor frame, with the noise-free values and the true attitude."""

    linear_acceleration_mps2: np.ndarray
    angular_velocity_radps: np.ndarray
    orientation_xyzw: np.ndarray            # true attitude of the IMU frame → membrane frame
    true_linear_acceleration_mps2: np.ndarray
    true_angular_velocity_radps: np.ndarray
    gamma_rad: float                        # local slope at the robot
    r_m: float
    extra: dict = field(default_factory=dict, repr=False)


def _unit_and_rate(u: np.ndarray, du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(u, axis=-1, keepdims=True)
    uh = u / n
    # d(u/|u|)/dt = (I − û ûᵀ) u̇ / |u|
    return uh, (du - uh * np.sum(uh * du, axis=-1, keepdims=True)) / n


def body_frames(membrane: MembraneProfile, x_m, y_m, heading_rad, v_mps=0.0,
                heading_rate_radps=0.0) -> tuple[np.ndarray, np.ndarray]:
    """(R, Ṙ), shape (N, 3, 3): body axes x_b, y_b, z_b as columns, in the membrane frame."""
    x, y, psi, v, dpsi = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float))
                                               for a in (x_m, y_m, heading_rad, v_mps,
                                                         heading_rate_radps)))
    r = np.hypot(x, y)
    s = np.asarray(membrane.dz_dr(r), dtype=float)
    kappa = np.where(r <= membrane.r_table_m[-1], np.asarray(membrane.d2z_dr2(r), dtype=float),
                     0.0)
    near = r <= 1e-9
    r_safe = np.where(near, 1.0, r)
    ux, uy = np.where(near, 0.0, x / r_safe), np.where(near, 0.0, y / r_safe)
    s_over_r = np.where(near, kappa, s / r_safe)
    c, sn = np.cos(psi), np.sin(psi)
    gx, gy = s * ux, s * uy                                   # ∇z = z' r̂
    big_x = np.stack([c, sn, gx * c + gy * sn], axis=-1)      # X = (h, ∇z·h)
    big_n = np.stack([-gx, -gy, np.ones_like(x)], axis=-1)    # N = (−∇z, 1)
    px = v * c / np.linalg.norm(big_x, axis=-1)               # ṗ = v h / |X|
    py = v * sn / np.linalg.norm(big_x, axis=-1)
    # H ṗ with H = z'' r̂ r̂ᵀ + (z'/r)(I − r̂ r̂ᵀ)
    rp = ux * px + uy * py
    hx = kappa * ux * rp + s_over_r * (px - ux * rp)
    hy = kappa * uy * rp + s_over_r * (py - uy * rp)
    dhx, dhy = -dpsi * sn, dpsi * c
    d_big_x = np.stack([dhx, dhy, hx * c + hy * sn + gx * dhx + gy * dhy], axis=-1)
    d_big_n = np.stack([-hx, -hy, np.zeros_like(x)], axis=-1)
    xb, dxb = _unit_and_rate(big_x, d_big_x)
    zb, dzb = _unit_and_rate(big_n, d_big_n)
    yb = np.cross(zb, xb)
    dyb = np.cross(dzb, xb) + np.cross(zb, dxb)
    return np.stack([xb, yb, zb], axis=-1), np.stack([dxb, dyb, dzb], axis=-1)


def _unit_rate3(u, du):
    n = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    uh = (u[0] / n, u[1] / n, u[2] / n)
    d = uh[0] * du[0] + uh[1] * du[1] + uh[2] * du[2]
    return uh, ((du[0] - uh[0] * d) / n, (du[1] - uh[1] * d) / n, (du[2] - uh[2] * d) / n)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def body_frame(membrane: MembraneProfile, x_m: float, y_m: float, heading_rad: float,
               v_mps: float = 0.0, heading_rate_radps: float = 0.0):
    """(R, Ṙ) of one pose: 3×3, columns x_b, y_b, z_b in the membrane frame.

    The same equations as `body_frames`, on Python floats (≈ 10× faster for one pose)."""
    r = math.hypot(x_m, y_m)
    s = membrane.dz_at(r)
    kappa = membrane.d2z_at(r) if r <= membrane.r_table_m[-1] else 0.0
    if r > 1e-9:
        ux, uy, s_over_r = x_m / r, y_m / r, s / r
    else:
        ux, uy, s_over_r = 0.0, 0.0, kappa
    c, sn = math.cos(heading_rad), math.sin(heading_rad)
    gx, gy = s * ux, s * uy
    big_x = (c, sn, gx * c + gy * sn)
    nx = math.sqrt(1.0 + big_x[2] * big_x[2])
    px, py = v_mps * c / nx, v_mps * sn / nx
    rp = ux * px + uy * py
    hx = kappa * ux * rp + s_over_r * (px - ux * rp)
    hy = kappa * uy * rp + s_over_r * (py - uy * rp)
    dhx, dhy = -heading_rate_radps * sn, heading_rate_radps * c
    xb, dxb = _unit_rate3(big_x, (dhx, dhy, hx * c + hy * sn + gx * dhx + gy * dhy))
    zb, dzb = _unit_rate3((-gx, -gy, 1.0), (-hx, -hy, 0.0))
    yb = _cross(zb, xb)
    a, b = _cross(dzb, xb), _cross(zb, dxb)
    dyb = (a[0] + b[0], a[1] + b[1], a[2] + b[2])
    return np.array([xb, yb, zb]).T, np.array([dxb, dyb, dzb]).T


def _quat_xyzw(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method), w ≥ 0."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        k = 2.0 * math.sqrt(1.0 + tr)
        q = [(m[2, 1] - m[1, 2]) / k, (m[0, 2] - m[2, 0]) / k, (m[1, 0] - m[0, 1]) / k, k / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        k = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [k / 4, (m[0, 1] + m[1, 0]) / k, (m[0, 2] + m[2, 0]) / k, (m[2, 1] - m[1, 2]) / k]
    elif m[1, 1] > m[2, 2]:
        k = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / k, k / 4, (m[1, 2] + m[2, 1]) / k, (m[0, 2] - m[2, 0]) / k]
    else:
        k = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / k, (m[1, 2] + m[2, 1]) / k, k / 4, (m[1, 0] - m[0, 1]) / k]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def mount_rotation(mount_rpy_rad) -> np.ndarray:
    """R_mount (IMU axes in base_link) = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = (float(a) for a in mount_rpy_rad)
    return Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_matrix()


class ImuSimulator:
    """Readings of an IMU at base_link on the robot driving on the membrane."""

    def __init__(self, membrane: MembraneProfile, noise: ImuNoise | None = None,
                 mount_rpy_rad=(0.0, 0.0, 0.0)):
        self.membrane = membrane
        self.noise = noise if noise is not None else ImuNoise()
        self.g_mps2 = float(membrane.g_mps2)
        self._mount = mount_rotation(mount_rpy_rad)
        self._rng = np.random.default_rng(self.noise.seed)
        self._accel_bias = np.asarray(self.noise.accel_bias_mps2, dtype=float)
        self._gyro_bias = np.asarray(self.noise.gyro_bias_radps, dtype=float)

    def true_body_batch(self, x_m, y_m, heading_rad, v_mps, dv_dt_mps2, heading_rate_radps):
        """Noise-free (f_b, ω_b, R) in the base_link frame, shapes (N, 3), (N, 3), (N, 3, 3)."""
        rot, drot = body_frames(self.membrane, x_m, y_m, heading_rad, v_mps, heading_rate_radps)
        # ω_b = (ẏ_b·z_b, ż_b·x_b, ẋ_b·y_b)
        omega = np.stack([np.sum(drot[..., 1] * rot[..., 2], axis=-1),
                          np.sum(drot[..., 2] * rot[..., 0], axis=-1),
                          np.sum(drot[..., 0] * rot[..., 1], axis=-1)], axis=-1)
        v, dv = np.broadcast_arrays(np.atleast_1d(np.asarray(v_mps, dtype=float)),
                                    np.atleast_1d(np.asarray(dv_dt_mps2, dtype=float)))
        v = np.broadcast_to(v, omega.shape[:1])
        dv = np.broadcast_to(dv, omega.shape[:1])
        a_b = np.stack([dv, v * omega[:, 2], -v * omega[:, 1]], axis=-1)   # a = v̇ x_b + v ẋ_b
        f_b = a_b + self.g_mps2 * rot[:, 2, :]                              # f = a + g Rᵀ ẑ
        return f_b, omega, rot

    def true_body(self, x_m, y_m, heading_rad, v_mps, dv_dt_mps2, heading_rate_radps):
        """Noise-free (f_b, ω_b, R) of one pose in the base_link frame."""
        rot, drot = body_frame(self.membrane, x_m, y_m, heading_rad, v_mps, heading_rate_radps)
        omega = np.array([drot[:, 1] @ rot[:, 2], drot[:, 2] @ rot[:, 0],
                          drot[:, 0] @ rot[:, 1]])
        a_b = np.array([dv_dt_mps2, v_mps * omega[2], -v_mps * omega[1]])  # a = v̇ x_b + v ẋ_b
        f_b = a_b + self.g_mps2 * rot[2, :]                                  # f = a + g Rᵀ ẑ
        return f_b, omega, rot

    def _corrupt(self, f_true: np.ndarray, w_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.noise
        f = f_true + self._accel_bias
        w = w_true + self._gyro_bias
        if n.accel_noise_mps2 > 0:
            f = f + self._rng.normal(0.0, n.accel_noise_mps2, f.shape)
        if n.gyro_noise_radps > 0:
            w = w + self._rng.normal(0.0, n.gyro_noise_radps, w.shape)
        return (np.clip(f, -n.accel_range_mps2, n.accel_range_mps2),
                np.clip(w, -n.gyro_range_radps, n.gyro_range_radps))

    def sample(self, x_m: float, y_m: float, heading_rad: float, v_mps: float,
               dv_dt_mps2: float, heading_rate_radps: float) -> ImuSample:
        """One reading. heading_rad: azimuth of the horizontal projection of body x (CCW from
        membrane +x); v_mps: speed along the surface; heading_rate_radps: d(heading)/dt."""
        f_b, omega_b, rot = self.true_body(x_m, y_m, heading_rad, v_mps, dv_dt_mps2,
                                           heading_rate_radps)
        f_true = self._mount.T @ f_b
        w_true = self._mount.T @ omega_b
        f, w = self._corrupt(f_true, w_true)
        q = _quat_xyzw(rot @ self._mount)
        return ImuSample(linear_acceleration_mps2=f, angular_velocity_radps=w,
                         orientation_xyzw=q, true_linear_acceleration_mps2=f_true,
                         true_angular_velocity_radps=w_true,
                         gamma_rad=math.acos(min(1.0, rot[2, 2])),   # z_b · ẑ = cos γ
                         r_m=math.hypot(x_m, y_m))

    def sample_batch(self, x_m, y_m, heading_rad, v_mps, dv_dt_mps2,
                     heading_rate_radps) -> ImuSample:
        """N readings at once (arrays of length N): the same model as `sample`, vectorised;
        every field of the returned ImuSample has a leading axis N."""
        f_b, omega_b, rot = self.true_body_batch(x_m, y_m, heading_rad, v_mps, dv_dt_mps2,
                                                 heading_rate_radps)
        f_true = f_b @ self._mount          # rows: (R_mountᵀ f)ᵀ = fᵀ R_mount
        w_true = omega_b @ self._mount
        f, w = self._corrupt(f_true, w_true)
        q = Rotation.from_matrix(rot @ self._mount).as_quat()
        r = np.hypot(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        return ImuSample(linear_acceleration_mps2=f, angular_velocity_radps=w,
                         orientation_xyzw=q, true_linear_acceleration_mps2=f_true,
                         true_angular_velocity_radps=w_true,
                         gamma_rad=np.asarray(self.membrane.gamma_rad(r)), r_m=r)
