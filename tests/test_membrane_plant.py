"""The plant on a slope (issue 11): cruise = the paper's vehicle law, bounded turning, at rest.

The constant-speed limit is checked against an independent integrator of the vehicle on the
surface (`dynamics.vehicle_rhs(MembraneDrive(...), membrane=...)`, DOP853), the low-speed model
against its closed form, and a robot standing on a slope against "it does not move".
"""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.dynamics import MembraneDrive, simulate_vehicle, vehicle_rhs
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_membrane_model.core.plant import membrane_turn_rate_radps, PlantConfig, PlantSim, \
    WheelGeometry
import numpy as np
import pytest


def _lab():
    return load_membrane(resolve_config('membranes', 'lab_spandex'))


def _run(sim, v, w, seconds):
    for _ in range(int(round(seconds / sim.dt_s))):
        sim.set_command(v, w, sim.t_s)
        sim.tick()


def test_cruise_on_the_membrane_is_the_vehicle_law_of_dynamics():
    """ω_w = 0 at constant surface speed: the plant's RK4 = DOP853 on membrane_vehicle_rhs."""
    mem = _lab()
    v, r0, th0 = 0.25, 0.45, math.radians(60.0)
    wheels = WheelGeometry(motor_time_constant_s=0.0, slope_turn_max_radps=1e6)
    psi0 = math.atan2(math.sin(th0), math.cos(th0) / float(mem.psi(r0)))   # surface → horizontal
    sim = PlantSim(PlantConfig(initial_x_m=r0, initial_yaw_rad=psi0, initial_v_mps=v,
                               mocap_rate_hz=400.0, substeps=4), mem, wheels)
    t_end = 6.0
    ts, xs, ys = [0.0], [r0], [0.0]
    while sim.t_s < t_end - 1e-9:
        _run(sim, v, 0.0, sim.dt_s)
        ts.append(sim.t_s)
        xs.append(sim.y[0])
        ys.append(sim.y[1])
    ref = simulate_vehicle(MembraneDrive(mem, v), r0, th0, t_end_s=t_end, t_eval=np.array(ts),
                           rtol=1e-11, membrane=mem)
    assert ref.t.size == len(ts)
    err = np.hypot(np.array(xs) - ref.x_m, np.array(ys) - ref.y_m)
    assert err.max() < 1e-5, err.max()     # RK4 over 1.5 m of path; PCHIP kinks
    # and the rate itself, pointwise, where the slope's turn is within its limit
    fun = vehicle_rhs(MembraneDrive(mem, v), membrane=mem)
    for x, y, yaw in [(0.3, 0.1, 2.0), (-0.5, 0.4, -0.3), (0.1, -0.7, 1.1)]:
        d = sim._rhs(np.array([x, y, yaw, v, 0.0]), v, 0.0, (1.0, 1.0))
        np.testing.assert_allclose(d[:3], fun(0.0, np.array([x, y, yaw])), rtol=1e-9, atol=1e-12)


def test_turning_rate_is_a_over_v_at_cruise_and_bounded_below_it():
    a, cap = 0.8, 4.0
    assert membrane_turn_rate_radps(a, 0.3, cap) == pytest.approx(a / 0.3, rel=1e-15)
    v = np.linspace(0.0, 1.0, 2001)
    w = np.array([membrane_turn_rate_radps(a, x, cap) for x in v])
    assert np.all(np.abs(w) <= cap * (1 + 1e-12))
    assert w[0] == 0.0                                  # at rest: no turning
    assert np.all(np.diff(w[v <= a / cap]) > 0)         # while starting: grows with speed
    assert membrane_turn_rate_radps(-a, 0.1, cap) == -membrane_turn_rate_radps(a, 0.1, cap)


def test_robot_standing_on_a_slope_stays_put_and_keeps_its_heading():
    mem = _lab()
    r0, yaw0 = 0.4, math.radians(113.4)
    assert mem.k_mps2(r0) > 0.1
    sim = PlantSim(PlantConfig(initial_x_m=r0, initial_yaw_rad=yaw0), mem)
    _run(sim, 0.0, 0.0, 10.0)
    assert sim.y[0] == pytest.approx(r0, abs=1e-12)
    assert sim.y[1] == pytest.approx(0.0, abs=1e-12)
    assert sim.y[2] == pytest.approx(yaw0, abs=1e-12)
    # and its IMU reads the slope (gravity tilted by γ, no rotation)
    sim.imu(1 / 240)
    f, g, _q = sim.imu(1 / 240)
    gamma = math.atan2(math.hypot(f[0], f[1]), f[2])
    assert gamma == pytest.approx(float(mem.gamma_rad(r0)), abs=1e-9)
    np.testing.assert_allclose(g, 0.0, atol=1e-9)


def test_starting_from_rest_on_a_slope_turns_no_faster_than_the_drive_allows():
    mem = _lab()
    cap = 3.0
    wheels = WheelGeometry(motor_time_constant_s=0.03, slope_turn_max_radps=cap)
    sim = PlantSim(PlantConfig(initial_x_m=0.1, initial_yaw_rad=math.pi / 2, mocap_rate_hz=1000),
                   mem, wheels)
    rates = []
    for i in range(1000):                 # 1 s: a command ramp 0 → 0.2 m/s over 0.4 s
        v_cmd = min(0.2, 0.5 * sim.t_s)
        sim.set_command(v_cmd, 0.0, sim.t_s)
        sim.tick()
        d = sim._rhs(sim.y, v_cmd, 0.0, (1.0, 1.0))
        rates.append(d[2])
    rates = np.array(rates)
    # the old plant (k_mem sin θ / v_h) turned at 35 rad/s here at 1 mm/s; bounded now
    # (D²/Ψ ≤ 1 and the surface-geodesic term is O(v z'²))
    assert np.max(np.abs(rates)) < 1.05 * cap
    assert rates[0] < 0.2 * cap           # at first nearly at rest: nearly no turn
