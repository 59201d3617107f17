"""gr-demo --calibrate: the calibration run in simulation, recorded and fitted, as a lab does it.

    gr-demo --calibrate --truth FILE --out DIR [--membrane M] [--calibration-repeats N]

Runs the sim graph with the truth's world (the plant: lab_vehicle and --membrane × --truth)
and the calibration routine's player (gr_robot_control calibration_run) in place of the
controller, in lockstep at --real-time-factor, records it (MCAP), then fits from the bag alone
(`gr_tracking_bridge.core.routine_calibration.calibrate_run`): the membrane's depth scale from
the vehicle's mocap z, the wheel radii, the track, the motor lag and, on a membrane, C jointly
(the slope's turning in the wheel model), and the IMU mount from the spins and pauses. Writes

    DIR/calibrated/robot.yaml        the believed robot file with the fitted radii and track
                                     and their *_sigma_m keys (as gr-calibrate wheels -o)
    DIR/calibrated/membrane.yaml     the membrane file with z × the fitted depth scale,
                                     k_coefficient the fitted C, k_coefficient_sigma (absolute)
                                     and depth_scale_sigma (relative); not on a flat floor
    DIR/calibrated/tilt_mount.yaml   the tilt filter overlay (mount_rpy_rad)
    DIR/calibrated/calibration.json  every fitted value with its 1σ and, in simulation, the
                                     truth and the pull (fitted − true) / σ
    DIR/<bag>/                       the recorded run

`gr-demo --calibrate --fit-bag BAG --out DIR [--membrane M] [--believed-robot R]` fits a
recorded run instead (the robot's: `gr-bringup hardware --calibration-run --record`).

Then `gr-demo --truth FILE --believed-robot DIR/calibrated/robot.yaml --believed-membrane
DIR/calibrated/membrane.yaml` runs the experiment on the calibrated files.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
import time

# the plant's sensors as a lab's (docs/tilt.md, "The calibration run")
MOCAP_NOISE_M = 0.0005
MOCAP_YAW_NOISE_RAD = 0.002
RATE_HZ = 100.0


def plant_parameters(seed: int = 0) -> dict:
    """Mocap and IMU at 100 Hz with realistic noise; the robot at rest at the centre."""
    return {'initial_x_m': 0.0, 'initial_y_m': 0.0, 'initial_yaw_rad': 0.0,
            'initial_v_mps': 0.0, 'mocap_rate_hz': RATE_HZ, 'imu_rate_hz': RATE_HZ,
            'ground_truth_rate_hz': 50.0, 'substeps': 2, 'mocap_noise_m': MOCAP_NOISE_M,
            'mocap_yaw_noise_rad': MOCAP_YAW_NOISE_RAD, 'imu_accel_noise_mps2': 0.02,
            'imu_gyro_noise_radps': 0.0025, 'imu_gyro_bias_radps': 0.004, 'seed': int(seed)}


def run_calibration(out: Path, truth: str | None = None, membrane: str = 'flat_floor',
                    repeats: int = 1, routine: dict | None = None,
                    believed_robot: str = '', real_time_factor: float = 20.0,
                    namespace: str = 'gr', domain_id: int | None = None, seed: int = 0,
                    timeout_s: float = 900.0, handle_signals: bool = False,
                    quiet: bool = False) -> dict:
    """Run, record and fit (module docstring); returns calibration.json's content.

    routine: extra calibration_run parameters (speeds_mps, straight_m, spin_turns, ...)."""
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.truth import load_truth_named
    from gr_robot_control.core.calibration_run import Phase

    world = load_truth_named(truth)
    robot_file = resolve_config('robots', believed_robot or 'lab_vehicle')
    on_membrane = membrane not in ('', 'flat', 'flat_floor')
    membrane_file = str(resolve_config('membranes', membrane)) if on_membrane else 'flat_floor'
    out.mkdir(parents=True, exist_ok=True)
    calibration = {'repeats': int(repeats), 'control_rate_hz': RATE_HZ, **(routine or {})}
    opts = GraphOptions(
        mode='sim', spacetime='flat', namespace=namespace, record=True, record_dir=str(out),
        real_time_factor=real_time_factor, plant=plant_parameters(seed),
        membrane=membrane_file, truth=world.source,
        believed_robot=str(robot_file) if believed_robot else '',
        calibration_run=True, calibration=calibration)
    wall0 = time.monotonic()
    bringup = Bringup(opts, domain_id=domain_id, parameter_services=False, executor='events')
    if handle_signals:
        bringup.handle_signals()
    try:
        nodes = bringup.start()
        player, plant = nodes['calibration_run'], nodes['plant']
        last_print = [time.monotonic()]

        def done() -> bool:
            core = player.core
            if not quiet and time.monotonic() - last_print[0] > 10.0:
                last_print[0] = time.monotonic()
                print(f'  sim {plant.sim.t_s:6.1f} s, {core.phase.value}, '
                      f'{100 * core.progress(plant.sim.t_s):.0f} %', flush=True)
            if core.phase is Phase.STOPPED:
                return True
            # one second of rest recorded after the routine's end
            return core.phase is Phase.DONE and player.done_at_s is not None and \
                plant.sim.t_s >= player.done_at_s + 1.0
        finished = bringup.spin_until(done, timeout_s)
        phase, reason = player.core.phase, player.core.reason
        status = player.status(plant.sim.t_s)
        bag_dir = nodes['recorder'].bag_dir
    finally:
        bringup.shutdown()
    wall = time.monotonic() - wall0
    if bringup.stop_requested:
        raise KeyboardInterrupt
    if not finished:
        raise RuntimeError(f'the calibration run did not end within {timeout_s} s wall')
    if phase is Phase.STOPPED:
        raise RuntimeError(f'the calibration run stopped: {reason}')
    result = fit_bag(Path(bag_dir), out / 'calibrated', robot_file, membrane_file, world)
    result['run'] = {'wall_time_s': wall, 'sim_time_s': status['duration_s'],
                     'real_time_factor': (status['duration_s'] or 0.0) / wall,
                     'bag': str(bag_dir), 'status': status,
                     'truth_file': world.source or None, 'membrane_file': membrane_file,
                     'robot_file': str(robot_file), 'mocap_noise_m': MOCAP_NOISE_M,
                     'mocap_yaw_noise_rad': MOCAP_YAW_NOISE_RAD}
    (out / 'calibrated' / 'calibration.json').write_text(json.dumps(result, indent=2) + '\n')
    if not quiet:
        print_result(result)
    return result


def fit_bag(bag: Path, out: Path, robot_file, membrane_file: str, world=None) -> dict:
    """Fit a recorded calibration run and write out/robot.yaml, membrane.yaml,
    tilt_mount.yaml; returns the values, σ, truth and pulls (calibration.json)."""
    from gr_membrane_model.core.membrane import membrane_file_text
    from gr_membrane_model.core.membrane_profile import load_membrane_named, MembraneProfile
    from gr_membrane_model.core.plant import read_wheel_geometry
    from gr_robot_control.core.robot import load_robot
    from gr_tracking_bridge.cli.calibrate import read_mcap
    from gr_tracking_bridge.core.routine_calibration import calibrate_run
    from gr_tracking_bridge.core.wheel_calibration import calibrated_robot_text, \
        read_robot_geometry
    _, prior = read_robot_geometry(robot_file)
    robot = load_robot(robot_file)
    believed_mem = load_membrane_named(membrane_file)
    table = read_mcap(bag, wheels=True)
    fit = calibrate_run(table, prior, believed_mem, robot.slope_turn_max_radps)
    cal, depth, mount = fit['wheels'], fit['depth'], fit['mount']
    out.mkdir(parents=True, exist_ok=True)
    (out / 'robot.yaml').write_text(calibrated_robot_text(
        Path(robot_file).read_text(), cal, f'gr-demo --calibrate, {bag.name}'))
    values: dict[str, dict] = {}

    def put(name, value, sigma, note=''):
        values[name] = {'value': float(value), 'sigma': float(sigma),
                        'relative_sigma': float(sigma / abs(value)) if value else None}
        if note:
            values[name]['note'] = note
    for name in ('wheel_radius_left_m', 'wheel_radius_right_m', 'wheel_separation_m'):
        put(name, getattr(cal, name), cal.sigma(name))
    put('wheel_radius_m', cal.wheel_radius_m, cal.wheel_radius_sigma_m,
        'the mean radius: the speed scale')
    put('motor_time_constant_s', cal.motor_time_constant_s, cal.sigma('motor_time_constant_s'),
        'absorbs any pure delay (mocap latency)')
    out_membrane = None
    if depth is not None:
        c_sig = cal.sigma('k_coefficient')
        put('k_coefficient', cal.k_coefficient, c_sig)
        put('membrane_depth_scale', depth.scale, depth.scale_sigma,
            f'z / z of {believed_mem.name}')
        mem = MembraneProfile(name=f'{believed_mem.name}_calibrated',
                              r_table_m=believed_mem.r_table_m,
                              z_table_m=fit['membrane'].z_table_m, radius_m=believed_mem.radius_m,
                              k_coefficient=cal.k_coefficient, g_mps2=believed_mem.g_mps2)
        extra = {'k_coefficient_sigma': float(f'{c_sig:.4g}'),
                 'depth_scale_sigma': float(f'{depth.scale_sigma / depth.scale:.4g}'),
                 'fitted_depth_scale': round(depth.scale, 7),
                 'fitted_depth_offset_m': round(depth.offset_m, 7)}
        text = membrane_file_text(mem, f'{believed_mem.name} calibrated by gr-demo --calibrate '
                                  f'({bag.name}): z × {depth.scale:.6f}, C fitted', extra)
        text = text.replace('# Generated by gr_membrane_model.core.membrane; regenerate, do '
                            'not edit by hand.', '# Generated by gr-demo --calibrate; re-run '
                            'the calibration to update.')
        out_membrane = out / 'membrane.yaml'
        out_membrane.write_text(text)
    if mount is not None:
        put('imu_mount_roll_rad', mount.roll_rad, mount.roll_sigma_rad)
        put('imu_mount_pitch_rad', mount.pitch_rad, mount.pitch_sigma_rad)
        (out / 'tilt_mount.yaml').write_text(
            '# Tilt filter overlay from gr-demo --calibrate; load after tilt_filter.yaml.\n'
            f'# 1σ: roll {mount.roll_sigma_rad:.2e} rad, pitch {mount.pitch_sigma_rad:.2e} rad '
            f'({mount.n_samples} static samples); yaw given, not fitted\n'
            '/**:\n  ros__parameters:\n'
            f'    mount_rpy_rad: [{mount.roll_rad!r}, {mount.pitch_rad!r}, '
            f'{mount.yaw_rad!r}]\n')
    result = {'values': values, 'wheels': cal.summary(),
              'depth': None if depth is None else vars(depth),
              'mount': None if mount is None else vars(mount),
              'files': {'robot': str(out / 'robot.yaml'),
                        'membrane': str(out_membrane) if out_membrane else None,
                        'tilt_mount': str(out / 'tilt_mount.yaml') if mount else None},
              'note': None if depth is not None else 'flat floor: no membrane file written'}
    if world is not None:
        world_robot = read_wheel_geometry(_world_robot())
        truth = true_values(world, world_robot, believed_mem if depth is not None else None)
        result['truth'] = truth
        result['pulls'] = {k: (values[k]['value'] - truth[k]) / values[k]['sigma']
                           for k in truth if k in values and values[k]['sigma'] > 0}
    return result


def fit_recorded(bag: Path, out: Path, robot: str = '', membrane: str = 'flat_floor') -> dict:
    """`gr-demo --calibrate --fit-bag BAG`: fit a recorded run (the robot's own, from
    `gr-bringup hardware --calibration-run --record`); no truth, so no pulls."""
    from gr_common.core.paths import resolve_config
    robot_file = resolve_config('robots', robot or 'lab_vehicle')
    on_membrane = membrane not in ('', 'flat', 'flat_floor')
    membrane_file = str(resolve_config('membranes', membrane)) if on_membrane else 'flat_floor'
    result = fit_bag(Path(bag), out / 'calibrated', robot_file, membrane_file)
    result['run'] = {'bag': str(bag), 'robot_file': str(robot_file),
                     'membrane_file': membrane_file}
    (out / 'calibrated' / 'calibration.json').write_text(json.dumps(result, indent=2) + '\n')
    print_result(result)
    return result


def _world_robot():
    from gr_common.core.paths import resolve_config
    return resolve_config('robots', 'lab_vehicle')      # the plant's robot (GraphOptions.robot)


def true_values(world, wheels, membrane) -> dict:
    """The simulated world's values of what the calibration fits."""
    sl, sr = world.wheel_radius_scale
    rl, rr = wheels.radius_left_m * sl, wheels.radius_right_m * sr
    out = {'wheel_radius_left_m': rl, 'wheel_radius_right_m': rr,
           'wheel_radius_m': 0.5 * (rl + rr),
           'wheel_separation_m': wheels.wheel_separation_m * world.wheel_separation_scale,
           # τ absorbs the pure delay the graph does not know (the truth's mocap latency)
           'motor_time_constant_s': wheels.motor_time_constant_s
           * world.motor_time_constant_scale + world.mocap_latency_s,
           'imu_mount_roll_rad': world.imu_mount_rpy_rad[0],
           'imu_mount_pitch_rad': world.imu_mount_rpy_rad[1]}
    if membrane is not None:
        out['k_coefficient'] = membrane.k_coefficient * world.k_coefficient_scale
        out['membrane_depth_scale'] = world.membrane_depth_scale
    return out


def print_result(result: dict) -> None:
    pulls = result.get('pulls', {})
    truth = result.get('truth', {})
    print('calibration (value ± 1σ, truth, pull):')
    for name, v in result['values'].items():
        line = f'  {name:24s} {v["value"]:.7g} ± {v["sigma"]:.2g}'
        if name in truth:
            line += f'   true {truth[name]:.7g}   pull {pulls.get(name, math.nan):+.2f}'
        print(line)
    for kind, path in result['files'].items():
        if path:
            print(f'  wrote {path}')
