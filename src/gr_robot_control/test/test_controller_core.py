"""The controller core without ROS: law, saturation, limiter, safety machine, configuration."""
import math
from pathlib import Path

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_membrane_model.core.spacetime_file import SpacetimeTables
from gr_robot_control.core.controller import Command, ControlLaw, Controller, ControllerConfig, \
    Mode, RateLimiter, SafetyMonitor
from gr_robot_control.core.robot import load_robot, RobotFileError, RobotParams, saturate, \
    wheel_speeds_radps
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

ROBOT = RobotParams()
ROOT = Path(__file__).resolve().parents[3]


def _tables(k=0.05, v=0.2, r_min=0.05, r_max=1.2):
    r = np.linspace(r_min, r_max, 20)
    return SpacetimeTables('test', r, np.full_like(r, v), np.full_like(r, k),
                           {'spacetime.name': 'test'})


def _controller(k=0.05, v=0.2, **cfg):
    # the feed-forward law alone: these states are made up, not what the commands produced
    cfg.setdefault('realization', 'off')
    c = Controller(ControllerConfig(**cfg), ControlLaw(_tables(k, v), flat_floor()), ROBOT)
    return c


@settings(max_examples=200, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-50.0, 50.0))
def test_saturation_keeps_wheel_limits_and_curvature(v, omega):
    vs, ws, s = saturate(ROBOT, v, omega)
    left, right = wheel_speeds_radps(ROBOT, vs, ws)
    assert max(abs(left), abs(right)) <= ROBOT.max_wheel_speed_radps * (1 + 1e-9)
    assert abs(ws) <= ROBOT.max_omega_radps * (1 + 1e-9)
    assert 0.0 <= s <= 1.0
    # both scaled by one factor: κ = ω/v unchanged (compare cross-products, no division)
    assert vs * omega == pytest.approx(ws * v, abs=1e-12)


def test_left_turn_toward_the_centre_on_a_ccw_tangential_heading():
    c = _controller(k=0.05, v=0.2)
    c.update_state(0.0, 0.5, math.pi / 2, 0.2)
    cmd = c.step(0.01)
    assert cmd.mode is Mode.RUN
    assert cmd.omega_radps == pytest.approx(0.05 / 0.2)      # ω = k sin θ / v
    c.update_state(0.01, 0.5, -math.pi / 2, 0.2)
    assert c.step(0.02).omega_radps == pytest.approx(-0.05 / 0.2)


def test_membrane_turning_is_subtracted():
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    law = ControlLaw(_tables(k=0.05), mem)
    r = 0.6
    assert law.turn_accel_mps2(r, math.pi / 2) == pytest.approx(0.05 - mem.k_mps2(r))
    assert ControlLaw(_tables(k=0.05), flat_floor()).turn_accel_mps2(r, 0.3) == \
        pytest.approx(0.05 * math.sin(0.3))


def test_v_min_floors_the_speed_in_the_turn_law():
    c = _controller(k=0.05, v=0.01)                # a law slower than v_min, on its speed
    c.update_state(0.0, 0.5, math.pi / 2, 0.01)
    cmd = c.step(0.01)
    assert cmd.v_mps == pytest.approx(0.01)
    assert cmd.omega_radps == pytest.approx(0.05 / ROBOT.v_min_mps)


def test_a_start_from_rest_turns_along_the_path_of_the_law():
    """Below v(r) after a standing start: ω = κ v with the law's curvature κ = k sin θ / v(r)²
    (no blow-up at rest, and the path is the programmed orbit's while the robot speeds up)."""
    c = _controller(k=0.05, v=0.2)
    c.update_state(0.0, 0.5, math.pi / 2, 0.0)     # starting from rest: v ramps up
    cmd = c.step(0.01)
    assert 0.0 < cmd.v_mps < ROBOT.v_min_mps
    assert cmd.omega_radps == pytest.approx(0.05 * cmd.v_mps / 0.2 ** 2)
    for i in range(2, 200):                         # once on the law's speed: k sin θ / v
        c.update_state(0.01 * i, 0.5, math.pi / 2, cmd.v_mps)
        cmd = c.step(0.01 * i)
    assert cmd.v_mps == pytest.approx(0.2)
    assert cmd.omega_radps == pytest.approx(0.05 / 0.2)


def test_rate_limiter_respects_accel_and_jerk_and_does_not_overshoot():
    lim = RateLimiter(max_accel=0.5, max_jerk=5.0)
    dt, vs, accs = 0.01, [], []
    for _ in range(300):
        prev = lim.v
        vs.append(lim.step(0.2, dt))
        accs.append((vs[-1] - prev) / dt)
    assert max(accs) <= 0.5 + 1e-9
    assert np.max(np.abs(np.diff(accs))) / dt <= 5.0 + 1e-6
    assert max(vs) <= 0.2 + 1e-9
    assert vs[-1] == pytest.approx(0.2, abs=1e-6)


def test_stale_state_ramps_to_zero_and_recovers():
    c = _controller(state_timeout_s=0.2, stop_ramp_s=0.05)
    c.update_state(0.0, 0.5, math.pi / 2, 0.2)
    t, cmd = 0.0, None
    for i in range(1, 16):
        t = 0.01 * i
        cmd = c.step(t)
    assert cmd.mode is Mode.RUN and cmd.v_mps > 0.15
    zero_at = None
    for i in range(16, 100):
        t = 0.01 * i
        cmd = c.step(t)
        if cmd.v_mps == 0.0 and cmd.omega_radps == 0.0:
            zero_at = t
            break
    assert cmd.mode is Mode.STALE
    assert zero_at is not None and zero_at <= 0.2 + 0.05 + 0.01 + 1e-9
    c.update_state(t, 0.5, math.pi / 2, 0.0)
    assert c.step(t + 0.01).mode is Mode.RUN


def test_estop_latches_until_reset_not_until_false():
    c = _controller()
    c.update_state(0.0, 0.5, 1.0, 0.2)
    c.safety.note_estop(0.0, True)
    c.safety.note_estop(0.05, False)
    c.update_state(0.05, 0.5, 1.0, 0.2)
    cmd = c.step(0.06)
    assert (cmd.mode, cmd.v_mps, cmd.omega_radps) == (Mode.LATCHED, 0.0, 0.0)
    assert 'e-stop' in cmd.reason
    c.reset()
    c.update_state(0.07, 0.5, 1.0, 0.2)
    assert c.step(0.08).mode is Mode.RUN


def test_estop_heartbeat_silence_latches():
    s = SafetyMonitor(ControllerConfig(estop_timeout_s=0.5))
    s.note_state(0.0)
    s.note_estop(0.0, False)
    assert s.mode(0.1, 0.3)[0] is Mode.RUN
    s.note_state(0.6)
    assert s.mode(0.6, 0.3)[0] is Mode.LATCHED


@pytest.mark.parametrize('r_m, why', [(1.15, 'hard geofence'), (0.01, 'outside the spacetime')])
def test_hard_geofence_and_out_of_table_stop_and_latch(r_m, why):
    c = _controller(r_soft_m=1.0, r_hard_m=1.1)
    c.update_state(0.0, 0.5, 1.0, 0.2)
    c.step(0.01)
    c.update_state(0.01, r_m, 1.0, 0.2)
    cmd = c.step(0.02)
    assert (cmd.mode, cmd.v_mps, cmd.omega_radps) == (Mode.LATCHED, 0.0, 0.0)
    assert why in cmd.reason
    c.update_state(0.02, 0.5, 1.0, 0.2)     # back inside: still latched until reset
    assert c.step(0.03).mode is Mode.LATCHED


def test_soft_geofence_steers_inward_and_caps_speed():
    c = _controller(v=0.3, r_soft_m=1.0, r_hard_m=1.1, v_soft_cap_mps=0.1)
    c.update_state(0.0, 1.05, 0.3, 0.3)      # heading mostly outward, a little CCW
    cmd = None
    for i in range(100):
        c.update_state(i * 0.01, 1.05, 0.3, 0.3)
        cmd = c.step(i * 0.01 + 0.01)
    assert cmd.mode is Mode.SOFT
    assert cmd.v_mps <= 0.1 + 1e-9
    assert cmd.omega_radps > 0     # turning toward θ = π through the shorter way (CCW)


def test_non_finite_state_is_dropped_and_counted():
    c = _controller()
    assert not c.update_state(0.0, float('nan'), 1.0, 0.2)
    assert not c.update_state(0.0, 0.5, float('inf'), 0.2)
    assert c.safety.dropped_inputs == 2
    assert c.step(0.01).mode is Mode.WAITING


def test_waiting_until_a_velocity_estimate_arrives():
    c = _controller()
    c.update_state(0.0, 0.5, 1.0, None)
    assert c.step(0.01).mode is Mode.WAITING
    c.update_state(0.01, 0.5, 1.0, 0.2)
    cmd = c.step(0.02)
    assert cmd.mode is Mode.RUN and cmd.v_mps == pytest.approx(0.2, abs=0.01)


def test_spacetime_switch_is_one_reference_swap():
    c = _controller(k=0.05, v=0.2)
    c.update_state(0.0, 0.5, math.pi / 2, 0.2)
    c.step(0.01)
    c.set_law(ControlLaw(_tables(k=0.0, v=0.2), flat_floor()))
    assert c.step(0.02).omega_radps == 0.0
    assert isinstance(c._last, Command)


@pytest.mark.parametrize('kwargs, match', [
    ({'control_rate_hz': -1.0}, r'control_rate_hz must be >= 1.0, got -1.0'),
    ({'state_source': 'gps'}, r'state_source must be one of mocap\|tilt'),
    ({'r_soft_m': 1.2, 'r_hard_m': 1.1}, r'r_soft_m must be < r_hard_m'),
    ({'state_timeout_s': 'x'}, r'state_timeout_s must be a number'),
])
def test_invalid_controller_config_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ControllerConfig.from_mapping(kwargs)


def test_unknown_parameter_is_an_error():
    with pytest.raises(ValueError, match='bogus is not a parameter'):
        ControllerConfig.from_mapping({'bogus': 1})


def test_every_robot_file_loads():
    files = sorted((ROOT / 'config' / 'robots').glob('*.yaml'))
    assert files
    for f in files:
        robot = load_robot(f)
        assert robot.max_speed_mps > 0.3      # the paper's 0.225 m/s with margin


def test_bad_robot_file_names_the_field(tmp_path):
    p = tmp_path / 'bad.yaml'
    p.write_text('/**:\n  ros__parameters:\n    robot:\n      wheel_radius_m: -0.01\n')
    with pytest.raises(RobotFileError, match=r'robot.wheel_radius_m must be > 0.0, got -0.01'):
        load_robot(p)


def _constant_law(k_mps2: float, v_mps: float = 0.1):
    from gr_membrane_model.core.spacetime_file import tables_from_parameters
    r = [0.1 * i for i in range(1, 11)]
    tables = tables_from_parameters({
        'spacetime.name': 'constant', 'spacetime.r_table_m': r,
        'spacetime.v_table_mps': [v_mps] * len(r), 'spacetime.k_table_mps2': [k_mps2] * len(r)})
    return ControlLaw(tables, flat_floor())


def test_turning_reach_flags_where_the_robot_cannot_turn_as_the_law_asks():
    from gr_robot_control.core.controller import turning_reach
    robot = RobotParams(max_omega_radps=6.0, max_wheel_speed_radps=30.0, wheel_radius_m=0.016,
                        wheel_separation_m=0.08, v_min_mps=0.02)
    easy = turning_reach(_constant_law(0.5), robot)       # ω = 5 rad/s, wheel 18.75 rad/s
    assert easy.ok and easy.max_omega_required_radps == pytest.approx(5.0)
    assert easy.max_wheel_speed_required_radps == pytest.approx((0.1 + 5.0 * 0.04) / 0.016)
    hard = turning_reach(_constant_law(1.0), robot)       # ω = 10 rad/s > 6
    assert not hard.ok and hard.short_intervals_m == ((pytest.approx(0.1), pytest.approx(1.0)),)
    assert 'beyond the robot at r in [0.100, 1.000] m' in hard.describe()


def test_turning_reach_counts_the_membrane_turning_the_wheels_must_cancel():
    from gr_robot_control.core.controller import turning_reach
    law = _constant_law(0.0)
    membrane = load_membrane(resolve_config('membranes', 'lab_spandex'))
    # the slope yaws the vehicle at k_mem/v, up to slope_turn_max_radps (6): a robot that can
    # turn at only 4 rad/s cannot cancel that where k_mem / v > 4
    robot = RobotParams(max_omega_radps=4.0)
    assert turning_reach(law, robot).ok
    on_membrane = turning_reach(ControlLaw(law.tables, membrane), robot)
    assert not on_membrane.ok     # k_mem = C g |z'| is steep near the actuator


def _first_command(receipt_s, stamp_s=None, step_s=1.0):
    c = _controller(k=0.05, v=0.2, lead_s=0.04)
    assert c.update_state(receipt_s, 0.5, 0.3, 0.2, 0.0, stamp_s=stamp_s)
    return c.step(step_s)


def test_lead_counts_the_estimate_age_from_its_stamp_clamped_to_the_state_timeout():
    """The horizon is lead_s + (now − the time the estimate is of): an estimate stamped 10 ms
    before it was received predicts like an unstamped one received 10 ms earlier, so the order
    in which a clock and a state callback run cannot change the command."""
    stamped = _first_command(1.0, stamp_s=0.99)
    assert stamped.mode is Mode.RUN
    assert stamped.omega_radps == pytest.approx(_first_command(0.99).omega_radps, rel=1e-12)
    fresh = _first_command(1.0)
    assert abs(stamped.omega_radps - fresh.omega_radps) > 1e-4       # the 10 ms matter
    # a stamp from the future (clock offset) counts as age 0; a very old one as state_timeout_s
    future = _first_command(1.0, stamp_s=1.5)
    assert future.omega_radps == pytest.approx(fresh.omega_radps, rel=1e-12)
    assert _first_command(1.0, stamp_s=0.5).omega_radps == pytest.approx(
        _first_command(0.8).omega_radps, rel=1e-12)
    # unstamped (0) or non-finite stamps fall back to the receipt time
    for bad in (0.0, float('nan')):
        assert _first_command(1.0, stamp_s=bad).omega_radps == pytest.approx(
            fresh.omega_radps, rel=1e-12)
