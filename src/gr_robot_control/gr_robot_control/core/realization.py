"""Realizing the law in closed loop: what the robot did against what it was told.

A lab's robot is never its files (issue 24): wheel radii ≈ 1 % off and unequal, the track a few
%, C of the membrane ≈ 10 %, the motors slower than the file says. The law is feed-forward, and
precession is a small residual of large terms (1 % of turning moves it 10–100 %). Where the
state is measured (mocap), `RealizationEstimator` compares what the poses show over each
window of `window_s` (1 s) with what the commands should have produced, and estimates, online,
how the robot realizes them:

    path length on the surface  ℓ  = s_v ∫L[v_c] + β ∫L[ω_c] − (δ_m + δ_L) Δ L[v_c]
    heading change              Δψ = ∫ (D²/Ψ) (s_ω L[ω_c] + κ L[v_c] + s_C ω_mem) + ∫ g v_h
                                     − δ_m (D²/Ψ) Δ L[ω_c] − δ_L Δ (D²/Ψ)(L[ω_c] + ω_mem)

with v_c, ω_c the commands sent, L[·] the robot file's first-order motor lag (exact for a
command held between estimates), ω_mem the membrane's own turning its file predicts at the
measured state and the modelled speed, D, Ψ, g the file's slope geometry (`ControlLaw.slope`;
1, 1, 0 flat), and the parameters
- s_v (speed_scale) and β: the mean wheel radius over the file's, and the left/right
  difference's share of the speed (b (s_r − s_l) / 4);
- s_ω (yaw_scale): radii over track; κ (curvature_bias_per_m): the left/right difference bends
  a straight command, κ = (s_r − s_l) / (s_b b);
- s_C (membrane_turn_scale): the membrane turns the robot s_C times what its file says (the true
  C and depth over the file's);
- δ_m, δ_L: delay beyond the file's motor lag (slower motors) and of everything the poses show
  (unmodelled latency: the membrane's turning too); their sum (extra_delay_s) is added to the
  controller's lead, δ_m to the motor lag it inverts.

The measurements are pose to pose, never a differentiated velocity (so the state estimate's
filter and lag are not part of the model): Δψ from the raw yaw, ℓ the sum of each interval's
chord along its mean heading over sinc(Δψ/2) (exact on an arc, linear in the position noise,
which therefore adds no bias).

The estimate is a Kalman filter on a random walk of the parameters (no exponential forgetting,
so an unexcited direction, e.g. s_ω against κ on a circular orbit, grows its variance linearly
and slowly instead of winding up), with priors of what a hand-made robot is; it updates only
while the controller runs on the law unsaturated at a speed above 2 v_min. What is applied is
clamped to a plausible band and smoothed over `smooth_s`. The correction solves the same model
for the commands that realize the law's (v, ω):

    s_v v_c + β ω_c = v,    κ v_c + s_ω ω_c = ω + (1 − s_C) ω_mem.

Stable and bounded: the loop gain is the estimate's, not a feedback gain on the tracking error,
and with every applied parameter clamped the command stays within a few % of the law's (then
saturated as before). The host does this (the vehicle's firmware runs a wheel-speed PI only, see
docs/vehicle_link.md); with the tilt estimate alone (no mocap) the speed is not measured
independently of the wheels, so only the yaw channel runs, on the tilt filter's gyro rate (the
rate about the surface normal: no projection).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable

import numpy as np

# parameter bands: a robot outside them is not this robot (a wrong file, a broken wheel)
SPEED_SCALE = (0.85, 1.15)
BETA_MPS_PER_RADPS = (-0.004, 0.004)
YAW_SCALE = (0.8, 1.25)
CURVATURE_PER_M = (-1.0, 1.0)
MEMBRANE_TURN_SCALE = (0.5, 1.5)
EXTRA_DELAY_S = (-0.02, 0.04)


class ResponseChain:
    """A command (held over each estimate interval) as the state estimate reports it: the
    motors' first-order lag τ (None: no motors, the value acts at once), the mean over the
    interval, the estimator's first-order low-pass (cutoff f_c)."""

    def __init__(self, tau_s: float | None, cutoff_hz: float):
        self.tau_s = tau_s
        self.cutoff_hz = cutoff_hz
        self.y: float | None = None      # lag output (or the previous value)
        self.out: float | None = None

    def reset(self) -> None:
        self.y = self.out = None

    def step(self, u: float, dt: float) -> float:
        if self.y is None or dt <= 0.0:
            self.y = self.out = u
            return u
        tau = self.tau_s
        if tau is None:
            mean = 0.5 * (self.y + u)
            self.y = u
        elif tau > 0.0:
            e = math.exp(-dt / tau)
            mean = u + (self.y - u) * tau / dt * (1.0 - e)
            self.y = u + (self.y - u) * e
        else:
            mean = self.y = u
        a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
        self.out += a * (mean - self.out)
        return self.out


class _Kalman:
    """Parameters as a random walk: x' = x + w (Q per second), z = φᵀx + v (R)."""

    def __init__(self, x0, sigma0, q_per_s, bounds):
        self.x = np.array(x0, dtype=float)
        self.x0 = self.x.copy()
        self.P0 = np.diag(np.square(sigma0))
        self.P = self.P0.copy()
        self.Q = np.diag(q_per_s)
        self.lo = np.array([b[0] for b in bounds])
        self.hi = np.array([b[1] for b in bounds])

    def reset(self) -> None:
        self.x, self.P = self.x0.copy(), self.P0.copy()

    def update(self, phi, z: float, r: float, dt: float) -> None:
        phi = np.asarray(phi, dtype=float)
        self.P += self.Q * dt
        ph = self.P @ phi
        s = float(phi @ ph) + r
        k = ph / s
        self.x += k * (z - float(phi @ self.x))
        self.P -= np.outer(k, ph)
        self.P = 0.5 * (self.P + self.P.T)

    def bounded(self, x) -> np.ndarray:
        """x within the bands. (Only what is used is clamped: clamping the filter's own state
        leaves it inconsistent with its covariance, and a parameter clamped once, early, while
        poorly known, then stayed wrong.)"""
        return np.clip(x, self.lo, self.hi)

    def sigma(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.P), 0.0))


@dataclass(frozen=True)
class Realization:
    """The estimate: how the robot realizes commands (1 / 0: as the files say)."""

    speed_scale: float = 1.0
    beta_mps_per_radps: float = 0.0
    yaw_scale: float = 1.0
    curvature_bias_per_m: float = 0.0
    membrane_turn_scale: float = 1.0
    extra_delay_s: float = 0.0          # all the delay beyond the file's (motors + poses)
    motor_delay_s: float = 0.0          # of it, the motors' (slower than the file's lag)

    def command(self, v_mps: float, omega_radps: float,
                omega_mem_radps: float) -> tuple[float, float]:
        """(v_c, ω_c) that realize the law's surface speed v and wheel yaw rate ω (the
        membrane's ω_mem at that speed, by the file, coming on top)."""
        rhs = omega_radps + (1.0 - self.membrane_turn_scale) * omega_mem_radps
        det = self.speed_scale * self.yaw_scale - self.beta_mps_per_radps \
            * self.curvature_bias_per_m
        return ((v_mps * self.yaw_scale - self.beta_mps_per_radps * rhs) / det,
                (self.speed_scale * rhs - self.curvature_bias_per_m * v_mps) / det)


def _sinc(x: float) -> float:
    return 1.0 - x * x / 6.0 if abs(x) < 1e-4 else math.sin(x) / x


class RealizationEstimator:
    """Online estimate of `Realization` from the commands sent and the poses received.

    Measured over windows of `window_s` (pose to pose, never a differentiated velocity, so the
    state estimator's filter and its lag are not part of the model): the heading change Δψ
    from the raw yaw and the path length ℓ = (Δp · u(ψ̄)) / sinc(Δψ/2) (the displacement along
    the mean heading: exact on an arc of constant curvature, linear in the position noise, so
    the noise adds no bias), both against the integrals of the modelled response over the
    window (the motors' first-order lag, exact for a command held between estimates)."""

    def __init__(self, motor_time_constant_s: float, time_constant_s: float = 20.0,
                 speed: bool = True, warmup_s: float = 1.0, window_s: float = 1.0,
                 smooth_s: float = 3.0):
        self.speed_channel = speed
        self.warmup_s = warmup_s
        self.window_s = window_s
        self.tau_s = motor_time_constant_s
        q = 1.0 / time_constant_s      # a random walk of the prior σ over time_constant_s
        # x = (s_ω, κ, s_C, δ_m, δ_L, s_v, β): one filter, as the delays show in both channels
        # (on a membrane the wheels hardly turn: a delay is seen in the speed). δ_m delays what
        # the motors do, δ_L everything the poses show (latency: the membrane's turning too)
        sigma0 = (0.05, 0.25, 0.15, 0.03, 0.03, 0.05, 0.004)
        self._kf = _Kalman([1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0], sigma0,
                           [q * s0 ** 2 for s0 in sigma0],
                           [YAW_SCALE, CURVATURE_PER_M, MEMBRANE_TURN_SCALE, EXTRA_DELAY_S,
                            EXTRA_DELAY_S, SPEED_SCALE, BETA_MPS_PER_RADPS])
        self.smooth_s = smooth_s
        self._applied = self._kf.x.copy()
        self.updates = 0
        self.reset_dynamics()

    def reset_dynamics(self) -> None:
        """Forget the motors' modelled state and the open window (a stop, a gap)."""
        self._lag: tuple[float, float] | None = None       # modelled (v, ω) of the motors
        self._prev: tuple | None = None     # (t, x, y, yaw_u, ω_mem) of the last estimate
        self._win: dict | None = None
        self._observed_s = 0.0

    def reset(self) -> None:
        self.reset_dynamics()
        self._kf.reset()
        self._applied = self._kf.x.copy()
        self.updates = 0

    @property
    def filtered(self) -> Realization:
        """The filter's estimate of this instant (within the bands)."""
        return self._realization(self._kf.bounded(self._kf.x))

    @property
    def estimate(self) -> Realization:
        """What the correction uses: the filter's estimate averaged over smooth_s (its
        excursions along an orbit, where the model's small errors correlate with the
        orbit's phase, would otherwise be fed back into the orbit)."""
        return self._realization(self._applied)

    @staticmethod
    def _realization(x) -> Realization:
        sw, kap, sc, dm, dl, sv, beta = (float(a) for a in x)
        delay = min(max(dm + dl, EXTRA_DELAY_S[0]), EXTRA_DELAY_S[1])
        return Realization(sv, beta, sw, kap, sc, delay, min(max(dm, -0.02), delay + 0.02))

    def sigmas(self) -> dict:
        """1σ of each estimate (the filter's covariance)."""
        s = self._kf.sigma()
        out = dict(zip(('yaw_scale', 'curvature_bias_per_m', 'membrane_turn_scale',
                        'motor_delay_s', 'pose_delay_s', 'speed_scale', 'beta_mps_per_radps'),
                       (float(a) for a in s)))
        out['extra_delay_s'] = float(math.sqrt(self._kf.P[3, 3] + self._kf.P[4, 4]
                                               + 2.0 * self._kf.P[3, 4]))
        return out

    def _motors(self, v_c: float, w_c: float, dt: float) -> tuple[float, float]:
        """Advance the modelled motors over dt under the held command; their mean (v, ω)."""
        v0, w0 = self._lag
        tau = self.tau_s
        if tau > 0.0:
            e = math.exp(-dt / tau)
            f = tau / dt * (1.0 - e)
            mean = (v_c + (v0 - v_c) * f, w_c + (w0 - w_c) * f)
            self._lag = (v_c + (v0 - v_c) * e, w_c + (w0 - w_c) * e)
        else:
            mean = self._lag = (v_c, w_c)
        return mean

    def observe(self, t_s: float, cmd_v_mps: float, cmd_omega_radps: float,
                membrane_turn: Callable[[float], float], slope: tuple[float, float, float],
                learn: bool,
                x_m: float | None = None, y_m: float | None = None,
                yaw_rad: float | None = None, yaw_rate_radps: float = 0.0) -> None:
        """One estimate at t_s: the command held since the last one, the membrane file's
        turning at the measured state as a function of the surface speed (it is evaluated at
        the modelled motors' speed: the estimate's own speed lags), the file's slope
        (D, D²/Ψ, g) there, the pose (or,
        without one, the measured yaw rate: the yaw channel alone). `learn` False (not on
        the law, saturated, stopped) closes no window."""
        prev = self._prev
        if self._lag is None:
            self._lag = (cmd_v_mps, cmd_omega_radps)
        if prev is None or not 0.0 < t_s - prev[0] < 0.5:
            self.reset_dynamics()
            self._lag = (cmd_v_mps, cmd_omega_radps)
            self._prev = (t_s, x_m, y_m, yaw_rad, membrane_turn(self._lag[0]),
                          yaw_rate_radps)
            return
        t0, x0, y0, yaw0, mem0, rate0 = prev
        dt = t_s - t0
        if yaw_rad is not None and yaw0 is not None:
            yaw_u = yaw0 + math.atan2(math.sin(yaw_rad - yaw0), math.cos(yaw_rad - yaw0))
        else:
            yaw_u = (yaw0 or 0.0) + 0.5 * (rate0 + yaw_rate_radps) * dt
        lag_v0, lag_w0 = self._lag
        mv, mw = self._motors(cmd_v_mps, cmd_omega_radps, dt)
        omega_mem_radps = membrane_turn(self._lag[0])
        self._prev = (t_s, x_m, y_m, yaw_u, omega_mem_radps, yaw_rate_radps)
        self._observed_s += dt
        if not learn or self._observed_s < self.warmup_s:
            self._win = None
            return
        d, f, g = slope
        if yaw_rad is None:
            # no pose (tilt): the yaw change is the integrated gyro, the rate about the
            # surface normal, so the model's is the surface one (no projection, no geodesic)
            f, g = 1.0, 0.0
        w = self._win
        if w is None:
            w = self._win = {'t0': t0, 'yaw_start': yaw0, 'lag_w0': lag_w0, 'lag_v0': lag_v0,
                             'fm0': f * mem0, 'W': 0.0, 'V': 0.0, 'M': 0.0, 'G': 0.0,
                             'VS': 0.0, 'WS': 0.0, 'D': 0.0, 'L': 0.0}
        w['W'] += f * mw * dt
        w['V'] += f * mv * dt
        w['M'] += f * 0.5 * (mem0 + omega_mem_radps) * dt
        w['G'] += g * mv / d * dt
        w['VS'] += mv * dt
        w['WS'] += mw * dt
        w['D'] += d * dt
        if x_m is not None and x0 is not None:
            # the path on the surface, interval by interval: each chord along its mean
            # heading over sinc(Δψ/2) (exact on an arc); a pose's noise enters the sum once
            # at each end of the window (inside, the neighbouring chords nearly cancel it)
            dpsi_i = yaw_u - yaw0
            mid = yaw0 + 0.5 * dpsi_i
            w['L'] += d * ((x_m - x0) * math.cos(mid) + (y_m - y0) * math.sin(mid)) \
                / _sinc(0.5 * dpsi_i)
        else:
            w['L'] = math.nan
        span = t_s - w['t0']
        if span < self.window_s:
            return
        self._win = None
        dpsi = yaw_u - w['yaw_start']
        # Δψ − (geodesic share) = s_ω W + κ V + s_C M − δ_m f Δ lag ω
        #                            − δ_L (f Δ lag ω + Δ f ω_mem)           (δ s ≈ δ)
        d_wheels = f * (self._lag[1] - w['lag_w0'])
        d_mem = f * omega_mem_radps - w['fm0']
        self._kf.update((w['W'], w['V'], w['M'], -d_wheels, -(d_wheels + d_mem), 0.0, 0.0),
                        dpsi - w['G'], (2e-4 + 2e-4 * abs(dpsi)) ** 2, span)
        length = w['L']
        if self.speed_channel and math.isfinite(length):
            # ℓ = s_v VS + β WS − (δ_m + δ_L) Δ lag v
            dv = -(self._lag[0] - w['lag_v0'])
            self._kf.update((0.0, 0.0, 0.0, dv, dv, w['VS'], w['WS']),
                            length, (1e-4 + 2e-4 * abs(length)) ** 2, 0.0)
        a = min(1.0, span / self.smooth_s) if self.smooth_s > 0 else 1.0
        self._applied += a * (self._kf.bounded(self._kf.x) - self._applied)
        self.updates += 1
