"""The tilt filter on the plant's IMU model during programmed Schwarzschild orbits (issue 5).

Noise model: `ImuNoise()` defaults (BMI088/ICM-42688 class at 200 Hz: white noise 0.02 m/s² and
0.0025 rad/s per sample, accelerometer bias ≈ 1–2 mg, gyro bias ≈ 0.2–0.35 °/s), plus a 1°
IMU mount error that `fit_imu_mount` calibrates from a simulated spin in place, and a 2 s
stationary start for the gyro-bias estimate. Speeds come from the trajectory (wheel odometry)
unless a scale error is applied. Trajectory: P1's `simulate_vehicle` with the Schwarzschild
program (config/spacetimes/schwarzschild_isotropic.yaml when shipped, else the paper's r_s =
3.1 mm, v(0.05 m) = 0.225 m/s programmed with `program_metric`) on config/membranes/lab_spandex.
"""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.imu_model import ImuNoise
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_tracking_bridge.core.tilt import offline as off
from gr_tracking_bridge.core.tilt import TiltFilter, TiltFilterParams
from gr_tracking_bridge.core.tilt.calibration import fit_imu_mount
import numpy as np
import pytest

RATE_HZ = 200.0
MOUNT_TRUE = (0.012, -0.015, 0.0)      # ≈ 1.1° of mount tilt, as mounted by hand


@pytest.fixture(scope='module')
def membrane():
    return load_membrane(resolve_config('membranes', 'lab_spandex'))


@pytest.fixture(scope='module')
def mount(membrane):
    """gr-calibrate imu-mount on a simulated four-turn spin in place near the rim."""
    spin = off.spin_in_place(1.0, 0.0, 1.0, 4 * 2 * math.pi + 0.5, RATE_HZ)
    imu = off.simulate_imu(membrane, spin, ImuNoise(seed=11), MOUNT_TRUE)
    return fit_imu_mount(imu.linear_acceleration_mps2, imu.angular_velocity_radps,
                         1.0 / RATE_HZ).mount_rpy_rad


def schwarzschild_source():
    try:
        from gr_membrane_model.core.spacetime_file import load_spacetime
        return load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))
    except (FileNotFoundError, ValueError):
        from gr_membrane_model.core.metrics import SchwarzschildIsotropic
        from gr_membrane_model.core.programming import program_metric
        return program_metric(SchwarzschildIsotropic(0.0031), 0.05, 0.225, r_max_m=1.2)


@pytest.fixture(scope='module')
def orbit(membrane):
    """One radial period of a precessing orbit between r ≈ 0.13 and 0.9 m, after 2 s at rest."""
    traj = off.vehicle_trajectory(schwarzschild_source(), membrane, 0.15, 1.2, 80.0, RATE_HZ)
    full = off.rest(traj.x_m[0], traj.y_m[0], traj.heading_rad[0], 2.0, RATE_HZ).then(traj)
    return full, off.simulate_imu(membrane, full, ImuNoise(seed=1), MOUNT_TRUE)


def _run(membrane, traj, imu, **params):
    tilt = TiltFilter(membrane, TiltFilterParams(**params))
    return off.run_filter(tilt, traj, imu.linear_acceleration_mps2, imu.angular_velocity_radps)


def test_orbit_spans_the_radii_of_the_issue(orbit):
    traj, _ = orbit
    assert traj.r_m.min() < 0.15 and traj.r_m.max() > 0.85
    assert np.ptp(traj.v_mps) > 0.05            # v(r) varies: v̇ ≠ 0 along the orbit


def test_r_and_theta_rms_on_a_schwarzschild_orbit_meet_the_issue_bounds(membrane, orbit, mount):
    traj, imu = orbit
    run = _run(membrane, traj, imu, mount_rpy_rad=mount)
    m = run.mask(t_min_s=7.0, r_lo_m=0.15, r_hi_m=1.0)     # 5 s after the start of motion
    assert m.sum() > 10000
    r_rms, th_rms = run.r_rms_m(m), run.theta_rms_rad(m)
    print(f'r RMS {r_rms * 1e3:.2f} mm, θ RMS {math.degrees(th_rms):.3f}°')
    assert r_rms <= 0.01
    assert math.degrees(th_rms) <= 2.0
    # and the published heading, projected on the horizontal plane (physics.md θ)
    assert math.degrees(run.theta_horizontal_rms_rad(m)) <= 2.0
    assert run.filter.counters.resets == 0


def test_gamma_bias_with_compensation_is_below_0p2_deg_on_the_orbit(membrane, orbit, mount):
    traj, imu = orbit
    run = _run(membrane, traj, imu, mount_rpy_rad=mount)
    m = run.mask(t_min_s=7.0, r_lo_m=0.15, r_hi_m=1.0)
    assert abs(math.degrees(run.gamma_bias_rad(m))) <= 0.2


@pytest.fixture(scope='module')
def fast_circle(membrane):
    """Steady orbit r = 0.5 m at 0.5 m/s (a_c = 0.5 m/s², γ ≈ 7.6°), after 2 s at rest."""
    c = off.circle(membrane, 0.5, 0.5, 20.0, RATE_HZ)
    traj = off.rest(c.x_m[0], c.y_m[0], c.heading_rad[0], 2.0, RATE_HZ).then(c)
    return traj, off.simulate_imu(membrane, traj, ImuNoise(seed=2), MOUNT_TRUE)


def test_compensation_removes_the_orbit_bias_and_without_it_the_bias_shows(
        membrane, fast_circle, mount):
    traj, imu = fast_circle
    with_comp = _run(membrane, traj, imu, mount_rpy_rad=mount, initial_r_m=0.5)
    without = _run(membrane, traj, imu, mount_rpy_rad=mount, initial_r_m=0.5, compensate=False)
    m = with_comp.mask(t_min_s=7.0)
    bias_with = math.degrees(with_comp.gamma_bias_rad(m))
    bias_without = math.degrees(without.gamma_bias_rad(m))
    print(f'γ bias with {bias_with:.3f}°, without {bias_without:.3f}°; θ RMS without '
          f'{math.degrees(without.theta_rms_rad(m)):.2f}°, r RMS without '
          f'{without.r_rms_m(m) * 1e3:.1f} mm')
    assert abs(bias_with) <= 0.2
    # the centripetal acceleration tilts the apparent gravity outward: γ reads low
    assert bias_without < -0.3
    assert abs(bias_without) > 5 * abs(bias_with)
    assert math.degrees(without.theta_rms_rad(m)) > 2.0
    assert without.r_rms_m(m) > 0.01 > with_comp.r_rms_m(m)


def test_a_steady_orbit_near_the_flat_rim_with_a_3_percent_speed_error_stays_within_1_cm(
        membrane, mount):
    """Near r = 1 m dγ/dr ≈ 0: r rests on the prediction ṙ = v cos θ cos γ and the weak γ row."""
    c = off.circle(membrane, 0.95, 0.3, 20.0, RATE_HZ)
    traj = off.rest(c.x_m[0], c.y_m[0], c.heading_rad[0], 2.0, RATE_HZ).then(c)
    imu = off.simulate_imu(membrane, traj, ImuNoise(seed=3), MOUNT_TRUE)
    tilt = TiltFilter(membrane, TiltFilterParams(mount_rpy_rad=mount, initial_r_m=0.95))
    run = off.run_filter(tilt, traj, imu.linear_acceleration_mps2, imu.angular_velocity_radps,
                         speed_scale=1.03)
    m = run.mask(t_min_s=7.0)
    assert run.r_rms_m(m) <= 0.01
    assert math.degrees(run.theta_rms_rad(m)) <= 2.0


def test_without_the_mount_calibration_the_radius_is_off_by_centimetres(membrane, orbit):
    """Why `gr-calibrate imu-mount` is part of the set-up: 1° of mount tilt moves γ by 1°."""
    traj, imu = orbit
    run = _run(membrane, traj, imu)
    m = run.mask(t_min_s=7.0, r_lo_m=0.15, r_hi_m=1.0)
    assert run.r_rms_m(m) > 0.03


def test_radial_legs_with_acceleration_keep_the_gamma_bias_small_only_with_compensation(
        membrane, mount):
    """§10: radial legs with v̇ ≠ 0 (±0.15 m/s², up to ≈ 0.3 m/s) out and back."""
    out = off.radial_leg(membrane, 0.2, 0.9, 0.15, RATE_HZ, phi_rad=0.7)
    back = off.radial_leg(membrane, 0.9, 0.2, 0.15, RATE_HZ, phi_rad=0.7)
    turn = off.spin_in_place(out.x_m[-1], out.y_m[-1], 1.0, math.pi, RATE_HZ,
                             heading0_rad=0.7)       # turn round in place at r = 0.9 m
    leg = out.then(turn).then(back)
    traj = off.rest(leg.x_m[0], leg.y_m[0], leg.heading_rad[0], 2.0, RATE_HZ).then(leg)
    imu = off.simulate_imu(membrane, traj, ImuNoise(seed=6), MOUNT_TRUE)
    runs = {c: _run(membrane, traj, imu, mount_rpy_rad=mount, initial_r_m=0.2, compensate=c)
            for c in (True, False)}
    m = runs[True].mask(t_min_s=4.0, r_lo_m=0.25, r_hi_m=0.85)
    bias = {c: math.degrees(np.mean(np.abs(runs[c].gamma_meas_rad - runs[c].gamma_true_rad)[m]))
            for c in runs}
    print(f'mean |γ error| with {bias[True]:.3f}°, without {bias[False]:.3f}°; r RMS with '
          f'{runs[True].r_rms_m(m) * 1e3:.1f} mm, without {runs[False].r_rms_m(m) * 1e3:.1f} mm')
    assert bias[True] <= 0.2
    assert bias[False] > 3 * bias[True]
    assert runs[True].r_rms_m(m) <= 0.01
