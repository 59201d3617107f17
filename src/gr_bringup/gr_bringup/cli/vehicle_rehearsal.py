"""gr-demo --vehicle-link udp|serial: the hardware graph rehearsed against the emulated vehicle.

No plant node: gr-vehicle-emulator (its own process, as the vehicle is its own computer) runs
the firmware modules on the plant's physics and serves the vehicle's pose as NatNet; this
process runs the hardware graph with vehicle_link:

    NatNet emulator → natnet_bridge → state → controller → vehicle_link → UDP | pty → vehicle

in wall time, from a standing start, imu/data coming over the link. The orbit is compared with
the offline prediction exactly as gr-demo does (same summary.json; run.json adds the link's
figures), starting settle_s after the controller's first command, when the vehicle has reached
its programmed speed.

Truth and belief (docs/truth.md): the emulated vehicle is `robot` on `membrane` as `truth`
makes them differ; the graph (controller, vehicle_link's wheel conversion, the firmware's
config.json geometry) reads `believed_robot` / `believed_membrane` where given.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
import subprocess
import sys
import time

from gr_bringup.cli.demo_report import figures, plot_orbit, pre_periapsis_start, print_summary


def _start_emulator(out: Path, transport: str, r0_m: float, yaw_rad: float, membrane: str,
                    robot: str, mocap_rate_hz: float,
                    extra: list[str] = ()) -> tuple[subprocess.Popen, dict]:
    cmd = [sys.executable, '-m', 'gr_robot_control.cli.vehicle_emulator',
           '--transport', transport, '--port', '0', '--natnet-port', '0',
           '--x', repr(r0_m), '--y', '0.0', '--yaw', repr(yaw_rad), '--membrane', membrane,
           '--robot', robot, '--truth-csv', str(out / 'vehicle_truth.csv'),
           '--natnet-rate-hz', repr(mocap_rate_hz), *extra]
    log = open(out / 'vehicle_emulator.log', 'w')
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True)
    line = proc.stdout.readline()
    if not line:
        proc.wait(5.0)
        raise RuntimeError(f'gr-vehicle-emulator did not start (see {out}/vehicle_emulator.log)')
    return proc, json.loads(line)


class LockstepClocks:
    """The host graph on the emulated vehicle's virtual clock: every node's clock is set
    directly (its /clock subscription dropped, as the in-process sim does) when the emulator's
    CLOCK arrives, before the ACK lets the emulator send that instant's pose; /clock is also
    published (Foxglove, rqt, `ros2 topic echo` with use_sim_time)."""

    def __init__(self):
        import threading

        from gr_robot_control.core.vehicle_lockstep import ClockFollower
        self.lock = threading.Lock()
        self.clocks: list = []
        self.pub = None
        self.follower = ClockFollower(self._on_clock).start()

    def attach(self, nodes, clock_node) -> None:
        from rosgraph_msgs.msg import Clock as ClockMsg
        with self.lock:
            for node in nodes:
                clock = node.get_clock()
                if clock in self.clocks or not clock.ros_time_is_active:
                    continue
                node._time_source.detach_node()
                self.clocks.append(clock)
            self.pub = clock_node.create_publisher(ClockMsg, '/clock', 10)
            if self.follower.t_ns is not None:
                self._set(self.follower.t_ns)

    def _on_clock(self, t_ns: int) -> None:
        with self.lock:
            self._set(t_ns)

    def _set(self, t_ns: int) -> None:
        from rclpy.time import Time
        for clock in self.clocks:
            clock.set_ros_time_override(Time(nanoseconds=t_ns, clock_type=clock.clock_type))
        if self.pub is not None and self.pub.get_subscription_count() > 0:
            from rosgraph_msgs.msg import Clock as ClockMsg
            msg = ClockMsg()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            self.pub.publish(msg)

    def stop(self) -> None:
        self.follower.stop()


def tables_radial_period_s(tables, r0_m: float, heading_rad: float) -> float:
    from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
    probe = predict_orbit(tables, r0_m, heading_rad=heading_rad, t_end_s=400.0, n_samples=8000)
    return analyze_orbit(probe.t, probe.x_m, probe.y_m, smooth=False).radial_period_s


def command_tracking(data, tables, robot: str) -> dict:
    """Commanded vs realised vs the law, over the analysed window of the truth log (rows t, x,
    y, z, yaw, v, setpoint left, right [rad/s], realised ω): v and ω of the firmware's wheel
    setpoints against the law at the true state (v(r), κ = k sin θ / v(r)²), and the realised
    v, ω against the setpoints; ratios of sums (time-weighted means), and the gaps of the
    emulator's own log (its process stalled; the wheels kept their duty)."""
    import numpy as np

    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.plant import read_wheel_geometry
    wheels = read_wheel_geometry(resolve_config('robots', robot))
    rw, b = wheels.wheel_radius_m, wheels.wheel_separation_m
    t, x, y, yaw, v = data[:, 0], data[:, 1], data[:, 2], data[:, 4], data[:, 5]
    sp_l, sp_r, w = data[:, 6], data[:, 7], data[:, 8]
    r = np.hypot(x, y)
    th = np.angle(np.exp(1j * (yaw - np.arctan2(y, x))))
    v_law = np.asarray(tables.v_mps(r), dtype=float)
    w_law = np.asarray(tables.k_mps2(r), dtype=float) * np.sin(th) / v_law
    v_cmd = 0.5 * rw * (sp_l + sp_r)
    w_cmd = rw * (sp_r - sp_l) / b
    dt = np.diff(t)
    ok = dt < 0.1
    h = np.where(ok, dt, 0.0)

    # heading error against the law's path curvature at the true state, ∫ (ω − κ_law v) dt,
    # split by what the loop was doing: the emulator's own stalls (log gaps), host stalls (the
    # firmware's setpoint unchanged for > 0.1 s) and the rest
    kappa = np.asarray(tables.k_mps2(r), dtype=float) * np.sin(th) / v_law ** 2
    err = (w - kappa * v)[:-1] * dt
    same = (np.diff(sp_l) == 0) & (np.diff(sp_r) == 0)
    hold = np.zeros(len(dt), bool)
    start = None
    for i in range(len(dt) + 1):
        if i < len(dt) and same[i]:
            start = i if start is None else start
        elif start is not None:
            if t[i] - t[start] > 0.1:
                hold[start:i] = True
            start = None
    hold &= ok
    # below the stall classes: the emulator's micro-stalls (log gaps of 30-100 ms, the wheels
    # on their held duty) and the 0.25 s after a stall (the estimate and the PI recovering);
    # in the wall-time runs these held most of what was left "running" (docs/vehicle_link.md)
    micro = ok & ~hold & (dt >= 0.03)
    stall_end = np.where(~ok | hold, t[1:], -np.inf)
    since = t[:-1] - np.maximum.accumulate(stall_end)
    recovery = ok & ~hold & ~micro & (since < 0.25)
    periods = (t[-1] - t[0]) / tables_radial_period_s(tables, float(r[0]), float(th[0]))
    split = {}
    for name, m in (('emulator_stalls', ~ok), ('host_stalls', hold),
                    ('emulator_micro_stalls', micro), ('after_stalls', recovery),
                    ('running', ok & ~hold & ~micro & ~recovery)):
        split[name] = {'time_s': float(np.sum(dt[m])),
                       'heading_error_mrad_per_orbit': float(1e3 * np.sum(err[m]) / periods)}

    def ratio(a, ref):
        return float(np.sum(a[:-1] * h) / np.sum(ref[:-1] * h))
    return {'heading_error_vs_law': split,
            'v_cmd_over_law': ratio(v_cmd, v_law), 'omega_cmd_over_law': ratio(w_cmd, w_law),
            'v_real_over_cmd': ratio(v, v_cmd), 'omega_real_over_cmd': ratio(w, w_cmd),
            'v_real_over_law': ratio(v, v_law), 'omega_real_over_law': ratio(w, w_law),
            'omega_real_minus_law_radps': float(np.sum((w - w_law)[:-1] * h) / np.sum(h)),
            'emulator_log_gaps_over_0p1_s': int(np.sum(~ok)),
            'emulator_log_gap_time_s': float(np.sum(dt[~ok]))}


def run_rehearsal(out: Path, transport: str = 'udp', spacetime: str = 'schwarzschild_isotropic',
                  r0_m: float = 0.3, heading_deg: float = 90.0, orbits: int = 5,
                  start_before_periapsis: float = 0.2, settle_s: float = 1.5,
                  control_rate_hz: float = 50.0, lead_s: float | None = None,
                  membrane: str = 'flat_floor', robot: str = 'lab_vehicle',
                  record: bool = False, namespace: str = 'gr', domain_id: int | None = None,
                  quiet: bool = False, timeout_s: float | None = None,
                  handle_signals: bool = False, stale_s: float | None = None,
                  mocap_rate_hz: float = 50.0, clock: str = 'lockstep',
                  real_time_factor: float = 0.0, design: bool = False,
                  truth: str | None = None, believed_robot: str = '',
                  believed_membrane: str = '') -> dict:
    """Run the rehearsal; writes summary.json (as gr-demo), run.json, ground_truth.csv.

    clock 'lockstep': the emulated vehicle's virtual clock paces the whole loop
    (core/vehicle_lockstep.py), at most real_time_factor × wall speed (0: as fast as the
    machine goes), with the lab's stale timeouts; 'wall': wall time, as a real vehicle runs,
    with the stale timeouts widened to stale_s (default 1.5 s) for a shared machine.
    membrane: the membrane the emulated vehicle drives on (design: first design one whose own
    turning is the spacetime's k(r), as gr-demo --design). Always a standing start.
    lead_s None: the delay of this vehicle's speed loop (`speed_loop_delay_s`: the firmware's
    wheel PI on the motor model, at the control rate), never below 0: not the plant node's
    motor lag + half a period (0.04 s), which the firmware's PI does not have.
    truth: a truth file for the emulated vehicle (None: the perfect twin); believed_robot /
    believed_membrane: the files the graph reads instead of robot / membrane ('' = those)."""
    import numpy as np

    from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.spacetime_file import load_spacetime
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions

    if transport not in ('udp', 'serial'):
        raise ValueError(f'--vehicle-link must be udp or serial, got {transport!r}')
    if clock not in ('lockstep', 'wall'):
        raise ValueError(f'--vehicle-clock must be lockstep or wall, got {clock!r}')
    lockstep = clock == 'lockstep'
    if lockstep and abs(mocap_rate_hz - control_rate_hz) > 1e-9:
        raise ValueError(f'lockstep steps at the control rate: mocap_rate_hz must equal '
                         f'control_rate_hz {control_rate_hz:g}, got {mocap_rate_hz!r}')
    from gr_membrane_model.core.truth import load_truth_named
    world = load_truth_named(truth)     # before anything runs: a bad file names key and value
    if believed_robot:
        believed_robot = str(resolve_config('robots', believed_robot))
    if believed_membrane:
        believed_membrane = str(resolve_config('membranes', believed_membrane))
    graph_robot = believed_robot or robot
    out.mkdir(parents=True, exist_ok=True)
    from gr_bringup.cli import demo_membrane as dm
    path = resolve_config('spacetimes', spacetime)
    tables = load_spacetime(path)
    if design:
        membrane = str(dm.design_membrane(tables, out))
    on_membrane = membrane not in ('', 'flat', 'flat_floor')
    if on_membrane:
        membrane = str(resolve_config('membranes', membrane))
    if start_before_periapsis:
        r0_m, heading_deg = pre_periapsis_start(tables, r0_m, heading_deg, start_before_periapsis)
    heading = math.radians(heading_deg)
    probe = predict_orbit(tables, r0_m, heading_rad=heading, t_end_s=400.0, n_samples=8000)
    t_radial = analyze_orbit(probe.t, probe.x_m, probe.y_m, smooth=False).radial_period_s
    if timeout_s is None:
        # lockstep: however slow the loaded machine makes the loop, within 4× real time
        timeout_s = (60.0 + settle_s + (orbits + 2.5) * t_radial) * (4.0 if lockstep else 1.0)
    speed_loop_delay = None
    if lead_s is None:
        from gr_robot_control.core.vehicle_emulator import speed_loop_delay_s
        v_r = np.asarray(tables.v_mps(np.hypot(probe.x_m, probe.y_m)), dtype=float)
        speed_loop_delay = speed_loop_delay_s(     # the lab's estimate: from its own file
            graph_robot, command_rate_hz=control_rate_hz, v_mean_mps=float(np.mean(v_r)),
            # (a lag's delay does not depend on how slow the variation is: ≤ 10 s suffices)
            v_amplitude_mps=max(1e-3, float(np.ptp(v_r)) / 2),
            period_s=min(t_radial, 10.0), duration_s=20.0)
        lead_s = round(max(0.0, speed_loop_delay), 4)
    clocks = LockstepClocks() if lockstep else None
    extra = []
    if lockstep:
        extra = ['--lockstep-rate-hz', repr(control_rate_hz), '--lockstep-clock',
                 '%s:%d' % clocks.follower.address, '--real-time-factor',
                 repr(real_time_factor), '--stats-json', str(out / 'vehicle_lockstep.json')]
    if world.source:
        extra += ['--truth', world.source]
    if believed_robot:
        extra += ['--firmware-robot', believed_robot]
    try:
        proc, where = _start_emulator(out, transport, r0_m, heading, membrane, robot,
                                      mocap_rate_hz, extra)
    except BaseException:
        if clocks is not None:
            clocks.stop()
        raise
    if stale_s is None and not lockstep:
        stale_s = 1.5
    # Timeouts widened for a rehearsal on a shared, overloaded machine (seen: load 10 on 2
    # cores, processes stalled for 0.5 s): a stale stop restarts the orbit from rest, where the
    # law turns hard (ω = a_n / v_min), which ends the experiment; holding the last command
    # through a stall costs far less. The lab keeps the defaults (0.2 s, 200 ms, 0.5 s).
    # Lockstep: a stall stops the virtual clock, so the lab's timeouts apply unchanged.
    vehicle = {'transport': transport, 'vehicle_address': '127.0.0.1', 'local_address':
               '127.0.0.1', 'local_port': 0}
    if stale_s is not None:
        vehicle.update({'link_timeout_s': 3.0, 'watchdog_ms': 2000, 'cmd_timeout_s': stale_s})
    else:
        # ... except one: the virtual clock also ages while only vehicle_link's receive thread
        # is starved (seen at load 5-10: imu/data 0.24-0.54 s late while the executor kept
        # commanding), and a link lost there stops the setpoints until the lockstep timeout
        vehicle['link_timeout_s'] = 3.0
    if transport == 'udp':
        vehicle['vehicle_port'] = where['udp'][1]
    else:
        vehicle['serial_port'] = where['serial_port']
    controller = {'control_rate_hz': control_rate_hz, 'lead_s': lead_s,
                  'use_qos_deadline': False}
    if stale_s is not None:
        controller['state_timeout_s'] = stale_s
    if lockstep:
        # the lockstep sim's trigger: one command per control instant the pose stamps reach
        # (trigger event's timer fallback would fire at the same instants, before the pose)
        controller['trigger'] = 'state'
    opts = GraphOptions(
        mode='hardware', spacetime=str(path), robot=robot, membrane=membrane,
        believed_robot=believed_robot, believed_membrane=believed_membrane,
        namespace=namespace, record=record, record_dir=str(out), use_sim_time=lockstep,
        natnet={'server_address': '127.0.0.1', 'local_interface': '127.0.0.1',
                'transport': 'unicast', 'command_port': where['natnet_command_port'],
                'up_axis': 'z', 'vehicle_body': 'gr_robot', 'keepalive_s': 0.2,
                **({'server_timeout_s': 10.0} if lockstep else {})},
        controller=controller, vehicle_link=True, vehicle=vehicle)
    wall0 = time.monotonic()
    finished = False
    bringup = Bringup(opts, domain_id=domain_id, parameter_services=False)
    if handle_signals:
        bringup.handle_signals()
    try:
        nodes = bringup.start()
        ctrl, link = nodes['controller'], nodes['vehicle_link']
        if clocks is not None:
            from rclpy.node import Node
            clock_node = Node('vehicle_clock', context=bringup.context, namespace=namespace,
                              start_parameter_services=False)
            bringup.add_node(clock_node)
            clocks.attach(list(nodes.values()), clock_node)
        track = {'r': [], 'minima': [], 'last_print': time.monotonic()}

        def done() -> bool:
            engaged = ctrl.first_command_s
            now = ctrl.get_clock().now().nanoseconds * 1e-9    # wall, or the virtual clock
            if not quiet and time.monotonic() - track['last_print'] > 10.0:
                track['last_print'] = time.monotonic()
                print(f'  {time.monotonic() - wall0:6.1f} s wall, '
                      + (f'{now - 1.0:6.1f} s virtual, ' if lockstep else '') + 'periapses '
                      f'{len(track["minima"])} of {orbits + 1}', flush=True)
            if engaged is None or ctrl.core.r_m is None:
                return False
            # count periapses from the instant the standing start is on its law (the encoder
            # speed within 1 % of v(r), as the analysis's experiment_start) + settle_s
            if track.get('on_law') is None:
                v_law = float(tables.v_mps(min(max(ctrl.core.r_m, tables.r_min_m),
                                               tables.r_max_m)))
                if abs(link.odom.v_mps - v_law) <= 0.01 * v_law or now > engaged + 10.0:
                    track['on_law'] = now
                return False
            if now < track['on_law'] + settle_s:
                return False
            r = track['r']
            if not r or ctrl.core.r_m != r[-1][1]:
                r.append((now, float(ctrl.core.r_m)))
                # a periapsis: the minimum of r over ±5 % of a radial period
                span = 0.05 * t_radial
                while len(r) > 3 and r[0][0] < now - 2 * span:
                    r.pop(0)
                mid = min(r, key=lambda x: x[1])
                if (r[0][0] < mid[0] - span * 0.9 and mid[0] < now - span
                        and (not track['minima'] or mid[0] - track['minima'][-1] > 0.5
                             * t_radial)):
                    track['minima'].append(mid[0])
            m = track['minima']
            return len(m) >= orbits + 1 and now >= m[orbits] + 0.1 * t_radial
        finished = bringup.spin_until(done, timeout_s)
        t_stop = ctrl.get_clock().now().nanoseconds * 1e-9    # the graph stops here
        t_engaged = ctrl.first_command_s
        link_values = link.diagnostics_values()
        ctrl_mode = ctrl.core.safety.mode(ctrl.get_clock().now().nanoseconds * 1e-9,
                                          ctrl.core.r_m)[0].value
        bag_dir = nodes['recorder'].bag_dir if record and 'recorder' in nodes else None
    finally:
        bringup.shutdown()
        proc.send_signal(2)
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
        if clocks is not None:
            clocks.stop()
    wall = time.monotonic() - wall0
    if bringup.stop_requested:
        raise KeyboardInterrupt
    if not finished:
        raise RuntimeError(f'rehearsal did not complete {orbits} orbits within {timeout_s:.0f} s')
    with open(out / 'vehicle_truth.csv') as f:
        rows = [tuple(float(v) for v in r) for r in list(csv.reader(f))[1:]]
    # plant time → host time: the emulator's plant time 0 is at plant_t0_wall_ns (wall), or
    # at plant_t0_clock_ns of the virtual clock (lockstep)
    t0_wall = where.get('plant_t0_clock_ns', where['plant_t0_wall_ns']) * 1e-9
    data = np.asarray(rows)
    data[:, 0] += t0_wall
    with open(out / 'ground_truth.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['t_s', 'x_m', 'y_m', 'z_m', 'yaw_rad', 'v_mps'])
        w.writerows(data[:, :6].tolist())
    # the experiment: from the instant the standing start reached v(r) (+ settle_s), as
    # gr-demo's standing start, to the graph's stop (after it the vehicle's watchdog brakes)
    t_start = dm.experiment_start(data, tables, t_engaged, settle_s)
    data = data[(data[:, 0] >= t_start - 1e-9) & (data[:, 0] <= t_stop)]
    # commanded: the setpoints × the geometry they were computed with (the graph's file)
    tracking = command_tracking(data, tables, graph_robot) if data.shape[1] >= 9 else None
    t, x, y = data[:, 0], data[:, 1], data[:, 2]
    phi0 = math.atan2(y[0], x[0])
    r0_m = math.hypot(x[0], y[0])
    heading = (data[0, 4] - phi0 + math.pi) % (2 * math.pi) - math.pi
    measured = analyze_orbit(t - t[0], x, y, smooth=False)
    pred = predict_orbit(tables, r0_m, heading_rad=heading, t_end_s=float(t[-1] - t[0]),
                         n_samples=max(2000, len(t)))
    predicted = analyze_orbit(pred.t, pred.x_m, pred.y_m, smooth=False)
    summary = {'spacetime': tables.name,
               'initial': {'r0_m': float(r0_m), 'heading_deg': math.degrees(heading)},
               'measured': figures(measured), 'predicted': figures(predicted)}
    summary['membrane'] = Path(membrane).stem if on_membrane else membrane
    summary['state_source'] = 'mocap'
    summary['truth'] = world.as_dict()
    summary['truth_file'] = world.source or None
    for key, st in (('measured', measured), ('predicted', predicted)):
        summary[key]['periapsis_m'] = float(st.r_min_m)
        summary[key]['apoapsis_m'] = float(st.r_max_m)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    lockstep_stats = None
    if lockstep and (out / 'vehicle_lockstep.json').is_file():
        lockstep_stats = json.loads((out / 'vehicle_lockstep.json').read_text())['lockstep']
    run = {'wall_time_s': wall, 'sim_time_s': float(t[-1] - t[0]),
           'real_time_factor': float(t[-1] - t[0]) / wall if lockstep else 1.0,
           'vehicle_clock': clock, 'lockstep': lockstep_stats,
           'requested_real_time_factor': real_time_factor if lockstep else 1.0,
           'orbits': measured.n_orbits, 'vehicle_link': transport,
           'speed_at_start_mps': float(data[0, 5]), 'v_programmed_mps': float(tables.v_mps(r0_m)),
           'control_rate_hz': control_rate_hz, 'lead_s': lead_s,
           'speed_loop_delay_s': speed_loop_delay,
           'stale_timeouts_s': stale_s, 'mocap_rate_hz': mocap_rate_hz,
           'controller_mode_at_end': ctrl_mode, 'spacetime_file': str(path),
           'content_hash': tables.content_hash(), 'samples': len(rows),
           'controller_engaged_at_s': t_engaged, 'experiment_start_s': t_start,
           'experiment_stop_s': t_stop, 'tracking': tracking, 'link': link_values,
           'truth_file': world.source or None, 'believed_robot_file': believed_robot or None,
           'believed_membrane_file': believed_membrane or None,
           'emulator': where}
    if bag_dir is not None:
        run['bag'] = str(bag_dir)
    (out / 'run.json').write_text(json.dumps(run, indent=2, default=str) + '\n')
    c, s = math.cos(phi0), math.sin(phi0)
    plot_orbit(out / 'orbit.png', x, y, c * pred.x_m - s * pred.y_m, s * pred.x_m + c * pred.y_m,
               f'{tables.name} (vehicle link: {transport}, {clock})', summary)
    if not quiet:
        if 'analysis' not in run:
            run['analysis'] = {'html': None}
        print_summary(summary, run)
    return summary
