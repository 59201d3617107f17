"""gr-calibrate: membrane profile, IMU mount and the membrane turning coefficient from recordings.

    gr-calibrate membrane INPUT... --name NAME [-o FILE] [--marker-height-m H] [--max-speed-mps V]
    gr-calibrate imu-mount INPUT [-o FILE]
    gr-calibrate k INPUT --membrane NAME [-o FILE] [--name NAME]
    gr-calibrate wheels INPUT [--robot FILE] [-o FILE] [--command auto|wheel_speeds|cmd_vel]

INPUT is a CSV file (columns in docs/tilt.md) or a rosbag2 MCAP recording (a bag directory or a
.mcap file; topics ending in `mocap/pose` (PoseStamped) and `imu/data` (Imu); for wheels
`mocap/pose` with `wheel_speeds` (Float64MultiArray) or `cmd_vel` (TwistStamped)). Outputs:
membrane and k write a membrane file (format of gr_membrane_model.core.membrane_profile; default
config/membranes/<name>.yaml); imu-mount writes a tilt filter parameter overlay with
`mount_rpy_rad` (default: printed only); wheels writes the --robot file with the calibrated
wheel radii and track and their 1σ (-o; default: printed only). A summary JSON line goes to
stdout.
Exit codes: 0 done, 1 the data cannot give the calibration, 2 bad arguments or unreadable input.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
import sys

import numpy as np

POSE_COLUMNS = ('t_s', 'x_m', 'y_m', 'z_m')
IMU_COLUMNS = ('ax_mps2', 'ay_mps2', 'az_mps2', 'gx_radps', 'gy_radps', 'gz_radps')
WHEEL_COLUMNS = ('yaw_rad', 'left_radps', 'right_radps', 'v_mps', 'omega_radps')


class InputError(ValueError):
    """An input file cannot be read as a calibration recording."""


def _float(cell: str) -> float:
    cell = cell.strip()
    if not cell:
        return math.nan
    return float(cell)


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """Columns by name as float arrays (empty cells → NaN)."""
    try:
        with open(path, newline='') as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise InputError(f'{path}: cannot read ({exc.strerror})') from None
    if not rows:
        raise InputError(f'{path}: no data rows')
    cols: dict[str, list[float]] = {k.strip(): [] for k in rows[0].keys() if k}
    for i, row in enumerate(rows, start=2):
        for k in cols:
            try:
                cols[k].append(_float(row.get(k, '') or ''))
            except ValueError:
                raise InputError(f'{path}:{i}: column {k} is not a number: '
                                 f'{row.get(k)!r}') from None
    return {k: np.asarray(v, dtype=float) for k, v in cols.items()}


def _mcap_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise InputError(f'{path}: a directory without .mcap files')
        return files
    return [path]


def _yaw_rad(q) -> float:
    """Heading of a quaternion: atan2(2(wz + xy), 1 − 2(y² + z²))."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def read_mcap(path: Path, wheels: bool = False) -> dict[str, np.ndarray]:
    """mocap/pose and imu/data of a rosbag2 MCAP recording as the CSV columns.

    Poses and IMU samples become separate rows (the other stream's columns NaN), ordered by the
    header stamp; stamps fall back to the log time when zero. With `wheels`, poses also give
    `yaw_rad`, and `cmd_vel` (TwistStamped: `v_mps`, `omega_radps` at its stamp) and
    `wheel_speeds` (Float64MultiArray [left, right] rad/s at its log time: it has no header)
    give rows of their own.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    names = POSE_COLUMNS + IMU_COLUMNS + (WHEEL_COLUMNS if wheels else ())
    width = len(names)
    col = {name: i for i, name in enumerate(names)}
    rows: list[list[float]] = []

    def row(t: float, **values) -> None:
        r = [math.nan] * width
        r[0] = t
        for k, v in values.items():
            r[col[k]] = float(v)
        rows.append(r)

    for f in _mcap_files(path):
        try:
            with open(f, 'rb') as fh:
                reader = make_reader(fh, decoder_factories=[DecoderFactory()])
                for _schema, channel, message, msg in reader.iter_decoded_messages():
                    topic = channel.topic
                    stamp = getattr(getattr(msg, 'header', None), 'stamp', None)
                    t = stamp.sec + stamp.nanosec * 1e-9 if stamp is not None else 0.0
                    if t <= 0:
                        t = message.log_time * 1e-9
                    if topic.endswith('mocap/pose'):
                        p = msg.pose.position
                        extra = {'yaw_rad': _yaw_rad(msg.pose.orientation)} if wheels else {}
                        row(t, x_m=p.x, y_m=p.y, z_m=p.z, **extra)
                    elif topic.endswith('imu/data'):
                        a, w = msg.linear_acceleration, msg.angular_velocity
                        row(t, ax_mps2=a.x, ay_mps2=a.y, az_mps2=a.z, gx_radps=w.x,
                            gy_radps=w.y, gz_radps=w.z)
                    elif wheels and topic.endswith('cmd_vel'):
                        tw = getattr(msg, 'twist', msg)          # TwistStamped (or Twist)
                        row(t, v_mps=tw.linear.x, omega_radps=tw.angular.z)
                    elif wheels and topic.endswith('wheel_speeds'):
                        data = list(msg.data)
                        if len(data) != 2:
                            raise InputError(f'{f}: {topic} must carry [left, right] rad/s, '
                                             f'got {data!r:.60}')
                        row(message.log_time * 1e-9, left_radps=data[0], right_radps=data[1])
        except OSError as exc:
            raise InputError(f'{f}: cannot read ({exc.strerror})') from None
        except InputError:
            raise
        except Exception as exc:  # noqa: B902 - any decoder failure is a bad input
            raise InputError(f'{f}: not a readable MCAP recording ({exc})') from None
    if not rows:
        raise InputError(f'{path}: no mocap/pose or imu/data messages')
    rows.sort(key=lambda r: r[0])
    arr = np.array(rows, dtype=float)
    return {name: arr[:, i] for i, name in enumerate(names)}


def read_input(path: str, wheels: bool = False) -> dict[str, np.ndarray]:
    p = Path(path)
    if not p.exists():
        raise InputError(f'{path}: no such file or directory')
    if p.suffix.lower() == '.csv':
        return read_csv(p)
    if p.is_dir() or p.suffix.lower() == '.mcap':
        return read_mcap(p, wheels)
    raise InputError(f'{path}: expected a .csv file, a .mcap file or a bag directory')


def read_inputs(paths) -> dict[str, np.ndarray]:
    tables = [read_input(p) for p in paths]
    keys = set().union(*tables)
    out = {}
    for k in keys:
        out[k] = np.concatenate([t.get(k, np.full(len(next(iter(t.values()))), np.nan))
                                 for t in tables])
    return out


def _need(table: dict, columns, what: str) -> None:
    missing = [c for c in columns if c not in table]
    if missing:
        raise InputError(f'{what} needs the columns {", ".join(columns)}; missing '
                         f'{", ".join(missing)}')


def _repo_membranes_dir() -> Path:
    from gr_common.core.paths import config_dirs
    dirs = config_dirs()
    return (dirs[0] if dirs else Path('config')) / 'membranes'


def _cmd_membrane(args) -> dict:
    from gr_membrane_model.core.membrane import membrane_file_text
    from gr_tracking_bridge.core.tilt.calibration import fit_membrane
    table = read_inputs(args.inputs)
    _need(table, POSE_COLUMNS, 'gr-calibrate membrane')
    x, y, z, t = table['x_m'], table['y_m'], table['z_m'], table['t_s']
    keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    if args.max_speed_mps is not None and keep.sum() > 2:
        # only (nearly) static poses: horizontal speed from neighbouring poses
        idx = np.flatnonzero(keep)
        sp = np.full(x.shape, np.inf)
        dt = np.gradient(t[idx])
        with np.errstate(divide='ignore', invalid='ignore'):
            sp[idx] = np.hypot(np.gradient(x[idx]), np.gradient(y[idx])) / dt
        keep &= sp <= args.max_speed_mps
    accel = None
    if all(c in table for c in IMU_COLUMNS[:3]) and np.isfinite(table['ax_mps2']).any():
        # IMU rows joined to pose rows by time (nearest sample, linear interpolation)
        fine = np.isfinite(table['ax_mps2'])
        accel = np.stack([np.interp(t, t[fine], table[c][fine]) for c in IMU_COLUMNS[:3]], 1)
        if args.mount_rpy_rad:
            from gr_membrane_model.core.imu_model import mount_rotation
            accel = accel @ mount_rotation(args.mount_rpy_rad).T     # sensor → base_link
        accel = accel[keep]
    fit = fit_membrane(x[keep], y[keep], z[keep], name=args.name, radius_m=args.radius_m,
                       marker_height_m=args.marker_height_m, k_coefficient=args.k_coefficient,
                       n_knots=args.knots, smoothing=args.smoothing, accel_mps2=accel,
                       slope_from=args.slope_from)
    out = Path(args.output) if args.output else _repo_membranes_dir() / f'{args.name}.yaml'
    extra = {'fit_slope_source': fit.slope_source,
             'fit_points': fit.n_points, 'fit_residual_rms_m': round(fit.residual_rms_m, 6),
             'fit_residual_max_m': round(fit.residual_max_m, 6)}
    if fit.gamma_residual_rms_rad is not None:
        extra['fit_gamma_residual_rms_rad'] = round(fit.gamma_residual_rms_rad, 6)
    command = 'gr-calibrate ' + ' '.join(sys.argv[1:]) if args.record_command else ''
    text = membrane_file_text(fit.profile, f'Measured with gr-calibrate membrane from '
                              f'{", ".join(Path(p).name for p in args.inputs)}', extra, command)
    text = text.replace('# Generated by gr_membrane_model.core.membrane; regenerate, do not edit'
                        ' by hand.', '# Generated by gr-calibrate membrane; re-run it to update.')
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return {'calibration': 'membrane', 'output': str(out), **extra,
            'r_max_m': float(np.hypot(x[keep], y[keep]).max())}


def _cmd_imu_mount(args) -> dict:
    from gr_tracking_bridge.core.tilt.calibration import fit_imu_mount
    table = read_inputs(args.inputs)
    _need(table, ('t_s',) + IMU_COLUMNS, 'gr-calibrate imu-mount')
    fine = np.all(np.isfinite(np.stack([table[c] for c in IMU_COLUMNS], 1)), axis=1)
    t = table['t_s'][fine]
    acc = np.stack([table[c][fine] for c in IMU_COLUMNS[:3]], 1)
    gyr = np.stack([table[c][fine] for c in IMU_COLUMNS[3:]], 1)
    if len(t) < 10:
        raise InputError('gr-calibrate imu-mount: fewer than 10 IMU samples')
    dt = float(np.median(np.diff(t)))
    cal = fit_imu_mount(acc, gyr, dt, min_turns=args.min_turns)
    # yaw is not observable from gravity and does not change roll/pitch (R ẑ = ẑ for Rz):
    # it is the known mounting yaw, given by the user
    rpy = [round(cal.roll_rad, 6), round(cal.pitch_rad, 6), float(args.mount_yaw_rad)]
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text('# Tilt filter overlay from gr-calibrate imu-mount; load after '
                       'tilt_filter.yaml.\n/**:\n  ros__parameters:\n'
                       f'    mount_rpy_rad: [{rpy[0]!r}, {rpy[1]!r}, {rpy[2]!r}]\n')
    return {'calibration': 'imu-mount', 'mount_rpy_rad': rpy, 'turns': round(cal.turns, 3),
            'samples': cal.n_samples, 'roll_deg': round(math.degrees(cal.roll_rad), 4),
            'pitch_deg': round(math.degrees(cal.pitch_rad), 4),
            'output': args.output or None}


def _cmd_k(args) -> dict:
    from gr_membrane_model.core.membrane import membrane_file_text
    from gr_membrane_model.core.membrane_profile import MembraneProfile, load_membrane
    from gr_common.core.paths import resolve_config
    from gr_tracking_bridge.core.tilt.calibration import fit_k_coefficient
    table = read_inputs(args.inputs)
    _need(table, ('t_s', 'x_m', 'y_m'), 'gr-calibrate k')
    try:
        mem = load_membrane(resolve_config('membranes', args.membrane))
    except FileNotFoundError as exc:
        raise InputError(str(exc)) from None
    fine = np.isfinite(table['x_m']) & np.isfinite(table['y_m'])
    fit = fit_k_coefficient(table['t_s'][fine], table['x_m'][fine], table['y_m'][fine], mem,
                            window=args.window)
    name = args.name or mem.name
    new = MembraneProfile(name=name, r_table_m=mem.r_table_m, z_table_m=mem.z_table_m,
                          radius_m=mem.radius_m, k_coefficient=fit.k_coefficient,
                          g_mps2=mem.g_mps2)
    out = Path(args.output) if args.output else _repo_membranes_dir() / f'{name}.yaml'
    extra = {'k_fit_points': fit.n_points, 'k_fit_residual_rms_mps2':
             round(fit.residual_rms_mps2, 6)}
    text = membrane_file_text(new, f'{mem.name} with C from gr-calibrate k '
                              f'({", ".join(Path(p).name for p in args.inputs)})', extra)
    text = text.replace('# Generated by gr_membrane_model.core.membrane; regenerate, do not edit'
                        ' by hand.', '# Generated by gr-calibrate k; re-run it to update.')
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return {'calibration': 'k', 'k_coefficient': round(fit.k_coefficient, 6),
            'previous_k_coefficient': mem.k_coefficient, 'output': str(out), **extra,
            'r_range_m': [round(a, 4) for a in fit.r_range_m]}


def _finite(table: dict, columns) -> np.ndarray:
    """Rows where every one of columns is present and finite."""
    if not all(c in table for c in columns):
        return np.zeros(len(table['t_s']), bool)
    return np.all(np.isfinite(np.stack([table[c] for c in columns], 1)), axis=1)


def _cmd_wheels(args) -> dict:
    from gr_common.core.paths import resolve_config
    from gr_tracking_bridge.core.wheel_calibration import (
        calibrated_robot_text, fit_wheel_geometry, read_robot_geometry, RobotFileError,
        WheelCalibrationError)
    try:
        robot_path = resolve_config('robots', args.robot)
        _, prior = read_robot_geometry(robot_path)
    except (FileNotFoundError, RobotFileError) as exc:
        raise InputError(str(exc)) from None
    table = read_input(args.input, wheels=True)
    _need(table, ('t_s', 'x_m', 'y_m', 'yaw_rad'), 'gr-calibrate wheels')
    t = table['t_s']
    pose = _finite(table, ('t_s', 'x_m', 'y_m', 'yaw_rad'))
    wheel = _finite(table, ('t_s', 'left_radps', 'right_radps'))
    twist = _finite(table, ('t_s', 'v_mps', 'omega_radps'))
    source = args.command
    if source == 'auto':
        source = 'wheel_speeds' if wheel.any() else 'cmd_vel'
    if source == 'wheel_speeds':
        if not wheel.any():
            raise InputError('gr-calibrate wheels --command wheel_speeds needs rows with '
                             't_s, left_radps, right_radps')
        tc, left, right = t[wheel], table['left_radps'][wheel], table['right_radps'][wheel]
    else:
        if not twist.any():
            raise InputError('gr-calibrate wheels needs commands: rows with t_s, left_radps, '
                             'right_radps (wheel_speeds) or t_s, v_mps, omega_radps (cmd_vel)')
        # the vehicle turned (v, ω) into wheel speeds with the geometry it believed: --robot
        tc = t[twist]
        left, right = prior.wheel_speeds_radps(table['v_mps'][twist],
                                               table['omega_radps'][twist])
    try:
        cal = fit_wheel_geometry(t[pose], table['x_m'][pose], table['y_m'][pose],
                                 table['yaw_rad'][pose], tc, left, right, prior,
                                 window_s=args.window_s,
                                 fit_time_constant=not args.fixed_time_constant,
                                 fit_marker_offset=not args.no_marker_offset,
                                 reject_sigma=args.reject_sigma)
    except WheelCalibrationError:
        raise
    except ValueError as exc:
        raise InputError(f'{args.input}: {exc}') from None
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(calibrated_robot_text(robot_path.read_text(), cal,
                                             f'{Path(args.input).name} ({source})'))
    summ = cal.summary()
    rel = {'wheel_radius_relative_sigma': summ['wheel_radius_sigma_m'] / cal.wheel_radius_m,
           'wheel_separation_relative_sigma':
               summ['wheel_separation_sigma_m'] / cal.wheel_separation_m}
    return {'calibration': 'wheels', 'commands': source, 'robot': str(robot_path),
            **{k: (round(v, 10) if isinstance(v, float) else v) for k, v in summ.items()},
            **{k: float(f'{v:.3g}') for k, v in rel.items()},
            'prior': {'wheel_radius_left_m': prior.wheel_radius_left_m,
                      'wheel_radius_right_m': prior.wheel_radius_right_m,
                      'wheel_separation_m': prior.wheel_separation_m,
                      'motor_time_constant_s': prior.motor_time_constant_s},
            'output': args.output or None}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-calibrate', description=__doc__.split('\n\n')[0])
    sub = ap.add_subparsers(dest='command', required=True)
    m = sub.add_parser('membrane', help='fit z(r) from vehicle heights (static placements or '
                       'slow passes)')
    m.add_argument('inputs', nargs='+', metavar='INPUT', help='CSV file(s) or MCAP bag(s)')
    m.add_argument('--name', default='measured', help='membrane name (and output file stem)')
    m.add_argument('-o', '--output', help='output membrane file (default '
                   'config/membranes/<name>.yaml)')
    m.add_argument('--marker-height-m', type=float, default=0.0,
                   help='height of the tracked marker above the surface [m]')
    m.add_argument('--radius-m', type=float, default=1.2, help='membrane radius [m]')
    m.add_argument('--k-coefficient', type=float, default=0.7,
                   help='C written to the file (calibrate it with gr-calibrate k)')
    m.add_argument('--max-speed-mps', type=float, default=None,
                   help='use only poses slower than this [m/s] (static placements)')
    m.add_argument('--knots', type=int, default=25, help='spline knots')
    m.add_argument('--slope-from', choices=('auto', 'imu', 'heights'), default='auto',
                   help='slopes from static IMU readings (auto: when the input has them) or '
                   'from the heights alone')
    m.add_argument('--mount-rpy-rad', type=float, nargs=3, metavar=('ROLL', 'PITCH', 'YAW'),
                   help='IMU mount (gr-calibrate imu-mount) applied to the IMU rows')
    m.add_argument('--smoothing', type=float, default=1e-4, help='spline smoothing weight')
    m.add_argument('--no-record-command', dest='record_command', action='store_false',
                   help='do not store the command line in the file')
    m.set_defaults(func=_cmd_membrane)
    i = sub.add_parser('imu-mount', help='IMU mount roll/pitch from a spin in place')
    i.add_argument('inputs', nargs='+', metavar='INPUT')
    i.add_argument('-o', '--output', help='write a tilt filter parameter overlay here')
    i.add_argument('--min-turns', type=float, default=1.0, help='whole turns required')
    i.add_argument('--mount-yaw-rad', type=float, default=0.0,
                   help='known yaw of the IMU axes in base_link [rad] (not observable from '
                   'gravity), copied into mount_rpy_rad')
    i.set_defaults(func=_cmd_imu_mount)
    k = sub.add_parser('k', help="C in k = C g |z'| from a constant-speed run")
    k.add_argument('inputs', nargs='+', metavar='INPUT')
    k.add_argument('--membrane', required=True, help='membrane name or file the run was on')
    k.add_argument('--name', help="name of the written membrane (default: the input's)")
    k.add_argument('-o', '--output', help='output membrane file (default '
                   'config/membranes/<name>.yaml)')
    k.add_argument('--window', type=int, default=31, help='Savitzky-Golay window [samples]')
    k.set_defaults(func=_cmd_k)
    w = sub.add_parser('wheels', help='wheel radii, track and motor lag from a mocap recording '
                       'of the calibration routine on a flat floor',
                       description='Fit the left and right wheel radii, the wheel separation '
                       'and the motor lag to the poses of a drive (the calibration routine of '
                       'gr_tracking_bridge.core.calibration_routine: straight passes, spins and '
                       'circles both ways) under its recorded commands, each value with its 1σ. '
                       'Flat floor only: on the membrane its slope turns the robot too.')
    w.add_argument('input', metavar='INPUT', help='CSV (t_s, x_m, y_m, yaw_rad rows and '
                   'left_radps, right_radps or v_mps, omega_radps rows) or an MCAP bag '
                   '(mocap/pose, wheel_speeds or cmd_vel)')
    w.add_argument('--robot', default='lab_vehicle', help='robot file the vehicle drove with '
                   '(name or path; the prior, and the geometry that turned cmd_vel into wheel '
                   'speeds)')
    w.add_argument('-o', '--output', help='write the calibrated robot file here (the --robot '
                   'file with wheel_radius_left_m, wheel_radius_right_m, wheel_radius_m, '
                   'wheel_separation_m and their *_sigma_m set); default: summary only')
    w.add_argument('--command', choices=('auto', 'wheel_speeds', 'cmd_vel'), default='auto',
                   help='which commands drove the wheels (auto: wheel_speeds when present)')
    w.add_argument('--window-s', type=float, default=10.0,
                   help='length of the windows, each placed by its own rigid transform [s]')
    w.add_argument('--fixed-time-constant', action='store_true',
                   help='take the motor lag from the robot file instead of fitting it')
    w.add_argument('--no-marker-offset', action='store_true',
                   help='assume the tracked point is the axle midpoint (do not fit its offset)')
    w.add_argument('--reject-sigma', type=float, default=5.0,
                   help='drop poses whose residual exceeds this many σ (once)')
    w.set_defaults(func=_cmd_wheels)
    return ap


def main(argv=None) -> int:
    from gr_tracking_bridge.core.tilt.calibration import CalibrationError
    from gr_tracking_bridge.core.wheel_calibration import WheelCalibrationError
    args = build_parser().parse_args(argv)
    try:
        summary = args.func(args)
    except InputError as exc:
        print(f'gr-calibrate: error: {exc}', file=sys.stderr)
        return 2
    except (CalibrationError, WheelCalibrationError) as exc:
        print(f'gr-calibrate: cannot calibrate: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
