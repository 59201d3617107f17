"""The simulated plant: a differential-drive vehicle on the membrane, integrated in SI floats.

State (x, y, yaw, v, ω_w): horizontal position in the `membrane` frame, heading of the body x
axis projected on the horizontal plane, surface speed and the wheels' turn rate (about the
surface normal: the differential of the wheel speeds over the track). Equations (the vehicle on
the surface z(r) of `dynamics.membrane_vehicle_rhs`, docs/membrane.md "Vehicle on a slope"):
    θ = yaw − φ,  c = cos θ, s = sin θ,  D = sqrt(1 + z'² c²),  Ψ = sqrt(1 + z'²)
    v_h = v / D (horizontal speed),  sin θ_s = s / D (heading on the surface)
    ẋ = v_h cos yaw,  ẏ = v_h sin yaw
    d yaw/dt = (D²/Ψ) (ω_w + ω_mem) + s v_h (z' z'' c² + z'² s² / r) / Ψ²
    ω_mem = a_mem v / max(v, v_t)²,  a_mem = k_mem(r) sin θ_s,  v_t = |a_mem| / ω_slope
    v̇ = (v_cmd − v) / τ,   ω̇_w = (ω_cmd − ω_w) / τ  (first-order motor lag; τ = 0: instant)
ω_mem is the membrane's own turning (paper Sec. 2: a = k sin θ at cruise, k_mem = C g |z'|):
exactly a_mem / v wherever that rate is within `slope_turn_max_radps` (ω_slope), the most the
slope can yaw the vehicle through its speed-controlled wheels and their friction; below the
speed v_t where a_mem / v would exceed it, the slope's turn falls linearly to 0 at rest (a robot
standing on the slope does not spin: the wheels hold it). With ω_w = 0, v constant and
v ≥ v_t this is `membrane_vehicle_rhs(MembraneDrive(membrane, v), membrane)` term for term.
integrated by classical RK4 with the command held over a tick. Wheel slip: each tick the ground
speed of each wheel is its commanded speed × (1 + σ ξ), ξ ~ N(0, 1) from a seeded generator.
Motor watchdog: a command older than cmd_timeout_s is replaced by zero.
Orientation: body x along the surface in the heading direction, body z the surface normal.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
import math
from pathlib import Path
from typing import Any, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields
import numpy as np
import yaml

from .membrane_profile import MembraneProfile
from .truth import NOMINAL, Truth

G_MPS2 = 9.80665


@dataclass(frozen=True)
class PlantConfig:
    """Parameters of the plant node."""

    robot: str = param('lab_vehicle', '', 'robot file (wheel geometry, motor lag) by name or path')
    driver_robot: str = param(
        '', '', 'robot file whose geometry turns cmd_vel into wheel speeds (what the motor '
        "driver or firmware is configured with, e.g. a calibrated file); '' = robot",
        read_only=True)
    truth: str = param(
        '', '', 'truth file (config/truth/, by name or path): how the simulated world differs '
        "from the robot and membrane files (docs/truth.md); '' = the perfect twin",
        read_only=True)
    membrane: str = param('flat_floor', '', 'membrane file by name or path; flat_floor built in')
    mocap_rate_hz: float = param(240.0, 'Hz', 'simulation tick and mocap/pose rate',
                                 min=1.0, max=2000.0)
    imu_rate_hz: float = param(200.0, 'Hz', 'imu/data rate; 0 disables', min=0.0, max=2000.0)
    ground_truth_rate_hz: float = param(100.0, 'Hz', 'sim/ground_truth rate (≤ mocap rate)',
                                        min=0.0, min_open=True, max=2000.0)
    real_time_factor: float = param(1.0, '', 'sim seconds per wall second (use_sim_time only)',
                                    min=0.0, min_open=True, max=100.0)
    substeps: int = param(4, '', 'RK4 steps per tick', min=1, max=100)
    lockstep_rate_hz: float = param(
        0.0, 'Hz', 'sim time only: before each tick wait (≤ lockstep_timeout_s wall) for the '
        'command of the latest control instant at this rate, so an accelerated run has the '
        'same command delay however loaded the machine is; 0 = free running', min=0.0)
    lockstep_timeout_s: float = param(0.25, 's', 'longest wall wait for a lockstep command',
                                      min=0.0, min_open=True)
    cmd_timeout_s: float = param(0.5, 's', 'motor watchdog: older commands are replaced by zero',
                                 min=0.0, min_open=True)
    initial_x_m: float = param(0.3, 'm', 'start position x (membrane frame)')
    initial_y_m: float = param(0.0, 'm', 'start position y (membrane frame)')
    initial_yaw_rad: float = param(math.pi / 2, 'rad', 'start heading (CCW from +x)')
    initial_v_mps: float = param(0.0, 'm/s', 'start surface speed (the vehicle "released" moving)',
                                 min=0.0)
    mocap_noise_m: float = param(0.0, 'm', 'mocap position noise σ', min=0.0)
    mocap_yaw_noise_rad: float = param(0.0, 'rad', 'mocap heading noise σ', min=0.0)
    mocap_latency_s: float = param(0.0, 's', 'mocap pose delivered this late (stamped at capture)',
                                   min=0.0, max=1.0)
    mocap_dropout_prob: float = param(0.0, '', 'probability a mocap sample is dropped',
                                      min=0.0, max=1.0)
    slip_noise: float = param(0.0, '', 'relative wheel-ground speed noise σ per tick', min=0.0)
    imu_accel_noise_mps2: float = param(0.0, 'm/s²', 'accelerometer white noise σ', min=0.0)
    imu_gyro_noise_radps: float = param(0.0, 'rad/s', 'gyro white noise σ', min=0.0)
    imu_accel_bias_mps2: float = param(0.0, 'm/s²', 'accelerometer bias (each axis)')
    imu_gyro_bias_radps: float = param(0.0, 'rad/s', 'gyro bias (each axis)')
    seed: int = param(0, '', 'seed of every noise generator (noise off ⇒ deterministic)', min=0)
    frame_id: str = param('membrane', '', 'frame of mocap/pose and sim/ground_truth')
    child_frame_id: str = param('base_link', '', 'body frame')

    def __post_init__(self):
        validate_fields(self)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'PlantConfig':
        return from_mapping(cls, mapping)


@dataclass(frozen=True)
class WheelGeometry:
    wheel_separation_m: float = 0.08
    wheel_radius_m: float = 0.016
    motor_time_constant_s: float = 0.03
    slope_turn_max_radps: float = 6.0     # ω_slope: the most the slope can yaw the vehicle
    wheel_radius_left_m: float = 0.0      # per-wheel radii where calibrated; 0 = wheel_radius_m
    wheel_radius_right_m: float = 0.0

    @property
    def radius_left_m(self) -> float:
        return self.wheel_radius_left_m or self.wheel_radius_m

    @property
    def radius_right_m(self) -> float:
        return self.wheel_radius_right_m or self.wheel_radius_m


_ZERO_OK = ('motor_time_constant_s', 'wheel_radius_left_m', 'wheel_radius_right_m')


def read_wheel_geometry(path: str | Path) -> WheelGeometry:
    """The plant's numbers from a robot file (format: gr_robot_control.core.robot)."""
    doc = yaml.safe_load(Path(path).read_text())
    try:
        robot = next(iter(doc.values()))['ros__parameters']['robot']
    except (AttributeError, KeyError, StopIteration, TypeError):
        raise ValueError(f'{path}: expected /**: ros__parameters: robot: {{...}}') from None
    out = {}
    for key in ('wheel_separation_m', 'wheel_radius_m', 'motor_time_constant_s',
                'slope_turn_max_radps', 'wheel_radius_left_m', 'wheel_radius_right_m'):
        v = robot.get(key, getattr(WheelGeometry, key))
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (
                v == 0 and key not in _ZERO_OK):
            raise ValueError(f'{path}: robot.{key} must be a positive number, got {v!r}')
        out[key] = float(v)
    return WheelGeometry(**out)


def _geometry(w: WheelGeometry) -> tuple[float, float, float]:
    return (w.radius_left_m, w.radius_right_m, w.wheel_separation_m)


def membrane_turn_rate_radps(a_mps2: float, v_mps: float, max_rate_radps: float) -> float:
    """The slope's own yaw rate for a normal acceleration a_mps2 at surface speed v_mps.

    a / v while that is at most max_rate_radps (cruise: the paper's a = k sin θ exactly);
    below v_t = |a| / max_rate_radps it falls linearly, a v / v_t², to 0 at rest; never above
    max_rate_radps in magnitude. Continuous in v, odd in a."""
    v = abs(v_mps)
    v_t = abs(a_mps2) / max_rate_radps if max_rate_radps > 0 else math.inf
    m = max(v, v_t)
    if not (m > 0.0 and math.isfinite(m) and math.isfinite(a_mps2)):
        return 0.0
    return (a_mps2 / m) * (v / m)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def rotation_matrix(membrane: MembraneProfile, x: float, y: float, yaw: float,
                    flat: bool = False) -> np.ndarray:
    """Body axes (columns) in the membrane frame: x along the surface, z the surface normal."""
    if flat:
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    r = math.hypot(x, y)
    dz = membrane.dz_at(r) if r > 1e-9 else 0.0
    phi = math.atan2(y, x)
    theta = yaw - phi
    xb = _unit(np.array([math.cos(yaw), math.sin(yaw), dz * math.cos(theta)]))
    zb = _unit(np.array([-dz * math.cos(phi), -dz * math.sin(phi), 1.0]))
    yb = np.cross(zb, xb)
    return np.column_stack([xb, yb, zb])


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4)
    i = int(np.argmax([R[0, 0], R[1, 1], R[2, 2]]))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(max(1e-300, 1.0 + R[i, i] - R[j, j] - R[k, k]))
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = s / 4
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    q[3] = (R[k, j] - R[j, k]) / s
    return tuple(q)


@dataclass(frozen=True)
class TruthSample:
    t_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    v_mps: float          # surface speed
    omega_radps: float    # total yaw rate
    quat_xyzw: tuple[float, float, float, float]


class PlantSim:
    """Deterministic (noise off) or seeded-noise plant; `tick()` advances one mocap period.

    `membrane` and `wheels` are what the files say; `truth` (core/truth.py) how the simulated
    world differs from them: the plant drives on `truth.true_membrane(membrane)` with the true
    wheels and motor lag, and its poses show the robot `truth.mocap_latency_s` before their
    stamps. `self.membrane` is the true membrane, `self.believed_wheels` the geometry that
    turns a (v, ω) command into wheel speeds: `driver_wheels` (the driver's robot file, e.g. a
    calibrated one; its per-wheel radii where it has them), else the file's `wheels`. The
    wheels then turn at those rad/s and move the robot with the true radii and track
    (`true_wheel_radii_m`, `true_wheel_separation_m`: the file's × the truth's scales)."""

    def __init__(self, config: PlantConfig, membrane: MembraneProfile,
                 wheels: WheelGeometry = WheelGeometry(), truth: Truth = NOMINAL,
                 driver_wheels: WheelGeometry | None = None):
        self.config = config
        self.truth_model = truth
        self.membrane = truth.true_membrane(membrane)
        self.believed_wheels = wheels if driver_wheels is None else driver_wheels
        sl, sr = truth.wheel_radius_scale
        self.true_wheel_radii_m = (wheels.radius_left_m * sl, wheels.radius_right_m * sr)
        self.true_wheel_separation_m = wheels.wheel_separation_m * truth.wheel_separation_scale
        # the driver believes the file's own geometry: each wheel's radius cancels, and the
        # command is the file's (v, ω) × the truth's scales (exactly the old path when nominal)
        self._direct = driver_wheels is None or _geometry(driver_wheels) == _geometry(wheels)
        if truth.motor_time_constant_scale != 1.0:
            wheels = replace(wheels, motor_time_constant_s=wheels.motor_time_constant_s
                             * truth.motor_time_constant_scale)
        self.wheels = wheels
        self.rng = np.random.default_rng(config.seed)
        self.dt_ns = int(round(1e9 / config.mocap_rate_hz))
        self.dt_s = self.dt_ns * 1e-9
        self.t_ns = 0          # sim time in integer nanoseconds: exact tick arithmetic
        self.y = np.array([config.initial_x_m, config.initial_y_m, config.initial_yaw_rad,
                           config.initial_v_mps, 0.0])
        # released moving: until the first command the motors hold the initial speed
        self.cmd = (config.initial_v_mps, 0.0)
        self.cmd_stamp_s: float | None = 0.0 if config.initial_v_mps > 0 else None
        self.watchdog_trips = 0
        self._mocap_queue: deque = deque()
        self._prev_world_vel = None
        self._prev_R = None
        self._flat = membrane.is_flat
        self._truth: tuple | None = None      # (key, TruthSample) of the last evaluation
        self._history: deque = deque()        # (t, x, y, yaw): for the unmodelled latency
        self._mount = truth.imu_mount_matrix()

    # --- commands -------------------------------------------------------------------------
    def set_command(self, v_mps: float, omega_radps: float, stamp_s: float) -> bool:
        """A (v, ω) command, turned into wheel speeds with the believed geometry (the driver's)
        and realised by the true wheels (`Truth.true_twist` when that is the file's own)."""
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps) and math.isfinite(stamp_s)):
            return False
        if not self._direct:
            w = self.believed_wheels
            half = 0.5 * omega_radps * w.wheel_separation_m
            # φ̇_L,R = (v ∓ ω b/2) / R_L,R with the driver's numbers, realised by the true ones
            return self.set_wheel_command((v_mps - half) / w.radius_left_m,
                                          (v_mps + half) / w.radius_right_m, stamp_s)
        t = self.truth_model
        if t.wheel_radius_scale != (1.0, 1.0) or t.wheel_separation_scale != 1.0:
            v_mps, omega_radps = t.true_twist(v_mps, omega_radps,
                                              self.believed_wheels.wheel_separation_m)
        self._set(v_mps, omega_radps, stamp_s)
        return True

    def _set(self, v_mps: float, omega_radps: float, stamp_s: float) -> None:
        self.cmd = (float(v_mps), float(omega_radps))
        self.cmd_stamp_s = float(stamp_s)

    def set_wheel_command(self, left_radps: float, right_radps: float, stamp_s: float) -> bool:
        """Wheel speeds [rad/s], realised by the true radii and track."""
        if not (math.isfinite(left_radps) and math.isfinite(right_radps)
                and math.isfinite(stamp_s)):
            return False
        rl, rr = self.true_wheel_radii_m
        vl, vr = left_radps * rl, right_radps * rr
        self._set(0.5 * (vl + vr), (vr - vl) / self.true_wheel_separation_m, stamp_s)
        return True

    def true_wheel_speeds_radps(self) -> tuple[float, float]:
        """(left, right) rotation rates of the true wheels for the state's (v, ω_w): what an
        encoder counts (φ̇ = (v ∓ ω b'/2) / R'_L,R)."""
        v, w = float(self.y[3]), float(self.y[4])
        half = 0.5 * w * self.true_wheel_separation_m
        rl, rr = self.true_wheel_radii_m
        return (v - half) / rl, (v + half) / rr

    def active_command(self, now_s: float) -> tuple[float, float]:
        if self.cmd_stamp_s is None or now_s - self.cmd_stamp_s > self.config.cmd_timeout_s:
            if self.cmd_stamp_s is not None and self.cmd != (0.0, 0.0):
                self.watchdog_trips += 1
            return 0.0, 0.0
        return self.cmd

    # --- dynamics -------------------------------------------------------------------------
    def _rhs(self, y: np.ndarray, v_cmd: float, w_cmd: float, slip: tuple[float, float]):
        x, yy, yaw, v, w = y
        r = math.hypot(x, yy)
        phi = math.atan2(yy, x)
        theta = yaw - phi
        mem = self.membrane
        v_g = v * slip[0]
        w_g = w * slip[1]
        tau = self.wheels.motor_time_constant_s
        dv = (v_cmd - v) / tau if tau > 0 else 0.0
        dw = (w_cmd - w) / tau if tau > 0 else 0.0
        if self._flat:
            return np.array([v_g * math.cos(yaw), v_g * math.sin(yaw), w_g, dv, dw])
        dz = mem.dz_at(r) if r > 1e-9 else 0.0
        c, s = math.cos(theta), math.sin(theta)
        zp2 = dz * dz
        d2 = 1.0 + zp2 * c * c                            # D²
        psi = math.sqrt(1.0 + zp2)                        # Ψ
        dd = math.sqrt(d2)
        v_h = v_g / dd
        # the membrane's own turning a_mem = k_mem sin θ_s (θ_s: heading on the surface)
        a_mem = mem.k_at_mps2(r) * s / dd if r > 1e-9 else 0.0
        w_mem = membrane_turn_rate_radps(a_mem, v_g, self.wheels.slope_turn_max_radps)
        # a straight line on the surface, seen from above (the geodesic term of Eqs.
        # reformulate1/2 projected): s v_h (z' z'' c² + z'² s² / r) / Ψ²
        geo = 0.0
        if r > 1e-9 and zp2 > 0.0:
            geo = s * v_h * (dz * mem.d2z_at(r) * c * c + zp2 * s * s / r) / (psi * psi)
        yaw_dot = d2 / psi * (w_g + w_mem) + geo
        return np.array([v_h * math.cos(yaw), v_h * math.sin(yaw), yaw_dot, dv, dw])

    def tick(self) -> None:
        """Advance one mocap period with the command active at the tick's start."""
        v_cmd, w_cmd = self.active_command(self.t_s)
        if self.wheels.motor_time_constant_s <= 0:
            self.y[3], self.y[4] = v_cmd, w_cmd
        sig = self.config.slip_noise
        if sig > 0:
            # per-wheel ground speed factors → (v, ω) factors
            fl, fr = 1.0 + sig * self.rng.standard_normal(2)
            v, w = self.y[3], self.y[4]
            b = self.true_wheel_separation_m
            vl, vr = (v - w * b / 2) * fl, (v + w * b / 2) * fr
            slip = ((0.5 * (vl + vr) / v) if abs(v) > 1e-9 else 1.0,
                    ((vr - vl) / b / w) if abs(w) > 1e-9 else 1.0)
        else:
            slip = (1.0, 1.0)
        h = self.dt_s / self.config.substeps
        y = self.y
        for _ in range(self.config.substeps):
            k1 = self._rhs(y, v_cmd, w_cmd, slip)
            k2 = self._rhs(y + 0.5 * h * k1, v_cmd, w_cmd, slip)
            k3 = self._rhs(y + 0.5 * h * k2, v_cmd, w_cmd, slip)
            k4 = self._rhs(y + h * k3, v_cmd, w_cmd, slip)
            y = y + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        self.y = y
        self.t_ns += self.dt_ns
        if self.truth_model.mocap_latency_s > 0.0:
            self._remember()

    @property
    def t_s(self) -> float:
        return self.t_ns * 1e-9

    @t_s.setter
    def t_s(self, value: float) -> None:
        self.t_ns = int(round(value * 1e9))

    # --- outputs --------------------------------------------------------------------------
    def truth(self) -> TruthSample:
        # a pure function of (t, state, command): mocap() and sim/ground_truth (and the IMU
        # model's yaw rate) of one tick share one evaluation (~60 µs of numpy; a viewer's tap on
        # the 100 Hz ground truth cost a saturated sim up to ~5 % of its speed, this included)
        key = (self.t_ns, self.cmd, self.y.tobytes())
        cached = self._truth
        if cached is not None and cached[0] == key:
            return cached[1]
        x, y, yaw, v, w = self.y
        r = math.hypot(x, y)
        R = rotation_matrix(self.membrane, x, y, yaw, self._flat)
        d = self._rhs(self.y, *self.cmd, (1.0, 1.0))
        sample = TruthSample(self.t_s, float(x), float(y), float(self.membrane.z_m(r)),
                             math.atan2(math.sin(yaw), math.cos(yaw)), float(v), float(d[2]),
                             quaternion_xyzw(R))
        self._truth = (key, sample)     # one assignment: a reader never pairs key and sample
        return sample

    def mocap(self) -> list[tuple[float, float, float, float, tuple]]:
        """Mocap samples due now: (capture t, x, y, z, quaternion); noise, latency, dropouts."""
        c = self.config
        tr = self.truth()
        if c.mocap_dropout_prob <= 0 or self.rng.random() >= c.mocap_dropout_prob:
            x, y, yaw, z = tr.x_m, tr.y_m, tr.yaw_rad, tr.z_m
            if self.truth_model.mocap_latency_s > 0.0:
                x, y, yaw = self.shown_xy_yaw()
                z = float(self.membrane.z_m(math.hypot(x, y)))
            if c.mocap_noise_m > 0:
                x, y = np.array([x, y]) + c.mocap_noise_m * self.rng.standard_normal(2)
            if c.mocap_yaw_noise_rad > 0:
                yaw += c.mocap_yaw_noise_rad * self.rng.standard_normal()
            R = rotation_matrix(self.membrane, float(x), float(y), yaw, self._flat)
            self._mocap_queue.append((tr.t_s, float(x), float(y), z, quaternion_xyzw(R)))
        out = []
        while self._mocap_queue and self._mocap_queue[0][0] <= self.t_s - c.mocap_latency_s + 1e-9:
            out.append(self._mocap_queue.popleft())
        return out

    def _remember(self) -> None:
        """Keep the states of the last truth.mocap_latency_s (each tick's; the integrated yaw
        is continuous, so interpolating it never crosses ±π)."""
        h = self._history
        t = self.t_s
        if h and t < h[-1][0]:      # the clock was set back (a node re-stamping sim time)
            h.clear()
        h.append((t, float(self.y[0]), float(self.y[1]), float(self.y[2])))
        t_want = t - self.truth_model.mocap_latency_s
        while len(h) > 2 and h[1][0] <= t_want:
            h.popleft()

    def shown_xy_yaw(self) -> tuple[float, float, float]:
        """(x, y, yaw) that a pose stamped now shows: the robot truth.mocap_latency_s earlier,
        linear between ticks (before the run had lasted that long: its first state)."""
        h = self._history
        if not h or h[-1][0] != self.t_s:
            self._remember()
        t_want = self.t_s - self.truth_model.mocap_latency_s
        if len(h) == 1 or t_want <= h[0][0]:
            _, x, y, yaw = h[0]
        else:
            (t0, x0, y0, w0), (t1, x1, y1, w1) = h[0], h[1]
            f = min(1.0, (t_want - t0) / (t1 - t0)) if t1 > t0 else 1.0
            x, y, yaw = x0 + f * (x1 - x0), y0 + f * (y1 - y0), w0 + f * (w1 - w0)
        return x, y, math.atan2(math.sin(yaw), math.cos(yaw))

    def shown_pose(self) -> tuple[float, float, float, tuple[float, float, float, float]]:
        """(x, y, z, quaternion xyzw) a pose stamped now shows (noise-free; the NatNet
        emulator's frames): the truth `truth.mocap_latency_s` before now."""
        if self.truth_model.mocap_latency_s <= 0.0:
            tr = self.truth()
            return tr.x_m, tr.y_m, tr.z_m, tr.quat_xyzw
        x, y, yaw = self.shown_xy_yaw()
        R = rotation_matrix(self.membrane, x, y, yaw, self._flat)
        return x, y, float(self.membrane.z_m(math.hypot(x, y))), quaternion_xyzw(R)

    def imu(self, dt_s: float):
        """(specific force, angular velocity) in the body frame, REP 145 (gravity included)."""
        c = self.config
        x, y, yaw, v, w = self.y
        r = math.hypot(x, y)
        d = self._rhs(self.y, *self.cmd, (1.0, 1.0))
        dz = 0.0 if self._flat or r < 1e-9 else self.membrane.dz_at(r)
        r_dot = (x * d[0] + y * d[1]) / r if r > 1e-9 else 0.0
        vel = np.array([d[0], d[1], dz * r_dot])
        R = rotation_matrix(self.membrane, x, y, yaw, self._flat)
        if self._prev_world_vel is None or dt_s <= 0:
            acc = np.zeros(3)
            omega_b = np.array([0.0, 0.0, d[2]])
        else:
            acc = (vel - self._prev_world_vel) / dt_s
            dR = self._prev_R.T @ R                       # body rotation over dt
            omega_b = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0],
                                dR[1, 0] - dR[0, 1]]) / (2.0 * dt_s)
        self._prev_world_vel, self._prev_R = vel, R
        f = R.T @ (acc + np.array([0.0, 0.0, G_MPS2]))      # f = Rᵀ (a + g ẑ)
        mount = self._mount
        if mount is not None:            # the true IMU axes, rotated in base_link
            f, omega_b = mount.T @ f, mount.T @ omega_b
        f = f + c.imu_accel_bias_mps2
        g = omega_b + c.imu_gyro_bias_radps
        if c.imu_accel_noise_mps2 > 0:
            f = f + c.imu_accel_noise_mps2 * self.rng.standard_normal(3)
        if c.imu_gyro_noise_radps > 0:
            g = g + c.imu_gyro_noise_radps * self.rng.standard_normal(3)
        return f, g, quaternion_xyzw(R)
