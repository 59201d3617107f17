"""Parameters of the tilt filter (node `tilt_filter`): names, defaults, bounds, descriptions."""
from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import Any, Mapping

# (name, lower, upper, description with unit and what a wrong value breaks)
_BOUNDS: dict[str, tuple[float | None, float | None, str]] = {
    'imu_rate_hz': (1.0, 2000.0, 'nominal IMU sample rate [Hz]; sets the dt clamp (gap_factor / '
                    'rate) and the AHRS rate'),
    'cmd_timeout_s': (0.01, 10.0, 'speed input older than this [s] counts as v = 0; too long '
                      'compensates a stopped robot as if it still drove'),
    'speed_filter_tau_s': (0.0, 5.0, 'time constant [s] of the low-pass that turns the speed '
                           'input into v and dv/dt (0 = use the input as it is, dv/dt = 0)'),
    'max_accel_mps2': (0.01, 100.0, 'cap on |dv/dt| [m/s²] from the speed input (the drive '
                       'cannot do more; a command step would otherwise fake a tilt)'),
    'ahrs_gain': (0.0, 20.0, 'imufusion AHRS gain (accelerometer feedback) [1]; 0 = gyro only'),
    'acceleration_rejection_deg': (0.0, 90.0, 'imufusion bump guard [deg]: a compensated '
                                   'accelerometer this far from the attitude is ignored'),
    'rejection_timeout_s': (0.1, 60.0, 'imufusion recovery after this long rejecting [s]'),
    'startup_bias_s': (0.0, 60.0, 'stationary start-up window [s] averaged for the gyro bias'),
    'bias_tau_s': (0.1, 1e4, 'time constant [s] of the stationary gyro-bias update after '
                   'start-up'),
    'stationary_gyro_radps': (0.0, 1.0, 'gyro magnitude [rad/s] below which a robot with a zero '
                              'command counts as stationary (bias learning)'),
    'sigma_gamma_rad': (1e-6, 1.0, 'measurement noise σ of the slope γ [rad]'),
    'sigma_h': (1e-6, 1.0, 'noise σ of the horizontal gravity components [1]; σ_θ = σ_h / sin γ'),
    'gamma_min_rad': (0.0, 1.0, 'below this slope [rad] the θ measurement row is dropped '
                      '(θ is unobservable on a flat part)'),
    'q_r_mps': (0.0, 10.0, 'process noise of r [m/√s]'),
    'q_theta_radps': (0.0, 10.0, 'process noise of θ [rad/√s]'),
    'gate_chi2_2dof': (0.0, 1e6, 'innovation gate d² for [γ, θ] (χ² 2 dof, 99 % = 9.21)'),
    'gate_chi2_1dof': (0.0, 1e6, 'innovation gate d² for γ alone (χ² 1 dof, 99 % = 6.63)'),
    'gate_reset_count': (1.0, 1e6, 'this many gated updates in a row re-initialise r, θ from '
                         'the tilt (recovers from a wrong start)'),
    'r_min_m': (1e-4, 1.0, 'floor on r [m] in θ̇ = ω − v sin θ cos γ / r'),
    'initial_r_m': (-1.0, 10.0, 'start radius [m]; < 0 = from the first tilt reading'),
    'initial_sigma_r_m': (1e-4, 10.0, 'start σ of r [m]'),
    'initial_theta_rad': (-10.0, 10.0, 'start heading θ [rad] from the outward radial (the '
                          "operator's known start); outside [-π, π] = from the first tilt "
                          'reading (unobservable where γ < gamma_min_rad)'),
    'initial_sigma_theta_rad': (1e-4, 10.0, 'start σ of θ [rad] when initial_theta_rad is '
                                'given'),
    'gate_sigma_r_m': (0.0, 10.0, 'covariance gate: tilt/odom is published (the controller '
                       'drives) only once σ_r ≤ this [m]; 0 = no gate'),
    'gate_sigma_theta_rad': (0.0, 10.0, 'covariance gate on σ_θ [rad] (horizontal heading), '
                             'with gate_sigma_r_m; 0 = no gate on θ'),
    'gap_factor': (1.0, 100.0, 'dt is clamped to gap_factor / imu_rate_hz; a longer gap '
                   'inflates P instead of being integrated'),
    'gap_sigma_r_mps': (0.0, 10.0, 'r σ growth per second of dropout [m/s] (≈ top speed)'),
    'gap_sigma_theta_radps': (0.0, 100.0, 'θ σ growth per second of dropout [rad/s]'),
    'diagnostics_period_s': (0.05, 60.0, 'period of /diagnostics [s]'),
    'publish_every_n': (1.0, 1000.0, 'publish tilt/odom every n-th IMU sample'),
}
SPEED_SOURCES = ('cmd_vel', 'odom')


@dataclass(frozen=True)
class TiltFilterParams:
    """Every parameter of the tilt filter (SI units; see `_BOUNDS` for the meaning)."""

    membrane_file: str = 'lab_spandex'
    speed_source: str = 'cmd_vel'
    compensate: bool = True
    frame_id: str = 'membrane'
    child_frame_id: str = 'base_link'
    mount_rpy_rad: tuple = (0.0, 0.0, 0.0)
    imu_rate_hz: float = 200.0
    cmd_timeout_s: float = 0.5
    speed_filter_tau_s: float = 0.05
    max_accel_mps2: float = 2.0
    ahrs_gain: float = 0.5
    acceleration_rejection_deg: float = 10.0
    rejection_timeout_s: float = 5.0
    startup_bias_s: float = 1.0
    bias_tau_s: float = 30.0
    stationary_gyro_radps: float = 0.05
    sigma_gamma_rad: float = 0.004
    sigma_h: float = 0.004
    gamma_min_rad: float = 0.035
    q_r_mps: float = 0.02
    q_theta_radps: float = 0.02
    gate_chi2_2dof: float = 9.21
    gate_chi2_1dof: float = 6.63
    gate_reset_count: int = 400
    r_min_m: float = 0.05
    initial_r_m: float = -1.0
    initial_sigma_r_m: float = 0.3
    initial_theta_rad: float = -10.0
    initial_sigma_theta_rad: float = 0.05
    gate_sigma_r_m: float = 0.0
    gate_sigma_theta_rad: float = 0.0
    gap_factor: float = 3.0
    gap_sigma_r_mps: float = 0.7
    gap_sigma_theta_radps: float = 2.0
    diagnostics_period_s: float = 1.0
    publish_every_n: int = 1

    def __post_init__(self):
        for name, (lo, hi, _d) in _BOUNDS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f'{name} must be a finite number, got {v!r}')
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ValueError(f'{name} must be in [{lo}, {hi}], got {v!r}')
        if self.speed_source not in SPEED_SOURCES:
            raise ValueError(f'speed_source must be one of {SPEED_SOURCES}, '
                             f'got {self.speed_source!r}')
        if not isinstance(self.membrane_file, str) or not self.membrane_file:
            raise ValueError('membrane_file must be a non-empty string, '
                             f'got {self.membrane_file!r}')
        if not isinstance(self.compensate, bool):
            raise ValueError(f'compensate must be true or false, got {self.compensate!r}')
        m = self.mount_rpy_rad
        if (not isinstance(m, (list, tuple)) or len(m) != 3
                or not all(isinstance(a, (int, float)) and math.isfinite(a) for a in m)):
            raise ValueError(f'mount_rpy_rad must be 3 finite numbers [rad], got {m!r}')
        object.__setattr__(self, 'mount_rpy_rad', tuple(float(a) for a in m))
        for name in ('frame_id', 'child_frame_id'):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f'{name} must be a non-empty string, got {getattr(self, name)!r}')

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'TiltFilterParams':
        """From a flat mapping (unknown keys rejected); ints become floats where needed."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(mapping) - set(known))
        if unknown:
            raise ValueError(f'unknown tilt filter parameter {unknown[0]!r}')
        values = {}
        for k, v in mapping.items():
            default = known[k].default
            if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if isinstance(default, int) and not isinstance(default, bool) and isinstance(v, float):
                if not v.is_integer():
                    raise ValueError(f'{k} must be an integer, got {v!r}')
                v = int(v)
            values[k] = v
        return cls(**values)

    @staticmethod
    def describe(name: str) -> str:
        if name in _BOUNDS:
            return _BOUNDS[name][2]
        return {
            'membrane_file': 'membrane profile: a bare name in config/membranes/ or a path',
            'speed_source': 'speed used by the compensation: cmd_vel (commanded) or odom '
                            '(state/odom twist)',
            'compensate': 'subtract the kinematic acceleration (false only to show the bias)',
            'frame_id': 'tilt/odom header frame (azimuth-free membrane frame)',
            'child_frame_id': 'tilt/odom child frame',
            'mount_rpy_rad': 'IMU axes in base_link, roll pitch yaw [rad] '
                             '(gr-calibrate imu-mount)',
        }[name]

    @staticmethod
    def bounds(name: str) -> tuple[float | None, float | None] | None:
        b = _BOUNDS.get(name)
        return None if b is None else (b[0], b[1])
