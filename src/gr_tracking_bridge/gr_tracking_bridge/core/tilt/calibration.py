"""Calibration fits behind `gr-calibrate` (ROS-free): membrane z(r), IMU mount, C in k = C g |z'|.

- membrane: static placements or slow passes with OptiTrack heights (x, y, z of the vehicle in
  the membrane frame) → z(r) by a monotone smoothing spline (P2's `fit_measured_profile`), with
  the fit residuals; the paper measured z(r) from the static vehicle's height. If the same rows
  carry IMU readings, the slope γ they imply is compared with the fitted profile's γ(r).
- imu-mount: the robot spins in place (whole turns); the mean of the normalised accelerometer in
  the sensor frame is then R_mountᵀ ẑ (the slope averages out over a turn), so
  pitch = atan2(−ĝ_x, hypot(ĝ_y, ĝ_z)), roll = atan2(ĝ_y, ĝ_z); yaw is not observable from gravity.
  A constant accelerometer bias is absorbed into these angles (as wanted).
- k: a run at constant speed with no commanded turning; the membrane alone turns the vehicle,
  a_n = C g |z'(r)| sin θ (a_n = v ω, left positive); C by least squares through the origin.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

from gr_membrane_model.core.membrane_profile import MembraneProfile
import numpy as np


class CalibrationError(ValueError):
    """The data cannot give the requested calibration; the message says why."""


@dataclass(frozen=True)
class MountCalibration:
    roll_rad: float
    pitch_rad: float
    n_samples: int
    turns: float                 # whole turns seen (from the integrated gyro z), if known
    mean_gravity_imu: tuple      # ĝ mean in the sensor frame

    @property
    def mount_rpy_rad(self) -> tuple:
        return (self.roll_rad, self.pitch_rad, 0.0)


def fit_imu_mount(accel_mps2, gyro_radps=None, dt_s: float | None = None,
                  min_turns: float = 1.0) -> MountCalibration:
    """Mount roll and pitch from a spin in place (rows of accelerometer readings, sensor frame).

    With gyro and dt, the samples are trimmed to whole turns of the integrated yaw (the mean over
    a partial turn keeps part of the slope) and fewer than `min_turns` raises CalibrationError.
    """
    acc = np.asarray(accel_mps2, dtype=float)
    if acc.ndim != 2 or acc.shape[1] != 3 or acc.shape[0] < 10:
        raise CalibrationError(f'need at least 10 accelerometer rows of 3 values, got {acc.shape}')
    acc = acc[np.all(np.isfinite(acc), axis=1)]
    turns = float('nan')
    if gyro_radps is not None and dt_s is not None:
        gyr = np.asarray(gyro_radps, dtype=float)[:len(acc)]
        yaw = np.cumsum(gyr[:, 2]) * dt_s
        turns = abs(float(yaw[-1])) / (2 * math.pi)
        if turns < min_turns:
            raise CalibrationError(f'the spin covers {turns:.2f} turns, need >= {min_turns}: '
                                   'spin in place for longer')
        whole = math.floor(turns) * 2 * math.pi
        n = int(np.searchsorted(np.abs(yaw), whole)) + 1
        acc = acc[:n]
    g_hat = acc / np.linalg.norm(acc, axis=1, keepdims=True)
    m = g_hat.mean(axis=0)
    m = m / np.linalg.norm(m)
    pitch = math.atan2(-m[0], math.hypot(m[1], m[2]))
    roll = math.atan2(m[1], m[2])
    return MountCalibration(roll_rad=roll, pitch_rad=pitch, n_samples=int(len(acc)), turns=turns,
                            mean_gravity_imu=tuple(float(a) for a in m))


@dataclass(frozen=True)
class MembraneFit:
    profile: MembraneProfile
    n_points: int
    residual_rms_m: float
    residual_max_m: float
    gamma_residual_rms_rad: float | None = None
    slope_source: str = 'heights'


def _slope_fit_from_imu(r: np.ndarray, gamma: np.ndarray, z: np.ndarray, radius_m: float,
                        n_knots: int) -> tuple[np.ndarray, np.ndarray]:
    """(r_table, z_table) from static IMU slopes: z'(r) = tan γ binned on the knots, z'(0) = 0,
    integrated outward; the constant matched to the heights by least squares."""
    from scipy.interpolate import PchipInterpolator
    from scipy.stats import binned_statistic
    knots = np.linspace(0.0, radius_m, n_knots)
    edges = np.concatenate([[0.0], 0.5 * (knots[1:] + knots[:-1]), [radius_m]])
    slope, _e, _n = binned_statistic(r, np.tan(gamma), 'median', bins=edges)
    centres, _e, _n = binned_statistic(r, r, 'mean', bins=edges)
    ok = np.isfinite(slope)
    if ok.sum() < 4:
        raise CalibrationError('IMU slopes cover fewer than 4 radial bins: place the robot at '
                               'more radii')
    rc = np.concatenate([[0.0], centres[ok]])
    sc = np.concatenate([[0.0], slope[ok]])                 # z'(0) = 0 by symmetry
    order = np.argsort(rc)
    rc, sc = rc[order], sc[order]
    keep = np.concatenate([[True], np.diff(rc) > 1e-9])
    dz = PchipInterpolator(rc[keep], sc[keep], extrapolate=True)
    fine = np.linspace(0.0, radius_m, 20 * n_knots)
    z_fine = np.concatenate([[0.0], np.cumsum(0.5 * (dz(fine[1:]) + dz(fine[:-1]))
                                              * np.diff(fine))])
    z_knots = np.interp(knots, fine, z_fine)
    offset = float(np.mean(z - np.interp(r, fine, z_fine)))
    return knots, z_knots + offset


def fit_membrane(x_m, y_m, z_m, *, name: str, radius_m: float = 1.2,
                 marker_height_m: float = 0.0, k_coefficient: float = 1.0,
                 n_knots: int = 25, smoothing: float = 1e-4, accel_mps2=None,
                 slope_from: str = 'auto') -> MembraneFit:
    """z(r) from vehicle heights (membrane frame); z of the surface = marker z − marker_height.

    slope_from: 'heights' (monotone smoothing spline of the heights, P2's
    `fit_measured_profile`), 'imu' (static accelerometer slopes γ = atan2(|f_xy|, f_z),
    integrated, offset from the heights: far better slopes, which is what the tilt filter
    needs), or 'auto' (imu when accelerometer rows are given). Accelerometer rows must already
    be in base_link (apply the mount calibration first).
    """
    from gr_membrane_model.core.membrane import fit_measured_profile
    x, y, z = (np.asarray(a, dtype=float) for a in (x_m, y_m, z_m))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    acc = None
    if accel_mps2 is not None:
        acc = np.asarray(accel_mps2, dtype=float)
        ok &= np.all(np.isfinite(acc), axis=1)
    if ok.sum() < 4:
        raise CalibrationError(f'need at least 4 finite (x, y, z) rows, got {int(ok.sum())}')
    r = np.hypot(x[ok], y[ok])
    zs = z[ok] - marker_height_m
    if r.max() < 0.5 * radius_m:
        raise CalibrationError(f'placements reach only r = {r.max():.3f} m of the '
                               f'{radius_m} m membrane: measure out to the rim')
    source = slope_from
    if source == 'auto':
        source = 'imu' if acc is not None else 'heights'
    if source not in ('imu', 'heights'):
        raise CalibrationError("slope_from must be 'auto', 'imu' or 'heights', "
                               f'got {slope_from!r}')
    gam = None
    if acc is not None:
        a = acc[ok]
        gam = np.arctan2(np.hypot(a[:, 0], a[:, 1]), a[:, 2])   # static: f ∥ the normal
    if source == 'imu':
        if gam is None:
            raise CalibrationError('slope_from imu needs accelerometer rows')
        knots, z_knots = _slope_fit_from_imu(r, gam, zs, radius_m, n_knots)
        prof = MembraneProfile(name=name, r_table_m=knots, z_table_m=z_knots,
                               radius_m=radius_m, k_coefficient=k_coefficient)
    else:
        try:
            prof = fit_measured_profile(r, zs, name=name, radius_m=radius_m, n_knots=n_knots,
                                        smoothing=smoothing, k_coefficient=k_coefficient)
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
    res = zs - np.asarray(prof.z_m(r))
    g_res = None
    if gam is not None:
        g_res = float(np.sqrt(np.mean((gam - np.asarray(prof.gamma_rad(r))) ** 2)))
    return MembraneFit(profile=prof, n_points=int(ok.sum()),
                       residual_rms_m=float(np.sqrt(np.mean(res ** 2))),
                       residual_max_m=float(np.max(np.abs(res))), gamma_residual_rms_rad=g_res,
                       slope_source=source)


@dataclass(frozen=True)
class KFit:
    k_coefficient: float
    n_points: int
    residual_rms_mps2: float
    r_range_m: tuple


def fit_k_coefficient(t_s, x_m, y_m, membrane: MembraneProfile, *, window: int = 31,
                      min_speed_mps: float = 0.02, r_min_m: float = 0.1) -> KFit:
    """C in k = C g |z'(r)| from a constant-speed run (positions in the membrane frame).

    Velocity and acceleration come from Savitzky–Golay derivatives (cubic, `window` samples) on
    a uniform resampling; a_n = (v × a)_z / |v| (left positive); θ from the outward radial to v.
    """
    from scipy.signal import savgol_filter
    t, x, y = (np.asarray(a, dtype=float) for a in (t_s, x_m, y_m))
    ok = np.isfinite(t) & np.isfinite(x) & np.isfinite(y)
    t, x, y = t[ok], x[ok], y[ok]
    if t.size < window + 2:
        raise CalibrationError(f'need more than {window + 2} poses, got {t.size}')
    order = np.argsort(t)
    t, x, y = t[order], x[order], y[order]
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise CalibrationError('pose times must increase')
    tu = np.arange(t[0], t[-1], dt)
    xu, yu = np.interp(tu, t, x), np.interp(tu, t, y)
    w = window if window % 2 else window + 1
    vx, vy = (savgol_filter(a, w, 3, deriv=1, delta=dt) for a in (xu, yu))
    ax, ay = (savgol_filter(a, w, 3, deriv=2, delta=dt) for a in (xu, yu))
    speed = np.hypot(vx, vy)
    r = np.hypot(xu, yu)
    keep = (speed > min_speed_mps) & (r > r_min_m)
    keep[:w] = False
    keep[-w:] = False
    if keep.sum() < 10:
        raise CalibrationError('fewer than 10 usable poses (moving, away from the centre)')
    vx, vy, ax, ay, speed, r = vx[keep], vy[keep], ax[keep], ay[keep], speed[keep], r[keep]
    xk, yk = xu[keep], yu[keep]
    a_n = (vx * ay - vy * ax) / speed                   # (v × a)_z / |v|
    sin_theta = (xk * vy - yk * vx) / (r * speed)       # r̂ × v̂
    feat = membrane.g_mps2 * np.abs(np.asarray(membrane.dz_dr(r))) * sin_theta
    denom = float(feat @ feat)
    if denom <= 0:
        raise CalibrationError('the run never crosses the radial direction (sin θ = 0 '
                               'throughout): C is not observable')
    c = float(feat @ a_n) / denom                       # least squares through the origin
    res = a_n - c * feat
    return KFit(k_coefficient=c, n_points=int(keep.sum()),
                residual_rms_mps2=float(np.sqrt(np.mean(res ** 2))),
                r_range_m=(float(r.min()), float(r.max())))
