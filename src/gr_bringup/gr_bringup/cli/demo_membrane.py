"""gr-demo on a membrane (issue 11): design it, start from rest, drive on the tilt estimate.

The paper's proposed experiment ("attach a tilt sensor to infer the radius and change the speed
accordingly"): a membrane designed so that its own turning k_mem(r) = C g |z'| is the
spacetime's k(r), and a vehicle that sets v(r̂) from the radius its IMU infers. Used by
`gr-demo --membrane M --state-source tilt --design` (cli/demo.py); ROS-free helpers here, the
one collector node imports rclpy lazily.

* `design_membrane(tables, out)`: `core.membrane_design.design_modulus` with the defaults of
  `python -m gr_membrane_model.core.membrane --design` (E(r), own weight, 0.5 N actuator), the
  file written into `out`;
* `tilt_parameters(r0, heading)`: the tilt filter for a standing start at the operator's known
  (r₀, θ₀) with a covariance gate: the controller gets no estimate (and the robot stays still)
  until σ_r, σ_θ are within the gates; the start-up window learns the gyro bias meanwhile;
* `plant_imu()`: the plant's IMU noise (the `ImuNoise` white-noise defaults and a 0.004 rad/s gyro
  bias per axis; accelerometer bias 0, i.e. after `gr-calibrate imu-mount`);
* `experiment_start`: the first instant the vehicle runs on its law (|v − v(r)| ≤ 1 %) after
  the controller engaged, plus the motor-lag settling;
* `tilt_error`: r and θ RMS of the tilt estimate against the ground truth over the analysed
  window.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

IMU_RATE_HZ = 50.0     # gr-demo's default: the demo orbit's radial period is 59 s


def plant_imu(imu_rate_hz: float = IMU_RATE_HZ) -> dict:
    """Plant parameters of the IMU run; the plant ticks at the IMU rate (it publishes at most
    one IMU sample per tick, so a faster IMU than the tick would read as gaps)."""
    return {'mocap_rate_hz': float(imu_rate_hz), 'imu_rate_hz': float(imu_rate_hz),
            'imu_accel_noise_mps2': 0.02, 'imu_gyro_noise_radps': 0.0025,
            'imu_gyro_bias_radps': 0.004}


def tilt_parameters(r0_m: float, heading_rad: float, membrane=None, sigma_r_m: float = 0.003,
                    sigma_theta_rad: float = 0.02, imu_rate_hz: float = IMU_RATE_HZ) -> dict:
    """Tilt filter parameters for a standing start at a known (r₀, θ₀) (placed by the operator,
    as in the paper's experiments: σ of a few mm and ~1°), gated at 2 cm / 6°.

    On a weakly sloped membrane (`weak_slope` at r₀: the designed Schwarzschild one is 4 mm deep,
    γ = 0.03°–0.14° on the demo orbit) the slope cannot locate r: 1 mg of accelerometer or
    compensation error is 0.06° of γ, i.e. 15 cm of r at γ' = 0.2°/m. There the γ row is
    de-weighted (σ_γ 0.05 rad) and the estimate is the dead reckoning of the EKF's own model
    (wheel speed + gyro) from the known start, with the process noise that dead reckoning
    actually shows (q_r 1 mm/√s, q_θ 0.002 rad/√s; measured: r RMS 5 mm, θ 0.6° over 3 orbits).
    """
    p = {'initial_r_m': float(r0_m), 'initial_theta_rad': float(heading_rad),
         'initial_sigma_r_m': float(sigma_r_m), 'initial_sigma_theta_rad': float(sigma_theta_rad),
         'gate_sigma_r_m': 0.02, 'gate_sigma_theta_rad': 0.1, 'imu_rate_hz': float(imu_rate_hz),
         # the speed input's lag = the drive's (robot file motor_time_constant_s)
         'speed_filter_tau_s': 0.03,
         # the robot holds still while the filter learns the gyro bias (σ/√N: 3.5e-4 → 1.6e-4
         # rad/s from 1 s to 5 s at 50 Hz, i.e. 3.7° → 1.6° of heading over 3 orbits)
         'startup_bias_s': 5.0}
    if membrane is not None and weak_slope(membrane, r0_m):
        # AHRS gain 1 (default 0.5): the slope's error here is the attitude path's, the blend of
        # gyro-propagated attitude and compensated accelerometer; measured on the fast table at
        # IMU 50 Hz, precession error by gain 0.1 / 0.5 / 1 / 2: +54 / +18.8 / +4.2 / -7.3 %
        p.update({'sigma_gamma_rad': 0.05, 'q_r_mps': 0.001, 'q_theta_radps': 0.002,
                  'ahrs_gain': 1.0})
    return p


def weak_slope(membrane, r_m: float, gamma_max_rad: float = math.radians(3.0)) -> bool:
    """True where the slope at the start radius is below 3°: tilt cannot give r there better
    than dead reckoning (attitude errors of 0.05°–0.1°, correlated over seconds, are cm of r
    at γ' ≈ 0.1 rad/m)."""
    return abs(float(membrane.gamma_rad(r_m))) < gamma_max_rad


def tilt_conditioning(membrane, summary: dict, imu_rate_hz: float) -> dict:
    """How well the tilt experiment is posed, for summary.json (issue 11): the slope γ along
    the measured orbit [periapsis, apoapsis], the predicted precession as a fraction of the
    azimuthal advance per radial period (2π + Δφ: the relative precession error is the
    azimuth error over this small part), and the relative errors of precession and period.

    Measured: the paper's Schwarzschild (r_s = 3.1 mm) on its 4.2 mm designed membrane, γ
    0.02°-0.22°, precession 0.076 rad = 1.2 % of the advance, a 59 s orbit; schwarzschild_strong
    (r_s = 2 cm), γ 0.8°-1.9°, 0.92 rad = 13 %, 9.7 s."""
    m, p = summary['measured'], summary['predicted']
    r = np.linspace(m['periapsis_m'], m['apoapsis_m'], 64)
    g = np.degrees(np.abs(np.asarray(membrane.gamma_rad(r), dtype=float)))
    dphi = float(p['precession_rad_per_orbit'])
    return {'imu_rate_hz': float(imu_rate_hz),
            'slope_deg_min': float(g.min()), 'slope_deg_max': float(g.max()),
            'precession_fraction_of_advance': abs(dphi) / (2.0 * math.pi + dphi),
            'relative_error': {k: (m[k] - p[k]) / abs(p[k]) for k in
                               ('precession_rad_per_orbit', 'radial_period_s')}}


def design_membrane(tables, out: Path) -> Path:
    """Design E(r) for the spacetime's k(r) (the `--design` defaults) and write the file."""
    from gr_membrane_model.core.membrane import write_membrane_file
    from gr_membrane_model.core.membrane_design import design_modulus, spacetime_target_k
    design = design_modulus(spacetime_target_k(tables), load_npm2=2.45, center_force_n=0.5,
                            inner_radius_m=0.05)
    name = f'{tables.name}_modulus_design'
    out.mkdir(parents=True, exist_ok=True)
    return write_membrane_file(
        design.profile(name), out / f'{name}.yaml',
        f'Membrane designed for the k(r) of spacetime {tables.name} by varying modulus '
        f'(core.membrane_design.design_modulus, via gr-demo --design); depth '
        f'{design.depth_m:.4g} m',
        {'center_force_n': float(design.center_force_n), 'actuator_radius_m': 0.05},
        command=f'python -m gr_membrane_model.core.membrane --design {tables.name} --out {out}')


def experiment_start(data: np.ndarray, tables, t_engaged: float | None,
                     settle_s: float) -> float:
    """Time the run starts on its law: after the controller engaged, the first ground-truth
    sample with |v − v(r)| ≤ 1 % (a standing start reaches v(r₀) by the rate limiter), plus
    settle_s. data rows: (t, x, y, z, yaw, v)."""
    t0 = data[0, 0] if t_engaged is None else t_engaged
    after = data[data[:, 0] >= t0]
    r = np.hypot(after[:, 1], after[:, 2])
    inside = (r >= tables.r_min_m) & (r <= tables.r_max_m)
    v_law = np.full(r.shape, np.nan)
    v_law[inside] = tables.v_mps(r[inside])
    ok = np.flatnonzero(np.abs(after[:, 5] - v_law) <= 0.01 * v_law)
    t_on = after[ok[0], 0] if ok.size else t0
    return float(t_on + settle_s)


def tilt_error(tilt_rows, truth: np.ndarray, t_from: float) -> dict:
    """{'r_rms_m', 'theta_rms_deg', 'samples'}: tilt/odom (t, r, θ) against the ground truth
    (t, x, y, z, yaw, v) interpolated at the estimate stamps, from t_from on."""
    tr = np.asarray([row[:3] for row in tilt_rows], dtype=float)
    if tr.size == 0:
        return {'r_rms_m': float('nan'), 'theta_rms_deg': float('nan'), 'samples': 0}
    t, x, y = truth[:, 0], truth[:, 1], truth[:, 2]
    keep = (tr[:, 0] >= t_from) & (tr[:, 0] <= t[-1])
    tr = tr[keep]
    r_true = np.interp(tr[:, 0], t, np.hypot(x, y))
    # θ (physics.md, horizontal) of the truth: yaw − φ on unwrapped angles
    th_true = np.interp(tr[:, 0], t, np.unwrap(truth[:, 4])) - \
        np.interp(tr[:, 0], t, np.unwrap(np.arctan2(y, x)))
    d = np.angle(np.exp(1j * (tr[:, 2] - th_true)))
    return {'r_rms_m': float(np.sqrt(np.mean((tr[:, 1] - r_true) ** 2))),
            'theta_rms_deg': float(np.degrees(np.sqrt(np.mean(d ** 2)))),
            'samples': int(tr.shape[0])}


def write_tilt_csv(path: Path, rows) -> None:
    """tilt/odom as it reached the controller: t_s, r_m, theta_rad (horizontal θ), v_mps (the
    speed input), omega_z_radps (bias-corrected gyro z)."""
    with open(path, 'w') as f:
        f.write('t_s,r_m,theta_rad,v_mps,omega_z_radps\n')
        f.writelines(f'{t:.6f},{r:.6f},{th:.6f},{v:.6f},{w:.6f}\n' for t, r, th, v, w in rows)


class TiltCollector:
    """Keeps (stamp, r, θ, v, ω_z) of every tilt/odom on a node (sensor QoS)."""

    def __init__(self, node):
        from nav_msgs.msg import Odometry
        from rclpy.qos import qos_profile_sensor_data
        self.rows: list[tuple] = []
        node.create_subscription(Odometry, 'tilt/odom', self._on, qos_profile_sensor_data)

    def _on(self, m) -> None:
        q = m.pose.pose.orientation
        self.rows.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                          m.pose.pose.position.x, 2.0 * math.atan2(q.z, q.w),
                          m.twist.twist.linear.x, m.twist.twist.angular.z))
