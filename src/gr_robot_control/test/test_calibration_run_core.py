"""The calibration run's core: its phases and latches, and its tracking on the simulated plant
with a hidden truth, on the floor and on the lab membrane, with the joint fit of the wheels
and C (gr_tracking_bridge.core.wheel_calibration with a SurfaceTurning)."""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_membrane_model.core.plant import PlantConfig, PlantSim, read_wheel_geometry
from gr_membrane_model.core.truth import Truth
from gr_robot_control.core.calibration_run import CalibrationRun, CalibrationRunConfig, Phase
from gr_robot_control.core.robot import load_robot
from gr_tracking_bridge.core.routine_calibration import fit_depth_scale, static_mask
from gr_tracking_bridge.core.wheel_calibration import DriveGeometry, fit_wheel_geometry, \
    SurfaceTurning
import numpy as np
import pytest

ROBOT = load_robot(resolve_config('robots', 'lab_vehicle'))
BELIEVED = DriveGeometry(0.016, 0.016, 0.08, 0.03)
HIDDEN = Truth(wheel_radius_scale=(0.993, 1.006), wheel_separation_scale=0.985,
               k_coefficient_scale=1.07, membrane_depth_scale=0.97, mocap_latency_s=0.003,
               motor_time_constant_scale=1.2)
SHORT = {'speeds_mps': (0.15,), 'spin_radps': (2.0,), 'straight_m': 0.3, 'spin_turns': 1.0,
         'circle_radius_m': 0.2, 'circle_turns': 0.5}


def _run(**kw):
    return CalibrationRun(CalibrationRunConfig(**{**SHORT, 'start_delay_s': 0.5, **kw}), ROBOT)


def test_waits_for_state_then_holds_then_starts_from_the_pose_it_stands_on():
    run = _run()
    assert run.step(0.0).phase is Phase.WAITING
    run.note_state(0.0, 0.2, -0.1, 0.7)
    cmd = run.step(0.01)
    assert cmd.phase is Phase.HOLDING and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    t = 0.01
    while run.phase is Phase.HOLDING:
        t += 0.01
        run.note_state(t, 0.2, -0.1, 0.7)
        run.step(t)
    assert run.phase is Phase.RUNNING
    assert run.start_pose == (0.2, -0.1, 0.7)
    assert run.routine.start_x_m == 0.2 and run.routine.start_yaw_rad == 0.7
    assert t == pytest.approx(0.5, abs=0.02)


def _running(run, pose=(0.0, 0.0, 0.0)):
    t = 0.0
    while run.phase is not Phase.RUNNING:
        run.note_state(t, *pose)
        run.step(t)
        t += 0.01
    return t


def test_estop_latches_zero_even_after_it_is_released():
    run = _run()
    t = _running(run)
    run.note_state(t + 1.0, 0.0, 0.0, 0.0)
    assert run.step(t + 1.0).v_mps > 0.0                      # the first straight
    run.note_estop(True)
    run.note_estop(False)
    run.note_state(t + 1.01, 0.0, 0.0, 0.0)
    cmd = run.step(t + 1.01)
    assert cmd.phase is Phase.STOPPED and cmd.reason == 'e-stop engaged'
    assert (cmd.v_mps, cmd.omega_radps, cmd.left_radps, cmd.right_radps) == (0, 0, 0, 0)


def test_a_pose_beyond_r_hard_latches_the_geofence():
    run = _run(r_hard_m=0.8)
    t = _running(run)
    run.note_state(t, 0.81, 0.0, 0.0)
    cmd = run.step(t)
    assert cmd.phase is Phase.STOPPED and 'hard geofence: r=0.810 m > r_hard_m=0.8' in cmd.reason
    run.note_state(t + 0.01, 0.0, 0.0, 0.0)                    # back inside: still latched
    assert run.step(t + 0.01).phase is Phase.STOPPED


def test_stale_state_during_the_run_stops_and_latches():
    run = _run()
    t = _running(run)
    cmd = run.step(t + 0.5)
    assert cmd.phase is Phase.STOPPED and 'state stale during the run' in cmd.reason
    assert cmd.v_mps == 0.0


def test_a_start_whose_plan_leaves_the_fence_refuses_to_move():
    run = _run(r_hard_m=0.6, margin_m=0.1)
    for i in range(100):
        run.note_state(i * 0.01, 0.4, 0.0, 0.0)
        cmd = run.step(i * 0.01)
        assert cmd.v_mps == 0.0 and cmd.omega_radps == 0.0
    assert run.phase is Phase.STOPPED
    assert 'cannot start from (0.400, 0.000) m' in run.reason and 'fence' in run.reason


def test_bad_routine_parameters_name_the_field():
    with pytest.raises(ValueError, match='speeds_mps must be a non-empty list'):
        CalibrationRunConfig(speeds_mps=())
    with pytest.raises(ValueError, match='margin_m must be < r_hard_m'):
        CalibrationRunConfig(r_hard_m=0.5, margin_m=0.5)
    with pytest.raises(ValueError, match='wheel speed .* exceeds max_wheel_speed_radps'):
        CalibrationRun(CalibrationRunConfig(speeds_mps=(0.6,)), ROBOT)


DEFAULT = {k: getattr(CalibrationRunConfig(), k) for k in SHORT}   # 150 s


def drive(membrane, truth=HIDDEN, noise=(0.0005, 0.002), seed=1, routine=SHORT, **kw):
    """The player on PlantSim (100 Hz, poses → player → commands), as the graph runs it, and
    one second more after it is done; the poses (t, x, y, ψ, z) and the wheel commands
    (t, left, right) of the whole run."""
    cfg = CalibrationRunConfig(**{**routine, **kw})
    run = CalibrationRun(cfg, ROBOT, None if membrane.is_flat else membrane)
    wheels = read_wheel_geometry(resolve_config('robots', 'lab_vehicle'))
    sim = PlantSim(PlantConfig(mocap_rate_hz=100.0, initial_x_m=0.0, initial_y_m=0.0,
                               initial_yaw_rad=0.0, mocap_noise_m=noise[0],
                               mocap_yaw_noise_rad=noise[1], seed=seed), membrane, wheels, truth)
    poses, cmds = [], []
    after = 0
    while after < 100:
        after += run.phase in (Phase.DONE, Phase.STOPPED)
        t = sim.t_s
        cmd = run.step(t)
        sim.set_command(cmd.v_mps, cmd.omega_radps, t)
        cmds.append((t, cmd.left_radps, cmd.right_radps))
        sim.tick()
        for tc, x, y, z, q in sim.mocap():
            yaw = math.atan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
            poses.append((tc, x, y, yaw, z))
            run.note_state(sim.t_s, x, y, yaw)
    return run, sim, np.array(poses), np.array(cmds)


TRUE = {'wheel_radius_left_m': 0.016 * 0.993, 'wheel_radius_right_m': 0.016 * 1.006,
        'wheel_separation_m': 0.08 * 0.985, 'k_coefficient': 0.7 * 1.07}


def test_the_player_keeps_the_plan_on_the_floor_and_ends_where_it_started():
    run, sim, poses, _ = drive(flat_floor())
    assert run.phase is Phase.DONE
    assert run.max_tracking_error_m < 0.02          # open loop: the 1.3 % imbalance drifts cm
    assert math.hypot(*sim.y[:2]) < 0.005           # the routine returns to its start
    assert abs(sim.y[3]) < 1e-6                     # and stands still: zero commanded
    assert run.step(sim.t_s).v_mps == 0.0


@pytest.mark.slow
@pytest.mark.accuracy        # make test-accuracy (a minute of fitting)
def test_on_the_membrane_the_joint_fit_recovers_radii_track_and_c_within_2_sigma():
    """The slope turns the robot by 0.06–3 rad/s on this routine; a flat-floor fit reads it as
    wrong wheels (checked), the fit with the slope recovers each value within 2σ."""
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    run, sim, p, c = drive(mem, routine=DEFAULT)
    assert run.phase is Phase.DONE and run.max_tracking_error_m < 0.03
    depth = fit_depth_scale(p[:, 1], p[:, 2], p[:, 4], mem)
    assert abs(depth.scale - 0.97) < 3 * depth.scale_sigma
    args = (p[:, 0], p[:, 1], p[:, 2], p[:, 3], c[:, 0], c[:, 1], c[:, 2], BELIEVED)
    cal = fit_wheel_geometry(*args, surface=SurfaceTurning.from_membrane(mem, depth.scale))
    for name, true in TRUE.items():
        pull = (getattr(cal, name) - true) / cal.sigma(name)
        assert abs(pull) < 2.0, (name, getattr(cal, name), true, cal.sigma(name))
    assert cal.sigma('k_coefficient') / cal.k_coefficient < 2e-3
    assert cal.wheel_radius_sigma_m / cal.wheel_radius_m < 1e-3
    flat = fit_wheel_geometry(*args)
    assert abs(flat.wheel_radius_m - 0.016 * 0.9995) > 10 * flat.wheel_radius_sigma_m


def test_static_mask_keeps_only_samples_at_rest_for_settle_s():
    tc = np.array([0.0, 1.0, 2.0, 3.0])
    v = np.array([0.0, 0.1, 0.0, 0.0])
    t = np.array([0.2, 0.6, 1.5, 2.2, 2.6, 3.5])
    assert static_mask(t, tc, v, settle_s=0.5).tolist() == [False, True, False, False, True,
                                                            True]
