"""The closed-loop realization of the law (core/realization.py, issue 24 item 3): what the
estimate learns of a robot that is not its files, that it stays bounded, and that the orbit it
buys is the programmed one. Runs on `core/closed_loop.run_loop` (the lockstep graph's loop
without ROS), the simulated truth differing from the files the controller reads."""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_membrane_model.core.truth import load_truth, Truth
from gr_robot_control.core.closed_loop import duration_for, run_loop
from gr_robot_control.core.realization import (CURVATURE_PER_M, Realization,
                                               RealizationEstimator, SPEED_SCALE, YAW_SCALE)
from gr_robot_control.core.robot import load_robot
from gr_robot_control.nodes.controller import realization_values
import pytest

ROBOT = load_robot(resolve_config('robots', 'lab_vehicle'))
LAB = load_truth(resolve_config('truth', 'lab_tolerances'))


@pytest.fixture(scope='module')
def strong():
    return load_spacetime(resolve_config('spacetimes', 'schwarzschild_strong'))


def _run(tables, truth, heading_deg=60.0, membrane=None, learn_s=10.0, orbits=3, **ctrl):
    h = math.radians(heading_deg)
    standing = membrane is not None and not membrane.is_flat
    d = duration_for(tables, 0.3, h, orbits, standing=standing) + learn_s
    return run_loop(tables, 0.3, h, d, membrane=membrane, robot=ROBOT, truth=truth,
                    controller=ctrl, settle_s=0.25 + learn_s)


def test_the_estimate_learns_the_wheels_and_the_delays_of_a_robot_unlike_its_file(strong):
    sl, sr, sb = 1.008, 0.995, 1.02
    truth = Truth(wheel_radius_scale=(sl, sr), wheel_separation_scale=sb,
                  motor_time_constant_scale=1.3, mocap_latency_s=0.004)
    run = _run(strong, truth, learn_s=20.0, orbits=2)
    e = run.controller.realization.filtered
    b = ROBOT.wheel_separation_m
    # the combinations a flat orbit shows: the speed along the path, the yaw rate per turn
    # rate and per speed (left/right difference: κ = (s_r − s_l) / (s_b b))
    assert e.speed_scale + 4.0 * e.beta_mps_per_radps == pytest.approx(
        (sl + sr) / 2 + 4.0 * b * (sr - sl) / 4, abs=6e-4)
    assert e.curvature_bias_per_m == pytest.approx((sr - sl) / (sb * b), abs=0.02)
    assert e.yaw_scale == pytest.approx((sl + sr) / 2 / sb, abs=0.006)
    # slower motors (0.039 s instead of the file's 0.03) and 4 ms of unmodelled latency
    assert e.extra_delay_s == pytest.approx(0.009 + 0.004, abs=0.0025)
    assert abs(run.precession_rel_error) < 0.03 and abs(run.period_rel_error) < 0.005


def test_the_estimate_learns_the_membranes_turning(strong):
    from gr_membrane_model.core.membrane_design import design_modulus, spacetime_target_k
    design = design_modulus(spacetime_target_k(strong), load_npm2=2.45, center_force_n=0.5,
                            inner_radius_m=0.05)
    mem = design.profile('designed')
    truth = Truth(k_coefficient_scale=0.93, membrane_depth_scale=1.04)
    run = _run(strong, truth, membrane=mem, learn_s=20.0, orbits=2)
    e = run.controller.realization.filtered
    assert e.membrane_turn_scale == pytest.approx(0.93 * 1.04, abs=0.004)
    assert abs(run.precession_rel_error) < 0.03 and abs(run.period_rel_error) < 0.005
    off = _run(strong, truth, membrane=mem, learn_s=20.0, orbits=2, realization='off')
    assert abs(off.precession_rel_error) > 0.3       # what the loop buys: -70 % without it


@pytest.mark.parametrize('heading_deg', [60.0, 95.0])
def test_lab_tolerances_on_the_flat_floor_within_3_percent(strong, heading_deg):
    run = _run(strong, LAB, heading_deg)
    assert run.measured.n_orbits >= 3
    assert abs(run.precession_rel_error) < 0.03, run.precession_rel_error
    assert abs(run.period_rel_error) < 0.005, run.period_rel_error


def test_the_perfect_twin_is_left_alone(strong):
    """Files right: the estimate stays at the files' values and the orbit is as without it."""
    on = _run(strong, Truth(), learn_s=0.0)
    off = _run(strong, Truth(), learn_s=0.0, realization='off')
    e = on.controller.realization.filtered
    assert abs(e.speed_scale - 1) < 3e-4 and abs(e.yaw_scale - 1) < 3e-3
    assert abs(e.curvature_bias_per_m) < 0.01 and abs(e.extra_delay_s) < 1e-3
    assert on.precession_rel_error == pytest.approx(off.precession_rel_error, abs=0.005)
    assert off.controller.realization is None


def test_garbage_measurements_stay_within_the_bands():
    """Poses that have nothing to do with the commands (a replayed bag, a swapped rigid body):
    every estimate stays in its band, and the corrected command within it of the law's."""
    est = RealizationEstimator(0.03, smooth_s=0.5)
    flat = (1.0, 1.0, 0.0)
    t, x, y, yaw = 0.0, 0.0, 0.0, 0.0
    for i in range(3000):
        t += 0.02
        x += 0.02 * (3.0 if i % 7 else -5.0)         # wild, inconsistent motion
        yaw += 0.5 * math.sin(i)
        est.observe(t, 0.15, 0.8, lambda v: 0.0, flat, True, x, y, yaw)
    e = est.estimate
    assert SPEED_SCALE[0] <= e.speed_scale <= SPEED_SCALE[1]
    assert YAW_SCALE[0] <= e.yaw_scale <= YAW_SCALE[1]
    assert CURVATURE_PER_M[0] <= e.curvature_bias_per_m <= CURVATURE_PER_M[1]
    v, w = e.command(0.15, 0.8, 0.0)
    assert 0.1 < v < 0.2 and 0.4 < w < 1.3
    assert all(math.isfinite(a) for a in (v, w))


def test_the_correction_inverts_the_model():
    r = Realization(speed_scale=1.01, beta_mps_per_radps=-2e-4, yaw_scale=0.98,
                    curvature_bias_per_m=-0.16, membrane_turn_scale=0.95)
    v_c, w_c = r.command(0.2, 1.0, 0.5)
    assert r.speed_scale * v_c + r.beta_mps_per_radps * w_c == pytest.approx(0.2)
    # the wheels' yaw rate plus the membrane's true share is the law's total
    assert (r.yaw_scale * w_c + r.curvature_bias_per_m * v_c + r.membrane_turn_scale * 0.5
            == pytest.approx(1.0 + 0.5))
    assert Realization().command(0.2, 1.0, 0.5) == (0.2, 1.0)


def test_diagnostics_name_every_estimate():
    keys = dict(realization_values(RealizationEstimator(0.03)))
    assert keys['realization'] == 'learning'
    for k in ('speed_scale', 'yaw_scale', 'curvature_bias_per_m', 'membrane_turn_scale',
              'extra_delay_s', 'speed_scale_sigma'):
        assert float(keys[k]) == pytest.approx(float(keys[k]))
    assert realization_values(None) == [('realization', 'off')]
