"""Tilt filter core: geometry, compensation, EKF behaviour on dropouts, wrap-around, start-up."""
import math
from pathlib import Path

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.imu_model import ImuNoise
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_tracking_bridge.core.tilt import (kinematic_acceleration, slope_and_heading,
                                          SlopeTable, SpeedInput,
                                          surface_to_horizontal_heading, TiltFilter,
                                          TiltFilterParams)
from gr_tracking_bridge.core.tilt import offline as off
import numpy as np
import pytest
import yaml

RATE_HZ = 200.0
CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.fixture(scope='module')
def membrane():
    return load_membrane(resolve_config('membranes', 'lab_spandex'))


def test_a_12_degree_nose_up_reading_is_slope_12_heading_outward():
    # §3: at rest on a 12° slope, nose up, gravity in the body frame reads (0.208, 0, 0.978)
    g = (math.sin(math.radians(12)), 0.0, math.cos(math.radians(12)))
    gamma, theta = slope_and_heading(g)
    assert math.degrees(gamma) == pytest.approx(12.0)
    assert theta == pytest.approx(0.0)      # nose up = heading outward on a depression


def test_downslope_on_the_left_is_ccw_tangential():
    gamma, theta = slope_and_heading((0.0, -math.sin(0.2), math.cos(0.2)))
    assert gamma == pytest.approx(0.2) and theta == pytest.approx(math.pi / 2)


def test_compensation_of_a_steady_orbit_leaves_exactly_gravity():
    """§2: ω = (0, −Ω sin γ, Ω cos γ) ⇒ a_kin = (0, a_c cos γ, a_c sin γ) and f − a_kin = g n."""
    g, gam, v, r = 9.80665, 0.2, 0.5, 0.4
    omega = v / r
    a_c = v * v / r
    f = np.array([0.0, a_c * math.cos(gam) - g * math.sin(gam),
                  a_c * math.sin(gam) + g * math.cos(gam)])
    a_kin = np.array(kinematic_acceleration(v, 0.0, (0.0, -omega * math.sin(gam),
                                                     omega * math.cos(gam))))
    np.testing.assert_allclose(a_kin, [0.0, a_c * math.cos(gam), a_c * math.sin(gam)])
    np.testing.assert_allclose(f - a_kin, g * np.array([0.0, -math.sin(gam), math.cos(gam)]),
                               atol=1e-12)


def test_slope_table_matches_the_profile(membrane):
    table = SlopeTable(membrane)
    for r in (0.12, 0.3, 0.77, 1.1):
        g, dg = table.lookup(r)
        assert g == pytest.approx(membrane.gamma_rad(r), abs=2e-4)
        h = 1e-4
        num = (membrane.gamma_rad(r + h) - membrane.gamma_rad(r - h)) / (2 * h)
        assert dg == pytest.approx(num, rel=0.05, abs=5e-3)


def _circle_run(membrane, r_m=0.5, v_mps=0.3, t_s=12.0, ccw=True, drop=None, seed=0, **params):
    c = off.circle(membrane, r_m, v_mps, t_s, RATE_HZ, ccw=ccw)
    traj = off.rest(c.x_m[0], c.y_m[0], c.heading_rad[0], 2.0, RATE_HZ).then(c)
    imu = off.simulate_imu(membrane, traj, ImuNoise(accel_bias_mps2=(0, 0, 0), seed=seed))
    tilt = TiltFilter(membrane, TiltFilterParams(initial_r_m=r_m, **params))
    mask = None if drop is None else drop(traj.t_s)
    return off.run_filter(tilt, traj, imu.linear_acceleration_mps2, imu.angular_velocity_radps,
                          drop=mask)


def test_startup_estimates_the_gyro_bias(membrane):
    run = _circle_run(membrane, t_s=1.0)
    np.testing.assert_allclose(run.filter.gyro_bias_radps, ImuNoise().gyro_bias_radps,
                               atol=4 * 0.0025 / math.sqrt(200))


def test_a_dropout_inflates_the_covariance_and_the_filter_recovers(membrane):
    def drop(t):
        return (t > 7.0) & (t < 8.0)     # one second of lost IMU samples while orbiting
    run = _circle_run(membrane, drop=drop)
    c = run.filter.counters
    assert c.gaps == 1
    i_gap = int(np.searchsorted(run.t_s, 8.0))
    # P grew by (0.7 m/s · 1 s)² before the first update after the gap pulled it back down
    assert run.sigma_r_m[i_gap + 1] > 2 * run.sigma_r_m[i_gap - 300]
    late = run.mask(t_min_s=10.0)
    assert run.r_rms_m(late) < 0.01
    assert math.degrees(run.theta_rms_rad(late)) < 2.0


def test_theta_wraps_across_pi_without_innovation_spikes(membrane):
    """Spinning in place sweeps θ through ±π: no gated update, no reset, θ follows."""
    spin = off.spin_in_place(0.4, 0.0, 1.5, 10.0, RATE_HZ)
    traj = off.rest(0.4, 0.0, 0.0, 2.0, RATE_HZ).then(spin)
    imu = off.simulate_imu(membrane, traj, ImuNoise(accel_bias_mps2=(0, 0, 0), seed=4))
    tilt = TiltFilter(membrane, TiltFilterParams(initial_r_m=0.4))
    run = off.run_filter(tilt, traj, imu.linear_acceleration_mps2, imu.angular_velocity_radps)
    m = run.mask(t_min_s=3.0)
    assert np.any(np.abs(run.theta_true_rad[m]) > 3.1)          # it did cross ±π
    assert tilt.counters.gated_2dof == 0 and tilt.counters.resets == 0
    assert math.degrees(run.theta_rms_rad(m)) < 1.0
    assert run.r_rms_m(m) < 0.01


def test_clockwise_orbit_reads_minus_90_degrees(membrane):
    run = _circle_run(membrane, ccw=False, t_s=6.0)
    m = run.mask(t_min_s=4.0)
    assert np.degrees(np.median(run.theta_rad[m])) == pytest.approx(-90.0, abs=2.0)


def test_on_a_flat_floor_the_theta_row_is_dropped_and_nothing_diverges():
    floor = flat_floor()
    run = _circle_run(floor, t_s=4.0)
    c = run.filter.counters
    assert c.theta_row_dropped > 0.9 * c.updates
    assert np.all(np.isfinite(run.r_m[run.mask(t_min_s=3.0)]))
    assert np.all((run.r_m >= 0) & (run.r_m <= floor.radius_m) | np.isnan(run.r_m))


def test_non_finite_and_out_of_order_samples_are_dropped_and_counted(membrane):
    tilt = TiltFilter(membrane)
    g = (0.0, 0.0, 9.80665)
    assert tilt.update(1.0, g, (0, 0, 0)) is not None
    assert tilt.update(1.005, (math.nan, 0, 9.8), (0, 0, 0)) is None
    assert tilt.update(1.0, g, (0, 0, 0)) is None
    assert tilt.update(1.01, g, (0, 0, math.inf)) is None
    c = tilt.counters
    assert (c.samples, c.nonfinite, c.out_of_order) == (1, 2, 1)


def test_a_clock_jump_back_resets_the_filter_instead_of_dropping_everything(membrane):
    run = _circle_run(membrane, t_s=2.0)
    tilt = run.filter
    assert tilt.ekf.initialized
    g = (0.0, -1.0, 9.75)
    assert tilt.update(0.0, g, (0, 0, 0)) is not None        # sim restarted at t = 0
    assert tilt.counters.time_jumps == 1 and not tilt.ekf.initialized
    for k in range(1, 300):
        est = tilt.update(k / RATE_HZ, g, (0, 0, 0))
    assert est.initialized and tilt.counters.out_of_order == 0


def test_an_outlier_is_gated_not_absorbed(membrane):
    run = _circle_run(membrane, t_s=3.0)
    tilt = run.filter
    r_before = tilt.ekf.r
    applied, d2, rows = tilt.ekf.update(tilt.ekf.table.lookup(r_before)[0] + 0.2, tilt.ekf.th,
                                        1e-5, 1e-4)
    assert not applied and d2 > 9.21 and rows == 2
    assert tilt.ekf.r == r_before


def test_speed_input_low_pass_and_stale_commands():
    s = SpeedInput(tau_s=0.1, timeout_s=0.5)
    s.set(0.0, 0.3)
    v, dv, still = s.at(0.0)
    assert v == 0.0 and dv == pytest.approx(3.0) and not still
    for k in range(1, 101):
        v, dv, _ = s.at(k * 0.005)
    assert v == pytest.approx(0.3 * (1 - math.exp(-5.0)), rel=1e-6)
    v, dv, still = s.at(0.5 + 0.6)            # command now older than the timeout: v → 0
    assert dv < 0
    assert not s.set(2.0, math.nan)


def test_speed_input_caps_the_acceleration_of_a_command_step():
    s = SpeedInput(tau_s=0.05, timeout_s=0.5, max_accel_mps2=2.0)
    s.set(0.0, 0.5)
    v, dv, _ = s.at(0.0)
    assert dv == 2.0                          # not (0.5 − 0) / 0.05 = 10 m/s²
    v, dv, _ = s.at(0.01)
    assert v == pytest.approx(0.02)


@pytest.mark.parametrize('mapping,match', [
    ({'q_r_mps': -1.0}, r'q_r_mps must be in \[0.0, 10.0\], got -1.0'),
    ({'speed_source': 'gps'}, 'speed_source must be one of'),
    ({'mount_rpy_rad': [0.0, 0.1]}, 'mount_rpy_rad must be 3 finite numbers'),
    ({'imu_rate_hz': float('nan')}, 'imu_rate_hz must be a finite number'),
    ({'publish_every_n': 1.5}, 'publish_every_n must be an integer'),
    ({'bogus': 1}, "unknown tilt filter parameter 'bogus'"),
])
def test_params_reject_bad_values_naming_the_field(mapping, match):
    with pytest.raises(ValueError, match=match):
        TiltFilterParams.from_mapping(mapping)


def test_every_shipped_tilt_parameter_file_loads():
    files = sorted(CONFIG.glob('tilt*.yaml'))
    assert files
    for f in files:
        doc = yaml.safe_load(f.read_text())
        params = TiltFilterParams.from_mapping(doc['/**']['ros__parameters'])
        assert params == TiltFilterParams.from_mapping(dict(doc['/**']['ros__parameters']))
        resolve_config('membranes', params.membrane_file)


def test_surface_heading_projects_on_the_horizontal_heading_of_the_pose(membrane):
    """θ in the surface (what gravity gives) vs yaw − φ in the plane (physics.md θ)."""
    rng = np.random.default_rng(3)
    n = 200
    r, phi, yaw = rng.uniform(0.1, 1.1, n), rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    z = np.zeros(n)
    traj = off.Trajectory(z, r * np.cos(phi), r * np.sin(phi), yaw, z, z, z)
    theta_s = off.true_theta(membrane, traj)
    for i in range(n):
        th_h, d = surface_to_horizontal_heading(theta_s[i], float(membrane.gamma_rad(r[i])))
        assert math.remainder(th_h - (yaw[i] - phi[i]), 2 * math.pi) == pytest.approx(0, abs=1e-9)
        h = 1e-6
        num = (surface_to_horizontal_heading(theta_s[i] + h, float(membrane.gamma_rad(r[i])))[0]
               - surface_to_horizontal_heading(theta_s[i] - h,
                                               float(membrane.gamma_rad(r[i])))[0]) / (2 * h)
        assert d == pytest.approx(num, rel=1e-5)
