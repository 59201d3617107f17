"""gr-demo: the closed-loop Schwarzschild simulation (`make demo`), results in --out.

Runs the sim graph in process (plant → state → controller, the same nodes and parameters as
`gr-bringup sim`) on the plant's accelerated sim clock for --orbits radial periods, records the
ground truth (ground_truth.csv) and an MCAP bag of every topic (--no-record: none), then
compares the orbit with the offline prediction from gr_membrane_model for the same initial state:

    runs/demo/orbit.png      simulated orbit over the predicted geodesic
    runs/demo/summary.json   {spacetime, initial: {r0_m, heading_deg},
                              measured/predicted: {precession_rad_per_orbit, radial_period_s,
                                                   semi_major_axis_m, eccentricity},
                              truth: {the seven keys of the truth file}, truth_file}
    runs/demo/run.json       wall time, sim time, real-time factor, node settings

Measured and predicted figures come from the same function, gr_membrane_model.core.orbits
.analyze_orbit.

With --calibrate (cli/demo_calibrate.py) it runs the calibration routine instead, records it
and fits the robot, the membrane and the IMU mount from the bag: DIR/calibrated/robot.yaml,
membrane.yaml, tilt_mount.yaml, calibration.json (docs/truth.md, docs/tilt.md §3).

Truth and belief (docs/truth.md): the plant simulates lab_vehicle on --membrane as --truth makes
them differ (default: the perfect twin, summary.json's `truth` then has the nominal values);
--believed-robot / --believed-membrane are files the controller, the tilt filter and the
plant's motor driver read instead (e.g. calibrated on that world), the plant keeps the others.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
import sys
import time

from gr_bringup.cli.demo_report import figures, plot_orbit, pre_periapsis_start, print_summary


class TruthCollector:
    """A plain node on sim/ground_truth keeping (t, x, y, yaw, v) rows."""

    def __init__(self, context, namespace: str):
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        self.node = Node('demo_truth', context=context, namespace=namespace,
                         start_parameter_services=False)
        self.rows: list[tuple] = []
        self.node.create_subscription(Odometry, 'sim/ground_truth', self._on, 1000)

    def _on(self, msg) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        if not self.rows or t > self.rows[-1][0]:
            self.rows.append((t, p.x, p.y, p.z, yaw, msg.twist.twist.linear.x))


def run_demo(out: Path, spacetime: str = 'schwarzschild_isotropic', r0_m: float = 0.3,
             heading_deg: float = 90.0, orbits: int = 5, real_time_factor: float = 8.0,
             start_before_periapsis: float = 0.2, settle_s: float = 0.25,
             mocap_rate_hz: float = 50.0, control_rate_hz: float = 50.0,
             record: bool = False, namespace: str = 'gr', domain_id: int | None = None,
             quiet: bool = False, timeout_s: float = 600.0,
             handle_signals: bool = False, lead_s: float = 0.04,
             membrane: str = 'flat_floor', state_source: str = 'mocap', design: bool = False,
             standing_start: bool | None = None, imu_rate_hz: float = 50.0,
             foxglove: dict | None = None, truth: str | None = None,
             believed_robot: str = '', believed_membrane: str = '',
             realization: str = 'auto', learn_s: float | None = None,
             tilt_params: dict | None = None) -> dict:
    """Run, record, analyse and plot; returns the summary dict.

    realization: the controller's closed-loop realization of the law (`auto`, core/
    realization.py) or the feed-forward law alone (`off`). learn_s: sim seconds the controller
    drives before the analysed window starts, so the realization estimate has learnt the robot
    (None: one radial period of the planned orbit with realization auto and a truth, else 0).
    tilt_params: extra tilt filter parameters (e.g. the calibrated mount_rpy_rad).

    truth: a truth file (path or bare name in config/truth/; None: the perfect twin): the
    plant's robot (lab_vehicle) and `membrane` (the designed one with `design`) differ from
    their files by it. believed_robot / believed_membrane: the files the controller, the tilt
    filter and the plant's motor driver read instead of lab_vehicle / `membrane` ('' = those).

    membrane / state_source / design (issue 11, cli/demo_membrane.py): the run on a membrane
    (designed for the spacetime first with `design`), from rest (`standing_start`, default on
    a membrane), on mocap or on the tilt estimate alone.

    `foxglove`: serve the run live (keywords of gr_live_view.nodes.hosting.serve: host, port,
    client_publish), with the prediction markers; None: no server."""
    import numpy as np

    from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.spacetime_file import load_spacetime
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    from gr_membrane_model.core.truth import load_truth_named

    world = load_truth_named(truth)     # before anything runs: a bad file names key and value
    if believed_robot:
        believed_robot = str(resolve_config('robots', believed_robot))
    if believed_membrane:
        believed_membrane = str(resolve_config('membranes', believed_membrane))
    out.mkdir(parents=True, exist_ok=True)
    path = resolve_config('spacetimes', spacetime)
    tables = load_spacetime(path)
    if start_before_periapsis:
        r0_m, heading_deg = pre_periapsis_start(tables, r0_m, heading_deg, start_before_periapsis)
    heading = math.radians(heading_deg)
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_bringup.cli import demo_membrane as dm
    if design:
        membrane = str(dm.design_membrane(tables, out))
    on_membrane = membrane != 'flat_floor'
    standing = on_membrane if standing_start is None else bool(standing_start)
    tilt = state_source == 'tilt'
    # the offline orbit fixes how long to run: up to the (orbits + 1)-th periapsis, plus a bit,
    # so `orbits` full radial periods lie between detected periapses
    probe = predict_orbit(tables, r0_m, heading_rad=heading, t_end_s=400.0, n_samples=8000)
    st = analyze_orbit(probe.t, probe.x_m, probe.y_m, smooth=False)
    t_radial = st.radial_period_s
    t_first = st.periapsis_times_s[0] if st.periapsis_times_s else t_radial
    if learn_s is None:      # the perfect twin has nothing to learn
        learn_s = t_radial if realization == 'auto' and not world.is_nominal else 0.0
    settle_s = settle_s + float(learn_s)      # the analysed window starts after the learning
    t_end = settle_s + t_first + orbits * t_radial + 0.12 * t_radial
    opts = GraphOptions(
        mode='sim', spacetime=str(path), namespace=namespace, record=record,
        record_dir=str(out), real_time_factor=real_time_factor,
        plant={'initial_x_m': r0_m, 'initial_y_m': 0.0, 'initial_yaw_rad': heading,
               'initial_v_mps': 0.0 if standing else float(tables.v_mps(r0_m)),
               'mocap_rate_hz': mocap_rate_hz,
               'imu_rate_hz': 0.0, 'ground_truth_rate_hz': 50.0, 'substeps': 2,
               **(dm.plant_imu(imu_rate_hz) if tilt else {})},
        membrane=str(resolve_config('membranes', membrane)) if on_membrane else membrane,
        state_source=state_source,
        truth=world.source, believed_robot=believed_robot, believed_membrane=believed_membrane,
        # the tilt filter's start and gates from the membrane it believes
        tilt={**dm.tilt_parameters(r0_m, heading, load_membrane(resolve_config(
            'membranes', believed_membrane or membrane)), imu_rate_hz=imu_rate_hz),
              **(tilt_params or {})} if tilt else {},
        # lead_s: the law is evaluated at the state predicted ahead by the loop's delay (motor
        # lag 0.03 s + half of the 50 Hz control period). Without it the delayed turning slowly
        # circularises the orbit: e drifted -7.6e-4 per orbit over 8 orbits, +6e-5 with it.
        controller={'control_rate_hz': control_rate_hz, 'lead_s': lead_s,
                    'realization': realization},
        markers=foxglove is not None)
    wall0 = time.monotonic()
    bringup = Bringup(opts, domain_id=domain_id, parameter_services=False, executor='events')
    if handle_signals:
        bringup.handle_signals()
    try:
        nodes = bringup.start()
        if foxglove is not None:
            from gr_live_view.nodes.hosting import serve
            serve(bringup, **foxglove)
        collector = TruthCollector(bringup.context, namespace)
        tilt_rows = dm.TiltCollector(collector.node).rows if tilt else []
        bringup.add_node(collector.node)
        plant = nodes['plant']
        last_print = [time.monotonic()]

        track = {'r': [], 'minima': []}

        def done() -> bool:
            # stop 0.1 T after the (orbits + 1)-th periapsis of the measured window (the sim is
            # noise-free: a periapsis is a local minimum of r), or at the planned end
            t = plant.sim.t_s
            engaged = nodes['controller'].first_command_s
            if not quiet and time.monotonic() - last_print[0] > 10.0:
                last_print[0] = time.monotonic()
                print(f'  sim {t:6.1f} / ~{t_end:.1f} s, periapses {len(track["minima"])}',
                      flush=True)
            if engaged is None or t < engaged + settle_s:
                return False
            r = track['r']
            if not r or t > r[-1][0]:
                r.append((t, float(np.hypot(*plant.sim.y[:2]))))
                if len(r) >= 3 and r[-2][1] < r[-3][1] and r[-2][1] <= r[-1][1]:
                    track['minima'].append(r[-2][0])
                del r[:-3]
            m = track['minima']
            if len(m) >= orbits + 1:
                return t >= m[orbits] + 0.1 * t_radial
            return t >= engaged + 2.0 * t_end
        finished = bringup.spin_until(done, timeout_s)
        ctrl = nodes['controller']
        ctrl_mode = ctrl.core.safety.mode(plant.sim.t_s, ctrl.core.r_m)[0].value
        t_engaged = ctrl.first_command_s
        est = ctrl.core.realization
        learnt = None if est is None else {**est.estimate.__dict__, 'updates': est.updates,
                                           'sigma': est.sigmas()}
        bag_dir = nodes['recorder'].bag_dir if record and 'recorder' in nodes else None
    finally:
        bringup.shutdown()
    wall = time.monotonic() - wall0
    if bringup.stop_requested:
        raise KeyboardInterrupt
    if not finished:
        raise RuntimeError(f'demo did not reach {t_end:.1f} sim s within {timeout_s} s wall')
    rows = collector.rows
    with open(out / 'ground_truth.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['t_s', 'x_m', 'y_m', 'z_m', 'yaw_rad', 'v_mps'])
        w.writerows(rows)
    data = np.asarray(rows)
    # the experiment starts when the controller has taken over (its first command) and the
    # motor lag has settled (settle_s); the offline prediction starts from the ground-truth
    # state at that instant, rotated to φ = 0
    truth = data
    if standing:
        data = data[data[:, 0] >= dm.experiment_start(data, tables, t_engaged, settle_s) - 1e-9]
    elif t_engaged is not None:
        data = data[data[:, 0] >= t_engaged + settle_s - 1e-9]
    t, x, y = data[:, 0], data[:, 1], data[:, 2]
    phi0 = math.atan2(y[0], x[0])
    r0_m = math.hypot(x[0], y[0])
    heading = (data[0, 4] - phi0 + math.pi) % (2 * math.pi) - math.pi
    heading_deg = math.degrees(heading)
    # the same function and settings for both: the sim ground truth is noise-free, so no
    # smoothing (which would also hide a periapsis near either end of the window)
    measured = analyze_orbit(t - t[0], x, y, smooth=False)
    pred = predict_orbit(tables, r0_m, heading_rad=heading, t_end_s=float(t[-1]),
                         n_samples=max(2000, len(t)))
    predicted = analyze_orbit(pred.t, pred.x_m, pred.y_m, smooth=False)
    summary = {'spacetime': tables.name,
               'initial': {'r0_m': float(r0_m), 'heading_deg': float(heading_deg)},
               'measured': figures(measured), 'predicted': figures(predicted)}
    summary['membrane'] = Path(membrane).stem if on_membrane else membrane
    summary['state_source'] = state_source
    summary['truth'] = world.as_dict()          # nominal values for the perfect twin
    summary['truth_file'] = world.source or None
    for key, st in (('measured', measured), ('predicted', predicted)):
        summary[key]['periapsis_m'] = float(st.r_min_m)
        summary[key]['apoapsis_m'] = float(st.r_max_m)
    if tilt:
        summary['tilt_error'] = dm.tilt_error(tilt_rows, truth, float(t[0]))
        summary['tilt_conditioning'] = dm.tilt_conditioning(
            load_membrane(resolve_config('membranes', membrane)), summary, imu_rate_hz)
        dm.write_tilt_csv(out / 'tilt.csv', tilt_rows)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    run = {'wall_time_s': wall, 'sim_time_s': float(t[-1]), 'real_time_factor': t[-1] / wall,
           'requested_real_time_factor': real_time_factor, 'orbits': measured.n_orbits,
           'mocap_rate_hz': mocap_rate_hz, 'control_rate_hz': control_rate_hz,
           'controller_mode_at_end': ctrl_mode, 'spacetime_file': str(path),
           'content_hash': tables.content_hash(), 'samples': len(rows),
           'membrane_file': str(membrane), 'standing_start': standing,
           'truth_file': world.source or None,
           'believed_robot_file': believed_robot or None,
           'believed_membrane_file': believed_membrane or None}
    run['controller_engaged_at_s'] = t_engaged
    run['learn_s'] = float(learn_s)
    run['realization'] = learnt if learnt is not None else 'off'
    if bag_dir is not None:
        # the recorded run, analysed from the bag alone as a lab run would be (gr-analyze)
        from gr_recording.core.analysis import analyze_bags
        report = analyze_bags([bag_dir], out / 'analysis')
        run['bag'] = str(bag_dir)
        run['analysis'] = {'report': str(out / 'analysis' / 'report.json'),
                           'html': report.get('html'),
                           'comparison': report.get('comparison')}
    (out / 'run.json').write_text(json.dumps(run, indent=2) + '\n')
    c, s = math.cos(phi0), math.sin(phi0)     # the prediction back into the membrane frame
    plot_orbit(out / 'orbit.png', x, y, c * pred.x_m - s * pred.y_m, s * pred.x_m + c * pred.y_m,
               tables.name, summary)
    if not quiet:
        print_summary(summary, run)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='gr-demo', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=Path('runs/demo'))
    ap.add_argument('--spacetime', default='schwarzschild_isotropic')
    ap.add_argument('--r0', type=float, default=0.3, help='orbit through this radius [m]')
    ap.add_argument('--heading-deg', type=float, default=90.0,
                    help='... with this θ: angle from the outward radial direction [deg]')
    ap.add_argument('--start-before-periapsis', type=float, default=0.2, metavar='FRACTION',
                    help='start that orbit this fraction of a radial period before a periapsis '
                         '(0: start at --r0, --heading-deg)')
    ap.add_argument('--orbits', type=int, default=5)
    ap.add_argument('--real-time-factor', type=float, default=8.0,
                    help='requested sim speed-up (the machine may deliver less)')
    ap.add_argument('--lead-s', type=float, default=None,
                    help='controller latency compensation [s] (motor lag + half a control '
                         'period; 0 = none; default 0.04, with --vehicle-link the measured '
                         "delay of the vehicle's speed loop)")
    ap.add_argument('--record', action=argparse.BooleanOptionalAction, default=True,
                    help='also record an MCAP bag of every topic (gr_recording recorder)')
    ap.add_argument('--membrane', default='flat_floor',
                    help='membrane file (bare name in config/membranes/ or a path) the robot '
                         'drives on (× --truth) and, unless --believed-membrane, the one the '
                         'controller and the tilt filter read; with --design the designed one')
    ap.add_argument('--truth', default=None, metavar='FILE',
                    help='truth file (path, or bare name in config/truth/, e.g. '
                         'lab_tolerances; docs/truth.md): the simulated robot (lab_vehicle) and '
                         '--membrane differ from their files by it (wheel radii and track, C, '
                         'depth, IMU mount, unmodelled mocap latency, motor lag); default: none, '
                         'the perfect twin')
    ap.add_argument('--believed-robot', '--robot', dest='believed_robot', default='',
                    metavar='FILE',
                    help='robot file the controller and the motor driver (vehicle_link and '
                         "firmware, the plant's cmd_vel conversion) read, e.g. gr-calibrate "
                         'wheels output; the simulated robot stays lab_vehicle (× --truth)')
    ap.add_argument('--believed-membrane', default='', metavar='FILE',
                    help='membrane file the controller and the tilt filter read, e.g. '
                         'gr-calibrate membrane output; the robot still drives on --membrane '
                         '(× --truth)')
    ap.add_argument('--state-source', choices=('mocap', 'tilt'), default='mocap',
                    help='controller state: mocap, or the tilt estimate alone (the IMU runs, '
                         'the filter starts from the known start and gates the controller)')
    ap.add_argument('--design', action='store_true',
                    help='first design a membrane whose own turning is the spacetime k(r) '
                         '(E(r), written into --out) and drive on it')
    ap.add_argument('--standing-start', action=argparse.BooleanOptionalAction, default=None,
                    help='start from rest (default: on a membrane) instead of released moving')
    ap.add_argument('--imu-rate-hz', type=float, default=50.0,
                    help='with --state-source tilt: IMU rate (the plant ticks at it) [Hz]')
    ap.add_argument('--realization', choices=('auto', 'off'), default='auto',
                    help="the controller's closed-loop realization of the law: auto = it "
                         'learns online how the robot realizes its commands (speed and yaw '
                         "scale, curvature, the membrane's turning, delay) and corrects them; "
                         'off = the feed-forward law alone')
    ap.add_argument('--tilt', nargs='*', metavar='NAME=VALUE',
                    help='extra tilt filter parameters, e.g. the calibrated mount: '
                         'mount_rpy_rad=[R,P,Y] (gr-demo --calibrate: calibrated/tilt_mount.yaml)')
    ap.add_argument('--learn-s', type=float, default=None, metavar='S',
                    help='sim seconds driven before the analysed window, for the realization '
                         'to learn the robot (default: one radial period with --truth, 0 '
                         'without one or with --realization off)')
    ap.add_argument('--vehicle-link', choices=('udp', 'serial'), default=None,
                    help='rehearse the hardware graph against the emulated vehicle over the '
                         'vehicle link (gr_bringup.cli.vehicle_rehearsal; --vehicle-clock)')
    ap.add_argument('--vehicle-clock', choices=('lockstep', 'wall'), default='lockstep',
                    help='with --vehicle-link: lockstep (the emulated vehicle virtual clock '
                         'paces the loop, at most --real-time-factor; stalls cannot change the '
                         'orbit) or wall (wall time, as a real vehicle)')
    ap.add_argument('--calibrate', action='store_true',
                    help='the calibration run instead of the orbit: the routine player drives '
                         'lab_vehicle × --truth on --membrane from rest at the centre, the run is '
                         'recorded and fitted: --out/calibrated/robot.yaml (radii, track, 1σ), '
                         'membrane.yaml (depth scale, C, 1σ; not on a flat floor), '
                         'tilt_mount.yaml, calibration.json (values, 1σ, truth, pulls)')
    ap.add_argument('--calibration-repeats', type=int, default=1, metavar='N',
                    help='with --calibrate: repeats of the routine (150 s each; precision '
                         '∝ 1/√N)')
    ap.add_argument('--fit-bag', type=Path, default=None, metavar='BAG',
                    help='with --calibrate: fit this recorded calibration run (e.g. of '
                         '`gr-bringup hardware --calibration-run --record`) instead of running '
                         'one; --believed-robot / --membrane are the files it drove with')
    ap.add_argument('--calibration', nargs='*', metavar='NAME=VALUE',
                    help='with --calibrate: extra calibration_run parameters (speeds_mps=[0.15], '
                         'straight_m=0.3, spin_turns=1, circle_turns=0.5, ...)')
    from gr_live_view.core.live_view import add_foxglove_arguments
    add_foxglove_arguments(ap, 'the demo run')
    a = ap.parse_args(argv)
    from gr_bringup.cli.bringup import _kv
    fox = ({'host': a.foxglove_host, 'port': a.foxglove_port,
            'client_publish': a.foxglove_client_publish,
            'max_rate_hz': a.foxglove_max_rate_hz} if a.foxglove else None)
    from gr_common.ros.shutdown import exit_now, StopSignals
    stop = StopSignals().install()   # while starting: KeyboardInterrupt; once running: a stop
    if a.calibrate:
        from gr_bringup.cli.demo_calibrate import run_calibration

        def run():
            if a.fit_bag is not None:
                from gr_bringup.cli.demo_calibrate import fit_recorded
                fit_recorded(a.fit_bag, a.out, a.believed_robot, a.membrane)
                return
            run_calibration(a.out, a.truth, a.membrane, a.calibration_repeats,
                            _kv(a.calibration), believed_robot=a.believed_robot,
                            real_time_factor=a.real_time_factor if a.real_time_factor != 8.0
                            else 20.0, handle_signals=True)
    elif a.vehicle_link:
        from gr_bringup.cli.vehicle_rehearsal import run_rehearsal

        def run():
            run_rehearsal(a.out, a.vehicle_link, a.spacetime, a.r0, a.heading_deg, a.orbits,
                          start_before_periapsis=a.start_before_periapsis, lead_s=a.lead_s,
                          record=a.record, handle_signals=True, clock=a.vehicle_clock,
                          real_time_factor=a.real_time_factor, membrane=a.membrane,
                          design=a.design, truth=a.truth, believed_robot=a.believed_robot,
                          believed_membrane=a.believed_membrane)
    else:
        def run():
            run_demo(a.out, a.spacetime, a.r0, a.heading_deg, a.orbits, a.real_time_factor,
                     start_before_periapsis=a.start_before_periapsis, record=a.record,
                     lead_s=0.04 if a.lead_s is None else a.lead_s,
                     handle_signals=True, membrane=a.membrane, state_source=a.state_source,
                     design=a.design, standing_start=a.standing_start,
                     imu_rate_hz=a.imu_rate_hz, foxglove=fox, truth=a.truth,
                     believed_robot=a.believed_robot, believed_membrane=a.believed_membrane,
                     realization=a.realization, learn_s=a.learn_s,
                     tilt_params=_kv(a.tilt))
    try:
        run()
    except (ValueError, OSError, RuntimeError) as exc:
        print(f'gr-demo: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # a stop signal is a clean end: the graph was shut down, the bag (if any) finished
        print(f'gr-demo: stopped by {stop.name or "SIGINT"}', flush=True)
        exit_now(0)   # cleanup complete (graph down, bag closed): end now
        return 0
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
