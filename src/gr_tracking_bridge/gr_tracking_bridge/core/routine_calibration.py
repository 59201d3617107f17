"""Everything a recorded calibration run gives: wheels, membrane depth, C and the IMU mount.

A recording of the calibration routine (gr_robot_control calibration_run: straights, spins and
circles both ways, `core/calibration_routine.py`) holds the mocap poses (x, y, z, ψ), the
commands and the IMU. From them, in this order:

1. the depth: mocap z of the vehicle against the membrane file's z(r) at the same radius,
   z = s_d z_file(r) + z₀ (linear least squares; z₀ absorbs the marker height and the mocap
   origin), so s_d = membrane_depth_scale with its 1σ (residual-scaled covariance);
2. the wheels and C: `wheel_calibration.fit_wheel_geometry` with the slope of the membrane
   scaled by s_d (`SurfaceTurning`): r_L, r_R, b, the motor lag τ (which absorbs any pure
   delay), the marker offset and, on a membrane, C of k_mem = C g |z'|, each with 1σ;
3. the IMU mount: wherever the robot is at rest in translation (commanded v = 0 for the last
   `settle_s`: the spins and pauses) the accelerometer reads g R_mountᵀ R_bodyᵀ ẑ, with the
   body's tilt R_body from the (calibrated) membrane at the mocap pose
   (`gr_membrane_model.core.imu_model.body_frames`): roll and pitch by least squares on
   the unit vectors, 1σ from the residuals. This generalises `tilt.calibration.fit_imu_mount`
   (which averages whole turns of one spin, so the slope cancels) to every static sample:
   the slope is modelled instead of averaged. Mount yaw is not observable from gravity on a
   flat floor and weakly on the slope; it is given (`mount_yaw_rad`, default 0).

Pure functions on arrays (SI), no ROS; `gr-demo --calibrate` reads the bag and calls
`calibrate_run`.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

from .wheel_calibration import (DriveGeometry, fit_wheel_geometry, SurfaceTurning,
                                WheelCalibration, WheelCalibrationError)


@dataclass(frozen=True)
class DepthFit:
    scale: float
    scale_sigma: float
    offset_m: float
    offset_sigma_m: float
    residual_rms_m: float
    n_points: int


@dataclass(frozen=True)
class MountFit:
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_sigma_rad: float
    pitch_sigma_rad: float
    residual_rms: float
    n_samples: int


def fit_depth_scale(x_m, y_m, z_m, membrane) -> DepthFit:
    """z = s z_file(r) + z₀ over the poses; WheelCalibrationError when z hardly varies."""
    x, y, z = (np.asarray(a, dtype=float) for a in (x_m, y_m, z_m))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    x, y, z = x[ok], y[ok], z[ok]
    zf = np.asarray(membrane.z_m(np.hypot(x, y)), dtype=float)
    if len(z) < 10 or np.ptp(zf) < 1e-4:
        raise WheelCalibrationError(f'the poses span {np.ptp(zf) * 1e3:.3g} mm of the '
                                    "membrane's z: drive across its slope to fit the depth")
    a = np.stack([zf, np.ones_like(zf)], axis=1)
    coef, *_ = np.linalg.lstsq(a, z, rcond=None)
    res = z - a @ coef
    dof = max(len(z) - 2, 1)
    cov = np.linalg.inv(a.T @ a) * float(res @ res) / dof
    return DepthFit(float(coef[0]), float(math.sqrt(cov[0, 0])), float(coef[1]),
                    float(math.sqrt(cov[1, 1])), float(np.sqrt(np.mean(res ** 2))), len(z))


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_mount = Rz(yaw) Ry(pitch) Rx(roll) (gr_membrane_model.core.imu_model convention)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def static_mask(t_s, cmd_t_s, cmd_v_mps, settle_s: float = 0.5,
                v_eps_mps: float = 0.005) -> np.ndarray:
    """True at times t_s when every command of the last settle_s had |v| ≤ v_eps (and one
    exists): the robot does not translate (spins in place and pauses)."""
    t = np.asarray(t_s, dtype=float)
    tc = np.asarray(cmd_t_s, dtype=float)
    moving = np.abs(np.asarray(cmd_v_mps, dtype=float)) > v_eps_mps
    if len(tc) == 0:
        return np.zeros(len(t), bool)
    # lm[k]: the last moving command at or before command k (−1: none yet)
    lm = np.maximum.accumulate(np.where(moving, np.arange(len(tc)), -1))
    k = np.searchsorted(tc, t, side='right') - 1
    out = np.zeros(len(t), bool)
    has = k >= 0
    kk = k[has]
    # at rest since the command after the last moving one (or since the first command)
    since = tc[np.minimum(lm[kk] + 1, len(tc) - 1)]
    out[has] = ~moving[kk] & (t[has] - since >= settle_s)
    return out


def fit_mount(accel_mps2, x_m, y_m, yaw_rad, membrane, mount_yaw_rad: float = 0.0,
              body_accel_mps2=None) -> MountFit:
    """Roll and pitch of the IMU in base_link from static accelerometer rows (N×3, sensor
    frame) at poses (x, y, ψ) on `membrane` (module docstring, step 3). body_accel_mps2
    (N×3, base_link): the body's own acceleration at those samples, f = a_b + g Rᵀ ẑ (a spin
    with unequal wheels drifts on a small circle: a_y = v ω, 2e-3 m/s² = 2e-4 rad of roll at
    0.8 mm/s and 2 rad/s)."""
    from gr_membrane_model.core.imu_model import body_frames
    from gr_tracking_bridge.core.tilt.calibration import CalibrationError
    acc = np.asarray(accel_mps2, dtype=float)
    x, y, yaw = (np.asarray(a, dtype=float) for a in (x_m, y_m, yaw_rad))
    a_b = (np.zeros_like(acc) if body_accel_mps2 is None
           else np.asarray(body_accel_mps2, dtype=float))
    ok = np.all(np.isfinite(acc), axis=1) & np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
    ok &= np.all(np.isfinite(a_b), axis=1)
    acc, x, y, yaw, a_b = acc[ok], x[ok], y[ok], yaw[ok], a_b[ok]
    if len(acc) < 20:
        raise CalibrationError(f'{len(acc)} static IMU samples: the routine needs its spins '
                               'and pauses (at least 20 samples at rest)')
    rot, _ = body_frames(membrane, x, y, yaw)
    g = float(getattr(membrane, 'g_mps2', 9.80665))
    up = g * rot[:, 2, :] + a_b                    # f in base_link: a_b + g Rᵀ ẑ
    up = up / np.linalg.norm(up, axis=1, keepdims=True)
    f = acc / np.linalg.norm(acc, axis=1, keepdims=True)
    p = np.zeros(2)
    for _ in range(6):                            # Gauss-Newton on (roll, pitch)
        def model(q):
            return up @ _rpy_matrix(q[0], q[1], mount_yaw_rad)   # rows: (R_mᵀ u)ᵀ = uᵀ R_m
        r0 = (f - model(p)).ravel()
        jac = np.empty((r0.size, 2))
        for j in range(2):
            h = np.zeros(2)
            h[j] = 1e-6
            jac[:, j] = -((model(p + h) - model(p - h)).ravel()) / 2e-6
        step, *_ = np.linalg.lstsq(jac, -r0, rcond=None)
        p = p + step
        if np.max(np.abs(step)) < 1e-10:
            break
    res = (f - up @ _rpy_matrix(p[0], p[1], mount_yaw_rad)).ravel()
    dof = max(res.size - 2, 1)
    cov = np.linalg.inv(jac.T @ jac) * float(res @ res) / dof
    return MountFit(float(p[0]), float(p[1]), float(mount_yaw_rad),
                    float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1])),
                    float(np.sqrt(np.mean(res ** 2))), len(acc))


def calibrate_run(table: dict[str, np.ndarray], prior: DriveGeometry, membrane=None,
                  slope_turn_max_radps: float = 6.0, mount_yaw_rad: float = 0.0,
                  window_s: float = 10.0) -> dict[str, Any]:
    """Fit everything a recording gives (module docstring). `table` has the columns of
    gr_tracking_bridge.cli.calibrate.read_mcap(..., wheels=True): t_s, x_m, y_m, z_m, yaw_rad
    (pose rows), v_mps, omega_radps (cmd_vel rows) or left_radps, right_radps, and the IMU
    columns. `membrane`: the believed MembraneProfile (None or flat: a flat floor).

    Returns {'depth': DepthFit | None, 'wheels': WheelCalibration, 'mount': MountFit | None,
    'membrane': the membrane with the fitted depth (None on a flat floor), 'prior': prior}."""
    def rows(*cols):
        if not all(c in table for c in cols):
            return np.zeros(len(table['t_s']), bool)
        return np.all(np.isfinite(np.stack([table[c] for c in cols], 1)), axis=1)

    t = table['t_s']
    pose = rows('x_m', 'y_m', 'yaw_rad')
    twist = rows('v_mps', 'omega_radps')
    wheel = rows('left_radps', 'right_radps')
    if not pose.any():
        raise WheelCalibrationError('no mocap poses in the recording')
    on_membrane = membrane is not None and not membrane.is_flat
    depth = None
    true_mem = membrane
    if on_membrane:
        depth = fit_depth_scale(table['x_m'][pose], table['y_m'][pose], table['z_m'][pose],
                                membrane)
        from dataclasses import replace
        true_mem = replace(membrane, z_table_m=np.asarray(membrane.z_table_m) * depth.scale)
    if twist.any():
        tc = t[twist]
        left, right = prior.wheel_speeds_radps(table['v_mps'][twist],
                                               table['omega_radps'][twist])
        v_cmd = table['v_mps'][twist]
    elif wheel.any():
        tc, left, right = t[wheel], table['left_radps'][wheel], table['right_radps'][wheel]
        v_cmd, _ = prior.twist(left, right)
    else:
        raise WheelCalibrationError('no commands (cmd_vel or wheel_speeds) in the recording')
    surface = (SurfaceTurning.from_membrane(membrane, depth.scale, slope_turn_max_radps)
               if on_membrane else None)
    wheels: WheelCalibration = fit_wheel_geometry(
        t[pose], table['x_m'][pose], table['y_m'][pose], table['yaw_rad'][pose], tc, left,
        right, prior, window_s=window_s, surface=surface)
    mount = None
    imu = rows('ax_mps2', 'ay_mps2', 'az_mps2')
    if imu.any():
        ti = t[imu]
        still = static_mask(ti, tc, v_cmd)
        tp = t[pose]
        inside = still & (ti >= tp[0]) & (ti <= tp[-1])
        if inside.sum() >= 20:
            yaw_c = np.unwrap(table['yaw_rad'][pose])
            xi = np.interp(ti[inside], tp, table['x_m'][pose])
            yi = np.interp(ti[inside], tp, table['y_m'][pose])
            yawi = np.interp(ti[inside], tp, yaw_c)
            acc = np.stack([table[c][imu][inside] for c in ('ax_mps2', 'ay_mps2', 'az_mps2')],
                           axis=1)
            # the body's own acceleration a_y = v ω_z: v from the held commands through the
            # fitted wheels (a spin with unequal radii drifts on a small circle), ω the gyro's
            k = np.maximum(np.searchsorted(tc, ti[inside], side='right') - 1, 0)
            v_fit = 0.5 * (wheels.wheel_radius_left_m * left[k]
                           + wheels.wheel_radius_right_m * right[k])
            gz = table['gz_radps'][imu][inside] if 'gz_radps' in table else np.zeros(len(k))
            a_body = np.stack([np.zeros(len(k)), v_fit * gz, np.zeros(len(k))], axis=1)
            from gr_membrane_model.core.membrane_profile import flat_floor
            mount = fit_mount(acc, xi, yi, yawi, true_mem if on_membrane else flat_floor(),
                              mount_yaw_rad, a_body)
    return {'depth': depth, 'wheels': wheels, 'mount': mount,
            'membrane': true_mem if on_membrane else None, 'prior': prior}
