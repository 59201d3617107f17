"""Wheel radii, track and motor lag of a differential-drive robot from a mocap recording.

The model (flat floor), with ω_L,R the commanded wheel speeds [rad/s] and ω'_L,R the wheels'
speeds behind a first-order motor lag τ:
    τ dω'/dt = ω − ω'                                  (each wheel, the same τ)
    v = (r_L ω'_L + r_R ω'_R) / 2,   ψ̇ = (r_R ω'_R − r_L ω'_L) / b
    ẋ = v cos ψ,  ẏ = v sin ψ;  the tracked point sits at d = (d_x, d_y) in the body frame.
Commands are held from their stamps (zero-order hold, as the plant and the firmware apply
them); on each interval the lag is integrated exactly,
    ∫ω' dt = u Δt + (ω'_i − u) τ (1 − e^{−Δt/τ}),
and the arc exactly for the interval's mean v and ψ̇ (chord v Δt sinc(Δψ/2) along the mid
heading).

The fit (integrated displacements and heading changes, never differentiated poses): the
recording is cut into windows of `window_s`; in each the model path is placed by a free
rigid transform (x₀, y₀, ψ₀) of its own, so slip, a bump or a mocap glitch in one window does
not propagate, and every mocap sample is compared with the model: residuals (x − x̂)/σ_p,
(y − ŷ)/σ_p, wrap(ψ − ψ̂)/σ_ψ. Least squares over (r_L, r_R, b, τ, d_x, d_y) and the 3 per
window (Levenberg-Marquardt, the Jacobian analytic in the window terms and central
differences in the six, and C on a membrane). σ_p and σ_ψ are re-estimated from the residuals
and the fit repeated (so the two channels are weighted by their actual noise), samples beyond
`reject_sigma` are dropped once; the covariance is
(JᵀJ)⁻¹ scaled by the residual variance χ²/(m − n). For white mocap noise this σ is honest
(checked by a Monte Carlo over noise seeds in test_wheel_calibration.py).

τ absorbs any pure delay between the command stamps and the poses (transport, mocap latency)
too: both shift the response the same way at these rates.

On the membrane (`surface`, a `SurfaceTurning`: the slope z'(r), z''(r) of the membrane
with its fitted depth, and the prior C), the slope turns the robot by itself and shortens its
horizontal path; the model is then the plant's (gr_membrane_model.core.plant), with θ = ψ − φ,
c = cos θ, s = sin θ, D = sqrt(1 + z'² c²), Ψ = sqrt(1 + z'²):
    Δs_h = Δs / D,  Δψ = (D²/Ψ)(Δψ_w + ω_mem Δt) + s Δs_h (z' z'' c² + z'² s² / r) / Ψ²,
    ω_mem = a |v| / max(|v|, v_t)²,  a = C g |z'| s / D,  v_t = |a| / slope_turn_max_radps
with v = Δs/Δt the wheels' mean surface speed over the interval and C = k_coefficient fitted
jointly with the radii and the track (the straights and circles on the slope, at two speeds,
separate C from the radius imbalance: the slope turns ∝ 1/v² per distance and alike driven
forward or back, the imbalance neither). The slope terms are evaluated at the measured poses
(smoothed; the midpoint of each interval), so the model path stays a cumulative sum. Where
the robot is slow (spins, pauses, the ends of ramps) the plant's slope turn is a spike no
interval model resolves, and the measured heading change is taken instead (`_Model.mark_slow`):
on a membrane the spins inform the track only through where they leave the robot. The slope's
model errors correlate the residuals; the covariance is scaled by their integrated
autocorrelation time (≈ 10 on lab_spandex, `sigma_inflation` = √ of it), which makes the
pulls of a hidden truth unit-sized (test_calibration_run_core.py). Without `surface` (a flat
floor) the slope terms are absent: there a membrane would read as wrong radii.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
import re
from typing import Any, Mapping

import numpy as np
from scipy import sparse
from scipy.signal import lfilter, savgol_filter

PARAMS = ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_separation_m',
          'motor_time_constant_s', 'marker_offset_x_m', 'marker_offset_y_m', 'k_coefficient')
K_INDEX = PARAMS.index('k_coefficient')     # fitted only on a membrane (`surface`)


class WheelCalibrationError(ValueError):
    """The recording cannot give the wheel calibration; the message says why."""


class RobotFileError(ValueError):
    """A robot file is malformed; the message names the field and value."""


@dataclass(frozen=True)
class DriveGeometry:
    """The differential drive as believed (a robot file) or fitted."""

    wheel_radius_left_m: float
    wheel_radius_right_m: float
    wheel_separation_m: float
    motor_time_constant_s: float = 0.0

    def __post_init__(self):
        for name in ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_separation_m'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v!r}')
        tau = self.motor_time_constant_s
        if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau >= 0):
            raise ValueError(f'motor_time_constant_s must be ≥ 0, got {tau!r}')

    @property
    def wheel_radius_m(self) -> float:
        return 0.5 * (self.wheel_radius_left_m + self.wheel_radius_right_m)

    def wheel_speeds_radps(self, v_mps, omega_radps):
        """(left, right) [rad/s] for (v, ω): φ̇_L,R = (v ∓ ω b/2) / r_L,R."""
        half = 0.5 * self.wheel_separation_m
        return ((v_mps - omega_radps * half) / self.wheel_radius_left_m,
                (v_mps + omega_radps * half) / self.wheel_radius_right_m)

    def twist(self, left_radps, right_radps):
        """(v, ω) of wheel speeds (no lag)."""
        vl = left_radps * self.wheel_radius_left_m
        vr = right_radps * self.wheel_radius_right_m
        return 0.5 * (vl + vr), (vr - vl) / self.wheel_separation_m


@dataclass(frozen=True)
class SurfaceTurning:
    """The membrane under the robot, for the fit on its slope: z'(r) and z''(r) (callables on
    arrays of r [m], the true shape: the file's × the fitted depth scale), g, the prior C of
    k_mem = C g |z'| and the robot's slope_turn_max_radps (the plant's limit of the slope's
    yaw rate at low speed)."""

    dz_dr: Any
    d2z_dr2: Any
    k_coefficient: float
    g_mps2: float = 9.80665
    slope_turn_max_radps: float = 6.0

    def __post_init__(self):
        for name in ('k_coefficient', 'g_mps2', 'slope_turn_max_radps'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v!r}')

    @classmethod
    def from_membrane(cls, membrane, depth_scale: float = 1.0,
                      slope_turn_max_radps: float = 6.0) -> 'SurfaceTurning':
        """From a MembraneProfile (gr_membrane_model.core.membrane_profile) whose z(r) is
        scaled by depth_scale (a fitted membrane_depth_scale)."""
        s = float(depth_scale)
        return cls(lambda r: s * np.asarray(membrane.dz_dr(r), dtype=float),
                   lambda r: s * np.asarray(membrane.d2z_dr2(r), dtype=float),
                   float(membrane.k_coefficient), float(membrane.g_mps2),
                   float(slope_turn_max_radps))


@dataclass(frozen=True)
class WheelCalibration:
    """Fitted geometry with 1σ; covariance in the order of PARAMS."""

    wheel_radius_left_m: float
    wheel_radius_right_m: float
    wheel_separation_m: float
    motor_time_constant_s: float
    marker_offset_x_m: float
    marker_offset_y_m: float
    k_coefficient: float
    covariance: np.ndarray = field(repr=False)
    fitted: tuple[str, ...]
    n_poses: int
    n_rejected: int
    n_windows: int
    n_slow: int
    residual_rms_m: float
    residual_rms_rad: float
    duration_s: float
    sigma_inflation: float = 1.0    # σ × this for the residuals' correlation (membrane only)

    def sigma(self, name: str) -> float:
        """1σ of a parameter of PARAMS (0 when it was held fixed)."""
        i = PARAMS.index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))

    @property
    def wheel_radius_m(self) -> float:
        return 0.5 * (self.wheel_radius_left_m + self.wheel_radius_right_m)

    @property
    def wheel_radius_sigma_m(self) -> float:
        """1σ of the mean radius (the speed scale): var = (C_LL + C_RR + 2 C_LR) / 4."""
        c = self.covariance
        return float(math.sqrt(max(c[0, 0] + c[1, 1] + 2 * c[0, 1], 0.0) / 4.0))

    @property
    def geometry(self) -> DriveGeometry:
        return DriveGeometry(self.wheel_radius_left_m, self.wheel_radius_right_m,
                             self.wheel_separation_m, self.motor_time_constant_s)

    def summary(self) -> dict:
        out: dict[str, Any] = {}
        for name in PARAMS:
            if name == 'k_coefficient':
                if name in self.fitted:
                    out[name] = self.k_coefficient
                    out['k_coefficient_sigma'] = self.sigma(name)
                continue
            out[name] = getattr(self, name)
            out[f'{name[:-2]}_sigma{name[-2:]}'] = self.sigma(name)
        out['wheel_radius_m'] = self.wheel_radius_m
        out['wheel_radius_sigma_m'] = self.wheel_radius_sigma_m
        out.update(fitted=list(self.fitted), poses=self.n_poses, rejected=self.n_rejected,
                   windows=self.n_windows, slow_intervals=self.n_slow,
                   sigma_inflation=self.sigma_inflation, residual_rms_m=self.residual_rms_m,
                   residual_rms_rad=self.residual_rms_rad, duration_s=self.duration_s)
        return out


def _array(name: str, value, n: int | None = None) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 1:
        raise ValueError(f'{name} must be a 1-D array, got shape {a.shape}')
    if n is not None and len(a) != n:
        raise ValueError(f'{name} has {len(a)} samples, its t_s has {n}')
    if not np.all(np.isfinite(a)):
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise ValueError(f'{name}[{i}] is not finite: {a[i]!r}')
    return a


def _increasing(name: str, t: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f'{name} must increase, got {t[i]!r} then {t[i + 1]!r} at {i + 1}')


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


class _Model:
    """The model path of the whole recording on the pose stamps, for given parameters."""

    def __init__(self, t_pose: np.ndarray, t_cmd: np.ndarray, left: np.ndarray,
                 right: np.ndarray, surface: SurfaceTurning | None = None, poses=None):
        # the command active on [t_i, t_i+1): the newest stamped at or before t_i
        k = np.searchsorted(t_cmd, t_pose[:-1] + 1e-9, side='right') - 1
        held = k >= 0
        self.u = np.zeros((2, len(t_pose) - 1))
        self.u[0, held], self.u[1, held] = left[k[held]], right[k[held]]
        self.dt = np.diff(t_pose)
        self.uniform = bool(np.ptp(self.dt) <= 1e-6 * self.dt.mean())
        self._lag: tuple[float, np.ndarray] | None = None
        self.surface = None
        self.slow = None
        if surface is not None:
            self.surface = self._slope_terms(surface, *poses)
            self.measured_dpsi = _wrap(np.diff(poses[2]))

    def mark_slow(self, p: np.ndarray, v_slow_mps: float = 0.02) -> int:
        """Fix the intervals where the robot is slow (|v| < v_slow_mps: spins, pauses, the ends
        of the ramps) and the slope could turn it by more than 0.05 rad/s, for the parameters
        p (the prior's). There the plant's slope turn, a |v| / max(|v|, v_t)², peaks at
        ω_max for |v| = v_t (mm/s while spinning with unequal wheels, or reversing) and turns
        a spin 1 mm off the centre by up to 1.6 rad/s: no interval model resolves it from
        poses whose θ is noise so near the centre. The model takes the measured heading change
        there (a run of them telescopes: the noise of its two ends, not of each), so the
        spins on a membrane inform the track only through where they leave the robot; the
        circles and the straights' curvature carry it. Returns how many intervals."""
        sf = self.surface
        if sf is None:
            return 0
        il, ir = self.integrals(max(float(p[3]), 0.0))
        v = np.abs(0.5 * (p[0] * il + p[1] * ir)) / self.dt
        a_max = np.abs(p[K_INDEX] * sf['a_max_per_c'])       # |sin θ| = 1: θ-free bound
        bound = a_max / np.maximum(np.maximum(v, a_max / sf['w_max']), 1e-300)
        slow = (v < v_slow_mps) & (bound > 0.05)
        slow[1:] |= slow[:-1].copy()
        slow[:-1] |= slow[1:].copy()
        self.slow = slow if slow.any() else None
        return int(slow.sum())

    def _slope_terms(self, surface: SurfaceTurning, x, y, yaw) -> dict:
        """The slope's factors on each interval, at the measured midpoint (module docstring),
        of the poses smoothed by a Savitzky-Golay filter (quadratic, 15 samples): mocap noise
        in θ = ψ − φ biases sin θ by its variance (E sin(θ + ε) = sin θ e^{−σ²/2}: 1e-3 at
        r = 1 cm for 0.5 mm of noise), which the unsmoothed fit read as −3e-4 of radius and
        −7e-4 of C."""
        if len(x) >= 15:
            yaw_c = np.unwrap(yaw)
            x, y, yaw = (savgol_filter(a, 15, 2) for a in (x, y, yaw_c))
        xm, ym = 0.5 * (x[1:] + x[:-1]), 0.5 * (y[1:] + y[:-1])
        psi = yaw[:-1] + 0.5 * _wrap(np.diff(yaw))
        r = np.hypot(xm, ym)
        theta = psi - np.arctan2(ym, xm)
        c, sn = np.cos(theta), np.sin(theta)
        dz = np.asarray(surface.dz_dr(r), dtype=float)
        d2z = np.asarray(surface.d2z_dr2(r), dtype=float)
        zp2 = dz * dz
        d2 = 1.0 + zp2 * c * c                                   # D²
        big_psi = np.sqrt(1.0 + zp2)                             # Ψ
        d = np.sqrt(d2)
        with np.errstate(divide='ignore', invalid='ignore'):
            geo = np.where(r > 1e-9, sn * (dz * d2z * c * c + zp2 * sn * sn / r)
                           / (big_psi * big_psi), 0.0)
        return {'inv_d': 1.0 / d, 'gain': d2 / big_psi, 'geo': geo,
                # a = C · (g |z'| s / D): the slope's normal acceleration per unit C
                'a_per_c': np.where(r > 1e-9, surface.g_mps2 * np.abs(dz) * sn / d, 0.0),
                'a_max_per_c': surface.g_mps2 * np.abs(dz),
                'w_max': surface.slope_turn_max_radps}

    def integrals(self, tau: float) -> np.ndarray:
        """∫ω' dt of each wheel over each interval [rad]."""
        if self._lag is not None and self._lag[0] == tau:
            return self._lag[1]
        u, dt = self.u, self.dt
        if tau <= 0:
            out = u * dt
        else:
            a = np.exp(-dt / tau)
            # ω'_{i+1} = a ω'_i + (1 − a) u_i, from ω'_0 = u_0 (at rest or settled)
            w = np.empty((2, len(dt) + 1))
            w[:, 0] = u[:, 0]
            if self.uniform:
                a0 = float(a[0])
                zi = np.array([a0 * u[0, 0], a0 * u[1, 0]])
                for j in range(2):
                    w[j, 1:] = lfilter([1.0 - a0], [1.0, -a0], u[j], zi=zi[j:j + 1])[0]
            else:
                for i in range(len(dt)):
                    w[:, i + 1] = a[i] * w[:, i] + (1.0 - a[i]) * u[:, i]
            out = u * dt + (w[:, :-1] - u) * tau * (1.0 - a)
        self._lag = (tau, out)
        return out

    def path(self, p: np.ndarray):
        """(x, y, ψ) of the tracked point at every pose stamp, from the origin and ψ = 0."""
        r_l, r_r, b, tau, dx, dy, k_c = p
        il, ir = self.integrals(max(float(tau), 0.0))
        ds = 0.5 * (r_l * il + r_r * ir)
        dpsi = (r_r * ir - r_l * il) / b
        sf = self.surface
        if sf is not None:
            # ω_mem = a |v| / max(|v|, v_t)², v_t = |a| / ω_max: the slope turns the robot
            # the same way driven forward or back (plant.membrane_turn_rate_radps)
            v = np.abs(ds) / self.dt
            a = k_c * sf['a_per_c']
            m = np.maximum(v, np.abs(a) / sf['w_max'])
            with np.errstate(divide='ignore', invalid='ignore'):
                w_mem = np.where(m > 0, a * v / (m * m), 0.0)
            ds = ds * sf['inv_d']                                # horizontal: Δs / D
            dpsi = sf['gain'] * (dpsi + w_mem * self.dt) + sf['geo'] * ds
            if self.slow is not None:
                dpsi = np.where(self.slow, self.measured_dpsi, dpsi)
        psi = np.concatenate([[0.0], np.cumsum(dpsi)])
        mid = psi[:-1] + 0.5 * dpsi
        chord = ds * np.sinc(dpsi / (2 * math.pi))
        x = np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
        y = np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
        c, s = np.cos(psi), np.sin(psi)
        return x + c * dx - s * dy, y + s * dx + c * dy, psi


def _windows(t: np.ndarray, window_s: float) -> np.ndarray:
    """Window index of each sample; a last window shorter than half is merged."""
    k = np.floor((t - t[0]) / window_s).astype(int)
    last = k.max()
    if last > 0 and t[-1] - (t[0] + last * window_s) < 0.5 * window_s:
        k[k == last] = last - 1
    return k


def fit_wheel_geometry(t_s, x_m, y_m, yaw_rad, cmd_t_s, left_radps, right_radps,
                       prior: DriveGeometry, window_s: float = 10.0,
                       fit_time_constant: bool = True, fit_marker_offset: bool = True,
                       reject_sigma: float = 5.0,
                       surface: SurfaceTurning | None = None) -> WheelCalibration:
    """Fit r_L, r_R, b (and τ, the tracked point's offset) to poses (t_s, x_m, y_m, yaw_rad)
    of a drive under wheel-speed commands (cmd_t_s, left_radps, right_radps): on a flat floor,
    or with `surface` on the membrane's slope, where C (k_coefficient, its prior from
    `surface`) is fitted too.

    `prior` starts the fit (and gives τ when fit_time_constant is False). ValueError names a
    malformed array; WheelCalibrationError says why the data cannot give the calibration."""
    t = _array('t_s', t_s)
    n = len(t)
    x, y, yaw = (_array(k, v, n)
                 for k, v in (('x_m', x_m), ('y_m', y_m), ('yaw_rad', yaw_rad)))
    tc = _array('cmd_t_s', cmd_t_s)
    left, right = _array('left_radps', left_radps, len(tc)), _array('right_radps',
                                                                    right_radps, len(tc))
    _increasing('t_s', t)
    _increasing('cmd_t_s', tc)
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f'window_s must be > 0, got {window_s!r}')
    if not (math.isfinite(reject_sigma) and reject_sigma > 0):
        raise ValueError(f'reject_sigma must be > 0, got {reject_sigma!r}')
    if n < 50:
        raise WheelCalibrationError(f'{n} poses: at least 50 are needed')
    if len(tc) == 0 or tc[0] > t[-1]:
        raise WheelCalibrationError('no wheel command falls within the poses '
                                    f'({t[0]:.3f}–{t[-1]:.3f} s)')
    model = _Model(t, tc, left, right, surface, (x, y, yaw))
    turned = np.abs(model.u * model.dt).sum(axis=1)
    if not np.all(turned > 2 * math.pi):
        raise WheelCalibrationError(f'the wheels turn {turned[0]:.3g} and {turned[1]:.3g} rad '
                                    'during the poses: drive the calibration routine')
    windows = _windows(t, window_s)
    p_prior = np.array([prior.wheel_radius_left_m, prior.wheel_radius_right_m,
                        prior.wheel_separation_m, prior.motor_time_constant_s, 0.0, 0.0,
                        surface.k_coefficient if surface is not None else 0.0])
    n_slow = model.mark_slow(p_prior)
    fitted = [0, 1, 2] + ([3] if fit_time_constant else []) + (
        [4, 5] if fit_marker_offset else []) + ([K_INDEX] if surface is not None else [])
    p = p_prior.copy()
    keep = np.ones(n, bool)
    sig = np.array([1e-3, 3e-3])        # σ_p, σ_ψ to start with; then the residuals'
    rejected = 0
    first = 0
    for stage in range(3):
        p, nuis, res, jac, kw = _solve(model, t, x, y, yaw, windows, keep, p, fitted, sig)
        m = int(keep.sum())
        rp = np.concatenate([res[:m], res[m:2 * m]]) * sig[0]
        ry = res[2 * m:] * sig[1]
        sig = np.array([math.sqrt(np.mean(rp ** 2)), math.sqrt(np.mean(ry ** 2))])
        sig = np.maximum(sig, [1e-9, 1e-9])
        if stage == first:
            idx = np.flatnonzero(keep)
            bad = (np.abs(rp[:m]) > reject_sigma * sig[0]) | (
                np.abs(rp[m:]) > reject_sigma * sig[0]) | (np.abs(ry) > reject_sigma * sig[1])
            keep[idx[bad]] = False
            rejected = int(bad.sum())
    dof = len(res) - jac.shape[1]
    chi2 = float(res @ res)
    inflation = 1.0
    if surface is not None:
        # on the slope the residuals are not white (the slope terms at measured poses, the
        # measured heading of the slow intervals): χ²/(m − n) then understates the variance of
        # the fitted values by the residuals' integrated autocorrelation time
        m = int(keep.sum())
        inflation = max(_correlation_time(res[k * m:(k + 1) * m]) for k in range(3))
    jtj = (jac.T @ jac).toarray()
    try:
        # conditioned on the scaled matrix (parameters of unlike units: m, s and C)
        scale = np.sqrt(np.maximum(np.diag(jtj), 1e-300))
        scaled = jtj / np.outer(scale, scale)
        cond = np.linalg.cond(scaled)
        if not math.isfinite(cond) or cond > 1e12:
            raise np.linalg.LinAlgError
        cov_all = (np.linalg.inv(scaled) / np.outer(scale, scale) * (chi2 / max(dof, 1))
                   * inflation)
    except np.linalg.LinAlgError:
        raise WheelCalibrationError('the recording does not determine the wheel radii and the '
                                    'track (it needs straight passes and spins)') from None
    cov = np.zeros((len(PARAMS), len(PARAMS)))
    fi = np.array(fitted)
    cov[np.ix_(fi, fi)] = cov_all[:len(fitted), :len(fitted)]
    vals = {name: float(p[i]) for i, name in enumerate(PARAMS)}
    return WheelCalibration(**vals, covariance=cov,
                            fitted=tuple(PARAMS[i] for i in fitted), n_poses=int(keep.sum()),
                            n_rejected=rejected, n_windows=int(len(np.unique(windows))),
                            n_slow=n_slow, sigma_inflation=float(math.sqrt(inflation)),
                            residual_rms_m=float(sig[0]), residual_rms_rad=float(sig[1]),
                            duration_s=float(t[-1] - t[0]))


def _correlation_time(r: np.ndarray, max_lag: int = 2000) -> float:
    """1 + 2 Σ ρ_k of a residual series, summed until ρ first drops below 0.05 (≥ 1)."""
    r = r - r.mean()
    n = len(r)
    if n < 4:
        return 1.0
    size = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(r, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:min(n, max_lag)]
    rho = acf / acf[0] if acf[0] > 0 else np.zeros(1)
    below = np.flatnonzero(rho[1:] < 0.05)
    k = int(below[0]) if below.size else len(rho) - 1
    return max(1.0, 1.0 + 2.0 * float(rho[1:k + 1].sum()))


def _solve(model: _Model, t, x, y, yaw, windows, keep, p0, fitted, sig):
    """One weighted least-squares fit; returns (p, nuisance, residuals, Jacobian, info)."""
    win = windows[keep]
    uniq, w_idx = np.unique(win, return_inverse=True)
    K = len(uniq)
    xm, ym, psim = x[keep], y[keep], yaw[keep]
    nf = len(fitted)
    p_full = p0.copy()

    def full(q):
        pp = p_full.copy()
        pp[fitted] = q[:nf]
        return pp

    def place(pp, nuis):
        px, py, ps = model.path(pp)
        px, py, ps = px[keep], py[keep], ps[keep]
        x0, y0, c0 = nuis[0::3][w_idx], nuis[1::3][w_idx], nuis[2::3][w_idx]
        cc, sc = np.cos(c0), np.sin(c0)
        return px, py, ps, cc, sc, x0 + cc * px - sc * py, y0 + sc * px + cc * py, c0 + ps

    def start_nuisance(pp):
        px, py, ps = (a[keep] for a in model.path(pp))
        out = np.zeros(3 * K)
        for k in range(K):
            s = w_idx == k
            d = psim[s] - ps[s]
            c0 = math.atan2(np.sin(d).mean(), np.cos(d).mean())
            cc, sc = math.cos(c0), math.sin(c0)
            out[3 * k:3 * k + 3] = [np.mean(xm[s] - cc * px[s] + sc * py[s]),
                                    np.mean(ym[s] - sc * px[s] - cc * py[s]), c0]
        return out

    def residuals(q):
        pp = full(q)
        *_, xh, yh, ph = place(pp, q[nf:])
        return np.concatenate([(xm - xh) / sig[0], (ym - yh) / sig[0],
                               _wrap(psim - ph) / sig[1]])

    m = len(xm)
    rows = np.arange(m)

    def jacobian(q):
        pp = full(q)
        px, py, _, cc, sc, *_ = place(pp, q[nf:])
        dense = np.empty((3 * m, nf))
        for j, i in enumerate(fitted):            # central differences in the six (and C)
            h = 1e-6 * max(abs(pp[i]), 1e-2) if i < 3 or i == K_INDEX else 1e-5
            qp, qm = q.copy(), q.copy()
            qp[j] += h
            qm[j] -= h
            if i == 3 and qm[j] < 0:
                qm[j] = q[j]
            dense[:, j] = (residuals(qp) - residuals(qm)) / (qp[j] - qm[j])
        # the window terms, analytic (sparse: each row sees its window's three)
        col = 3 * w_idx
        sp_rows = np.concatenate([rows, m + rows, rows, m + rows, 2 * m + rows])
        sp_cols = np.concatenate([col, col + 1, col + 2, col + 2, col + 2])
        sp_vals = np.concatenate([
            np.full(m, -1.0 / sig[0]),                 # ∂r_x/∂x₀
            np.full(m, -1.0 / sig[0]),                 # ∂r_y/∂y₀
            (sc * px + cc * py) / sig[0],              # ∂r_x/∂ψ₀ = (sin ψ₀ X + cos ψ₀ Y)/σ_p
            -(cc * px - sc * py) / sig[0],             # ∂r_y/∂ψ₀
            np.full(m, -1.0 / sig[1])])                # ∂r_ψ/∂ψ₀
        window = sparse.csr_matrix((sp_vals, (sp_rows, sp_cols)), shape=(3 * m, 3 * K))
        return sparse.hstack([sparse.csr_matrix(dense), window], format='csr')

    q0 = np.concatenate([p0[fitted], start_nuisance(p0)])
    lo = np.full(len(q0), -np.inf)
    hi = np.full(len(q0), np.inf)
    for j, i in enumerate(fitted):
        if i < 3 or i == K_INDEX:
            lo[j], hi[j] = 0.5 * p0[i], 2.0 * p0[i]
        elif i == 3:
            lo[j], hi[j] = 0.0, 1.0
        else:
            lo[j], hi[j] = -0.2, 0.2
    q0 = np.clip(q0, lo, hi)
    q, r, J, info = _levenberg_marquardt(residuals, jacobian, q0, lo, hi)
    return full(q), q[nf:], r, J, info


def _levenberg_marquardt(fun, jac, q, lo, hi, max_iter: int = 100):
    """Minimise ½|fun(q)|² within lo ≤ q ≤ hi (clipped steps): Levenberg-Marquardt on the
    normal equations, (JᵀJ + λ diag JᵀJ) δ = −Jᵀr with a sparse J; JᵀJ is small, so this is
    faster here than least_squares's SVD of the tall Jacobian."""
    r = fun(q)
    cost = float(r @ r)
    J = jac(q)
    lam = 1e-3
    status = 'max_iter'
    for it in range(max_iter):
        H = (J.T @ J).toarray()
        g = J.T @ r
        d = np.maximum(np.diag(H), 1e-300)
        step_ok = False
        for _ in range(30):
            try:
                delta = np.linalg.solve(H + lam * np.diag(d), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            qn = np.clip(q + delta, lo, hi)
            rn = fun(qn)
            cn = float(rn @ rn)
            if cn <= cost:
                step_ok = True
                break
            lam *= 10.0
        if not step_ok:
            status = 'no_decrease'
            break
        small = np.all(np.abs(qn - q) * np.sqrt(d) <= 1e-8 * max(math.sqrt(cost), 1.0))
        q, r, drop, cost = qn, rn, cost - cn, cn
        J = jac(q)
        lam = max(lam / 10.0, 1e-12)
        if small or drop <= 1e-12 * cost:
            status = 'converged'
            break
    return q, r, J, {'iterations': it + 1, 'status': status}


# --- robot files (format of gr_robot_control.core.robot, read here without importing it) ----
def read_robot_geometry(path: str | Path) -> tuple[Mapping[str, Any], DriveGeometry]:
    """(the robot mapping, its believed DriveGeometry) of a robot file; per-wheel radii where
    it has them (0 or absent: wheel_radius_m)."""
    from gr_membrane_model.core.spacetime_file import read_ros_parameters
    robot = read_ros_parameters(path, RobotFileError).get('robot')
    if not isinstance(robot, Mapping):
        raise RobotFileError(f'{path}: expected /**: ros__parameters: robot: {{...}}')

    def number(key: str, default: float | None, positive: bool = True) -> float:
        v = robot.get(key, default)
        if v is None:
            raise RobotFileError(f'{path}: robot.{key} is missing')
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                and (v > 0 if positive else v >= 0)):
            kind = 'positive' if positive else 'non-negative'
            raise RobotFileError(f'{path}: robot.{key} must be a {kind} number, got {v!r}')
        return float(v)

    r = number('wheel_radius_m', None)
    left = number('wheel_radius_left_m', 0.0, positive=False) or r
    right = number('wheel_radius_right_m', 0.0, positive=False) or r
    return robot, DriveGeometry(left, right, number('wheel_separation_m', None),
                                number('motor_time_constant_s', 0.0, positive=False))


def _fmt(v: float) -> str:
    """A float YAML 1.1 reads as a float (its exponent form needs the '.': 1.000e-07)."""
    if v != 0 and abs(v) < 1e-4:
        return f'{v:.3e}'
    return repr(round(float(v), 9))


def _line(pad: str, key: str, value: float, comment: str) -> str:
    text = f'{pad}{key}: {_fmt(value)}'
    return f'{text.ljust(len(pad) + 34)}  # {comment}'


def calibrated_robot_text(text: str, cal: WheelCalibration, note: str = '') -> str:
    """The robot file `text` with the calibrated wheel geometry: wheel_radius_left_m,
    wheel_radius_right_m, wheel_radius_m (their mean), wheel_separation_m and the three
    *_sigma_m keys replaced in place (the old value kept in the line's comment) or added at
    the end of the `robot:` mapping; every other line (and comment) is kept."""
    values = {
        'wheel_radius_m': cal.wheel_radius_m,
        'wheel_separation_m': cal.wheel_separation_m,
        'wheel_radius_left_m': cal.wheel_radius_left_m,
        'wheel_radius_right_m': cal.wheel_radius_right_m,
        'wheel_radius_left_sigma_m': cal.sigma('wheel_radius_left_m'),
        'wheel_radius_right_sigma_m': cal.sigma('wheel_radius_right_m'),
        'wheel_separation_sigma_m': cal.sigma('wheel_separation_m'),
    }
    lines = text.splitlines()
    robot_at = next((i for i, ln in enumerate(lines) if re.match(r'^\s*robot:\s*(#.*)?$', ln)),
                    None)
    if robot_at is None:
        raise RobotFileError('the robot file has no `robot:` mapping on a line of its own')
    base = len(lines[robot_at]) - len(lines[robot_at].lstrip())
    end = robot_at + 1
    indent = None
    for i in range(robot_at + 1, len(lines)):
        ln = lines[i]
        if not ln.strip() or ln.lstrip().startswith('#'):
            continue
        ind = len(ln) - len(ln.lstrip())
        if ind <= base:
            break
        indent = ind if indent is None else indent
        end = i + 1
    pad = ' ' * (indent if indent is not None else base + 2)
    done = set()
    for i in range(robot_at + 1, end):
        m = re.match(r'^(\s*)([A-Za-z_][A-Za-z0-9_]*):\s*([^#]*?)\s*(#.*)?$', lines[i])
        if m and m.group(2) in values and len(m.group(1)) == len(pad):
            key, old = m.group(2), m.group(3)
            lines[i] = _line(pad, key, values[key], f'gr-calibrate wheels (was {old})')
            done.add(key)
    added = [_line(pad, k, v, 'gr-calibrate wheels') for k, v in values.items() if k not in done]
    lines[end:end] = added
    header = [f'# Wheel geometry calibrated by gr-calibrate wheels{": " + note if note else ""}']
    return '\n'.join(header + lines) + '\n'
