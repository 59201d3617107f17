"""The plant integrator and the closed loop without ROS: invariants and independent references."""
import math

from closed_loop_support import write_spacetime
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.dynamics import simulate_vehicle
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_membrane_model.core.orbits import analyze_orbit
from gr_membrane_model.core.plant import PlantConfig, PlantSim, quaternion_xyzw, \
    read_wheel_geometry, rotation_matrix, WheelGeometry
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.controller import ControlLaw, Controller, ControllerConfig
from gr_robot_control.core.robot import RobotParams
from gr_tracking_bridge.core.state_estimator import yaw_from_quaternion
import numpy as np
import pytest

NO_LAG = WheelGeometry(motor_time_constant_s=0.0)


def _run(sim, v, w, seconds):
    n = int(round(seconds / sim.dt_s))
    for _ in range(n):
        sim.set_command(v, w, sim.t_s)
        sim.tick()


def test_flat_floor_constant_speed_is_a_straight_line():
    sim = PlantSim(PlantConfig(initial_x_m=0.1, initial_y_m=0.2, initial_yaw_rad=0.7),
                   flat_floor(), NO_LAG)
    _run(sim, 0.2, 0.0, 2.0)
    x, y, yaw = sim.y[:3]
    d = 0.2 * sim.t_s
    assert x == pytest.approx(0.1 + d * math.cos(0.7), abs=1e-12)
    assert y == pytest.approx(0.2 + d * math.sin(0.7), abs=1e-12)
    assert yaw == pytest.approx(0.7, abs=1e-15)


def test_constant_turn_is_a_circle_of_radius_v_over_omega():
    sim = PlantSim(PlantConfig(initial_x_m=0.0, initial_y_m=0.0, initial_yaw_rad=0.0),
                   flat_floor(), NO_LAG)
    v, w = 0.2, 0.8   # centre (0, v/ω)
    pts = []
    for _ in range(500):
        _run(sim, v, w, 1.0 / 240)
        pts.append(sim.y[:2].copy())
    d = np.hypot(np.array(pts)[:, 0], np.array(pts)[:, 1] - v / w)
    assert np.max(np.abs(d - v / w)) < 1e-9


def test_first_order_motor_lag_reaches_63_percent_at_tau():
    tau = 0.05
    sim = PlantSim(PlantConfig(mocap_rate_hz=1000.0, substeps=4), flat_floor(),
                   WheelGeometry(motor_time_constant_s=tau))
    _run(sim, 0.2, 0.0, tau)
    assert sim.y[3] == pytest.approx(0.2 * (1 - math.exp(-1)), rel=1e-3)


def test_motor_watchdog_brakes_on_an_old_command():
    sim = PlantSim(PlantConfig(cmd_timeout_s=0.1), flat_floor(), NO_LAG)
    sim.set_command(0.2, 0.0, 0.0)
    for _ in range(int(0.09 * 240)):
        sim.tick()
    assert sim.y[3] == pytest.approx(0.2)
    for _ in range(10):
        sim.tick()
    assert sim.y[3] == 0.0
    assert sim.watchdog_trips > 0


def test_released_moving_holds_the_initial_speed_until_the_first_command():
    sim = PlantSim(PlantConfig(initial_v_mps=0.15, cmd_timeout_s=0.5), flat_floor())
    for _ in range(24):
        sim.tick()
    assert sim.y[3] == pytest.approx(0.15)


def test_noise_off_is_deterministic_and_seeded_noise_reproduces():
    def trace(seed, noise):
        cfg = PlantConfig(seed=seed, slip_noise=noise, mocap_noise_m=noise * 0.01)
        sim = PlantSim(cfg, flat_floor())
        out = []
        for _ in range(100):
            sim.set_command(0.2, 0.3, sim.t_s)
            sim.tick()
            out.extend(s[1] for s in sim.mocap())
        return np.array(out)
    np.testing.assert_array_equal(trace(0, 0.0), trace(1, 0.0))
    np.testing.assert_array_equal(trace(3, 0.05), trace(3, 0.05))
    assert not np.array_equal(trace(3, 0.05), trace(4, 0.05))


def test_mocap_latency_and_dropouts():
    sim = PlantSim(PlantConfig(mocap_latency_s=0.05, mocap_dropout_prob=0.5, seed=1),
                   flat_floor())
    got = []
    for _ in range(480):
        sim.tick()
        for s in sim.mocap():
            assert sim.t_s - s[0] == pytest.approx(0.05, abs=1.5 / 240)
            got.append(s)
    assert 0.35 * 480 < len(got) < 0.65 * 480


def test_membrane_turns_a_tangential_robot_toward_the_centre():
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    sim = PlantSim(PlantConfig(initial_x_m=0.6, initial_yaw_rad=math.pi / 2), mem, NO_LAG)
    _run(sim, 0.2, 0.0, 0.01)
    yaw_rate = (sim.y[2] - math.pi / 2) / sim.t_s
    assert yaw_rate > 0     # CCW heading, centre on the left: turns left
    # ψ̇ ≈ k_mem sin θ / v_h at the start
    assert yaw_rate == pytest.approx(mem.k_mps2(0.6) / 0.2, rel=0.05)


def test_orientation_is_on_the_surface_and_yaw_is_the_heading():
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    for x, y, yaw in [(0.5, 0.2, 1.0), (-0.3, 0.7, -2.5), (0.0, 0.9, 3.0)]:
        R = rotation_matrix(mem, x, y, yaw)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        q = quaternion_xyzw(R)
        assert yaw_from_quaternion(*q) == pytest.approx(yaw, abs=1e-12)
        r = math.hypot(x, y)
        gamma = math.atan(abs(mem.dz_dr(r)))
        assert math.acos(R[2, 2]) == pytest.approx(gamma, abs=1e-12)   # tilt = slope


def test_truth_is_shared_within_a_tick_and_fresh_after_a_tick_or_a_command():
    """truth() is evaluated once per (time, state, command): mocap, ground truth and the IMU
    of a tick share it, and nothing stale survives a tick or a new command."""
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    sim = PlantSim(PlantConfig(initial_x_m=0.5, initial_yaw_rad=1.0, initial_v_mps=0.1), mem)
    a = sim.truth()
    assert sim.truth() is a                       # same tick: one evaluation
    sim.mocap()
    assert sim.truth() is a
    sim.set_command(0.2, 0.5, 0.0)
    b = sim.truth()
    assert b is not a and b == a     # re-evaluated; the command acts through the motors
    sim.tick()
    c = sim.truth()
    assert c.t_s > b.t_s and (c.x_m, c.y_m) != (b.x_m, b.y_m)
    fresh = PlantSim(PlantConfig(initial_x_m=0.5, initial_yaw_rad=1.0, initial_v_mps=0.1), mem)
    fresh.set_command(0.2, 0.5, 0.0)
    fresh.tick()
    assert fresh.truth() == c                     # the cached sample is the computed one
    with pytest.raises(AttributeError):
        c.x_m = 0.0                               # shared: frozen


def test_imu_at_rest_on_a_flat_floor_reads_gravity():
    sim = PlantSim(PlantConfig(), flat_floor())
    sim.imu(0.005)
    f, g, _q = sim.imu(0.005)
    np.testing.assert_allclose(f, [0.0, 0.0, 9.80665], atol=1e-12)
    np.testing.assert_allclose(g, 0.0, atol=1e-12)


def test_robot_file_geometry_reaches_the_plant():
    w = read_wheel_geometry(resolve_config('robots', 'lab_vehicle'))
    assert w.wheel_separation_m > 0 and w.wheel_radius_m > 0


def test_closed_loop_without_ros_follows_the_offline_orbit(tmp_path):
    """Plant + controller cores at 240/100 Hz against DOP853 on the vehicle law (independent)."""
    tables = load_spacetime(write_spacetime(tmp_path / 'st.yaml'))
    r0, th = 0.3, math.radians(70)
    ref = simulate_vehicle(tables, r0, th, t_end_s=32.0, t_eval=np.arange(0, 32.0, 1 / 240))
    want = analyze_orbit(ref.t, ref.x_m, ref.y_m)
    robot = RobotParams()
    sim = PlantSim(PlantConfig(initial_x_m=r0, initial_yaw_rad=th,
                               initial_v_mps=tables.v_mps(r0)), flat_floor(),
                   WheelGeometry(motor_time_constant_s=robot.motor_time_constant_s))
    ctl = Controller(ControllerConfig(r_soft_m=1.1, r_hard_m=1.15, realization='off'),
                     ControlLaw(tables, flat_floor()), robot)
    ts, xs, ys = [], [], []
    while sim.t_s < 32.0:
        x, y, yaw, v = sim.y[:4]
        ctl.update_state(sim.t_s, math.hypot(x, y), yaw - math.atan2(y, x), v)
        if sim.t_ns % 10_000_000 < sim.dt_ns:     # 100 Hz control
            cmd = ctl.step(sim.t_s)
            sim.set_command(cmd.v_mps, cmd.omega_radps, sim.t_s)
        sim.tick()
        ts.append(sim.t_s)
        xs.append(sim.y[0])
        ys.append(sim.y[1])
    got = analyze_orbit(np.array(ts), np.array(xs), np.array(ys))
    assert got.n_orbits >= 2
    assert got.precession_rad_per_orbit == pytest.approx(want.precession_rad_per_orbit, rel=0.03)
    assert got.radial_period_s == pytest.approx(want.radial_period_s, rel=0.01)


def test_wheel_speed_command_is_the_same_motion_as_the_twist():
    a = PlantSim(PlantConfig(), flat_floor(), NO_LAG)
    b = PlantSim(PlantConfig(), flat_floor(), NO_LAG)
    w = b.wheels
    v, om = 0.2, 0.5
    left = (v - om * w.wheel_separation_m / 2) / w.wheel_radius_m
    right = (v + om * w.wheel_separation_m / 2) / w.wheel_radius_m
    for _ in range(100):
        a.set_command(v, om, a.t_s)
        b.set_wheel_command(left, right, b.t_s)
        a.tick()
        b.tick()
    np.testing.assert_allclose(a.y, b.y, atol=1e-12)
