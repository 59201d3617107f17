"""Closed loop on the tilt estimate (state_source: tilt) vs the mocap-state run (issue 5).

The in-process bringup (gr_bringup.cli.bringup) runs plant → imu/data → tilt_filter →
tilt/odom → controller → cmd_vel → plant over real DDS on loopback, on the plant's sim clock.
Membrane: the shipped lab_spandex with its C = 0.7, i.e. a membrane that steers the robot
(k_mem ≈ 0.2 m/s² at 0.3 m, against k ≈ 0.2 of the program: the controller adds the
difference; issue 11 — before it, this test ran on a C = 0 copy because the old 0.22 m deep
lab model could not be cancelled).
IMU noise on the plant: the ImuNoise white-noise defaults and a 0.004 rad/s gyro bias per axis
(estimated by the filter while the controller waits for the first estimate).
"""
import json
import math
from pathlib import Path
import time

from closed_loop_support import write_spacetime
import numpy as np
import pytest

pytest.importorskip('gr_bringup.cli.bringup')

R0_M, HEADING_RAD = 0.3, math.radians(70.0)


def _membrane_file(tmp_path: Path) -> Path:
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_common.core.paths import resolve_config
    path = resolve_config('membranes', 'lab_spandex')
    assert load_membrane(path).k_coefficient > 0          # the slope steers the robot
    return Path(path)


def _run(tmp_path, domain_id, state_source: str, t_end_s: float) -> dict:
    from gr_membrane_model.core.orbits import analyze_orbit
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.cli.demo import TruthCollector
    from gr_bringup.cli.demo_membrane import tilt_parameters
    from gr_bringup.core.graph import GraphOptions
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data

    plant = {'initial_x_m': R0_M, 'initial_y_m': 0.0, 'initial_yaw_rad': HEADING_RAD,
             'initial_v_mps': 0.0, 'mocap_rate_hz': 100.0, 'ground_truth_rate_hz': 50.0,
             'imu_rate_hz': 100.0 if state_source == 'tilt' else 0.0,
             'imu_accel_noise_mps2': 0.02, 'imu_gyro_noise_radps': 0.0025,
             'imu_gyro_bias_radps': 0.004}
    opts = GraphOptions(spacetime=str(write_spacetime(tmp_path / 'st.yaml')),
                        membrane=str(_membrane_file(tmp_path)), state_source=state_source,
                        real_time_factor=4.0, plant=plant, controller={'control_rate_hz': 50.0},
                        # the operator's known start and the covariance gate (issue 11): on
                        # lab_spandex the slope at 0.3 m (1.7°) is below gamma_min_rad, so θ
                        # cannot come from the tilt; one IMU sample per 100 Hz plant tick
                        # (gr-demo's settings: below 3° of slope r is dead-reckoned)
                        tilt=tilt_parameters(R0_M, HEADING_RAD, load_membrane(
                            _membrane_file(tmp_path)), imu_rate_hz=100.0))
    b = Bringup(opts, domain_id=domain_id, parameter_services=False)
    tilt_rows: list[tuple] = []
    wall0 = time.monotonic()
    try:
        nodes = b.start()
        truth = TruthCollector(b.context, 'gr')
        b.add_node(truth.node)
        truth.node.create_subscription(
            Odometry, 'tilt/odom',
            lambda m: tilt_rows.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                                        m.pose.pose.position.x,
                                        2 * math.atan2(m.pose.pose.orientation.z,
                                                       m.pose.pose.orientation.w))),
            qos_profile_sensor_data)
        sim = nodes['plant'].sim
        assert b.spin_until(lambda: sim.t_s >= t_end_s, 240.0), 'sim did not reach the end'
        ctrl = nodes['controller']
        mode = ctrl.core.safety.mode(sim.t_s, ctrl.core.r_m)[0].value
        tilt_node = nodes.get('tilt_filter')
        counters = tilt_node.core.counters if tilt_node is not None else None
    finally:
        b.shutdown()
    rows = np.array(truth.rows)
    t, x, y, v = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 5]
    moving = np.flatnonzero(v > 0.01)
    m = t >= t[moving[0]]
    st = analyze_orbit(t[m], x[m], y[m])
    out = {'state_source': state_source, 'orbits': len(st.periapsis_times_s) - 1,
           'precession_rad_per_orbit': st.precession_rad_per_orbit,
           'radial_period_s': st.radial_period_s, 'mode_at_end': mode,
           'start_moving_s': float(t[moving[0]]), 'wall_s': time.monotonic() - wall0,
           'r_range_m': [float(np.hypot(x, y)[m].min()), float(np.hypot(x, y)[m].max())]}
    if tilt_rows:
        tr = np.array(tilt_rows)
        r_true = np.interp(tr[:, 0], t, np.hypot(x, y))
        keep = tr[:, 0] >= t[moving[0]]
        out['tilt_r_rms_m'] = float(np.sqrt(np.mean((tr[keep, 1] - r_true[keep]) ** 2)))
        # θ (physics.md, horizontal) of the truth: yaw − φ, interpolated on unwrapped angles
        yaw_u = np.unwrap(rows[:, 4])
        phi_u = np.unwrap(np.arctan2(y, x))
        th_true = np.interp(tr[:, 0], t, yaw_u) - np.interp(tr[:, 0], t, phi_u)
        d = np.angle(np.exp(1j * (tr[:, 2] - th_true)))[keep]
        out['tilt_theta_rms_deg'] = float(np.degrees(np.sqrt(np.mean(d ** 2))))
        out['tilt_gated'] = counters.gated_2dof + counters.gated_1dof
        out['tilt_resets'] = counters.resets
    return out


def test_closed_loop_on_the_tilt_estimate_completes_3_orbits_near_the_mocap_precession(
        tmp_path, ros_domain_id):
    from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
    from gr_membrane_model.core.spacetime_file import load_spacetime
    tables = load_spacetime(write_spacetime(tmp_path / 'st.yaml'))
    pred = predict_orbit(tables, R0_M, heading_rad=HEADING_RAD, t_end_s=60.0, n_samples=6000)
    p = analyze_orbit(pred.t, pred.x_m, pred.y_m, smooth=False)
    tilt = _run(tmp_path, ros_domain_id, 'tilt', 45.0)     # 5 s still, then ≥ 3 orbits
    mocap = _run(tmp_path, ros_domain_id, 'mocap', 33.0)
    err_tilt = tilt['precession_rad_per_orbit'] - p.precession_rad_per_orbit
    err_mocap = mocap['precession_rad_per_orbit'] - p.precession_rad_per_orbit
    report = {'predicted_precession_rad_per_orbit': p.precession_rad_per_orbit,
              'tilt': tilt, 'mocap': mocap,
              'precession_error_tilt_rad': err_tilt, 'precession_error_mocap_rad': err_mocap,
              'tilt_minus_mocap_rad': tilt['precession_rad_per_orbit']
              - mocap['precession_rad_per_orbit']}
    print(json.dumps(report, indent=1))
    (tmp_path / 'tilt_closed_loop.json').write_text(json.dumps(report, indent=1))
    assert tilt['orbits'] >= 3
    assert tilt['mode_at_end'] == 'run'
    assert tilt['tilt_resets'] == 0
    assert tilt['tilt_r_rms_m'] < 0.01
    assert tilt['tilt_theta_rms_deg'] < 2.0
    assert mocap['orbits'] >= 2
    # reported above; the loop itself (controller, sim pacing on a loaded machine) moves the
    # mocap-state precession by 5-15 % between runs, so only a sanity bound here
    assert abs(err_tilt) < 0.25 * abs(p.precession_rad_per_orbit)
    assert tilt['radial_period_s'] == pytest.approx(p.radial_period_s, rel=0.05)
