"""gr-vehicle-emulator: the vehicle's firmware on the plant's physics, speaking the real protocol.

    gr-vehicle-emulator [--transport udp|serial] [--port 8870] [--host 127.0.0.1:8871]
        [--natnet-port 1510] [--membrane flat_floor] [--x 0.3 --y 0 --yaw 1.5708]
        [--battery-v 4.0] [--drift-ppm 30] [--jitter-ms 0] [--truth-csv FILE]
        [--lockstep-rate-hz 50 --lockstep-clock 127.0.0.1:PORT [--real-time-factor 8]]
        [--truth lab_tolerances] [--firmware-robot FILE]

udp: listens on 127.0.0.1:--port and sends to --host (the vehicle_link node's local_port).
serial: opens a pty pair and prints the device path for vehicle_link's serial_port.
--natnet-port also serves the emulated vehicle's pose as NatNet 4.1 (a fake Motive on
127.0.0.1), so the hardware graph runs with no plant node. One JSON line on stdout says where
everything listens; Ctrl-C stops (and writes --truth-csv: t_s, x_m, y_m, z_m, yaw_rad,
v_mps, then the firmware's wheel setpoints sp_left_radps, sp_right_radps and the realised
omega_radps).
--truth makes the emulated vehicle differ from --robot and --membrane (docs/truth.md: true wheel
radii and track under the firmware's setpoints and encoders, C and depth, the IMU mount, the
motor lag, and NatNet poses that show the vehicle mocap_latency_s before their stamps).
--lockstep-rate-hz runs the vehicle on a virtual clock instead of wall time: each step sends
the host's clock to --lockstep-clock (core/vehicle_lockstep.py), the pose as one NatNet frame,
waits for the SETPOINT commanded at that instant (over the real link), then runs the firmware
and physics to the next step. --stats-json writes the lockstep counters at exit.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import sys
import time


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-vehicle-emulator', description=__doc__.splitlines()[0])
    ap.add_argument('--transport', choices=('udp', 'serial'), default='udp')
    ap.add_argument('--bind', default='127.0.0.1', help='local address (loopback)')
    ap.add_argument('--port', type=int, default=8870, help='vehicle UDP port (0 = any)')
    ap.add_argument('--host', default='127.0.0.1:8871', help='host ADDRESS:PORT (udp)')
    ap.add_argument('--natnet-port', type=int, default=None,
                    help='also serve NatNet on this command port (0 = any)')
    ap.add_argument('--natnet-rate-hz', type=float, default=120.0)
    ap.add_argument('--robot', default='lab_vehicle',
                    help='robot file of the emulated vehicle (× --truth)')
    ap.add_argument('--membrane', default='flat_floor',
                    help='membrane file it drives on (× --truth)')
    ap.add_argument('--truth', default='', metavar='FILE',
                    help='truth file (path, or bare name in config/truth/): how the emulated '
                         "vehicle and membrane differ from their files; default '' = none")
    ap.add_argument('--firmware-robot', default='', metavar='FILE',
                    help="robot file whose geometry the firmware's config.json holds (what "
                         "the host's robot file should match); default --robot")
    ap.add_argument('--x', type=float, default=0.3, help='start x [m]')
    ap.add_argument('--y', type=float, default=0.0, help='start y [m]')
    ap.add_argument('--yaw', type=float, default=math.pi / 2, help='start heading [rad]')
    ap.add_argument('--battery-v', type=float, default=4.0)
    ap.add_argument('--drift-ppm', type=float, default=30.0, help='vehicle crystal error')
    ap.add_argument('--jitter-ms', type=float, default=0.0, help='one-way link jitter U(0, J)')
    ap.add_argument('--imu-noise', action='store_true', help='MEMS noise and bias (imu_model)')
    ap.add_argument('--truth-csv', default=None, help='write the ground truth here at exit')
    ap.add_argument('--capture-log', default=None,
                    help='write (vehicle t_us, host ns of the IMU read) CSV here at exit')
    ap.add_argument('--setpoint-log', default=None,
                    help='write (seq, cmd_stamp_ns, host ns at the vehicle socket) CSV at exit')
    ap.add_argument('--lockstep-rate-hz', type=float, default=0.0,
                    help='virtual-clock steps per second (the controller rate; 0 = wall time)')
    ap.add_argument('--lockstep-clock', default=None, metavar='ADDRESS:PORT',
                    help='lockstep: the clock follower of the host (gr-demo --vehicle-link)')
    ap.add_argument('--real-time-factor', type=float, default=0.0,
                    help='lockstep: at most this × wall speed (0 = as fast as the host)')
    ap.add_argument('--stats-json', default=None, help='write the lockstep counters at exit')
    ap.add_argument('--duration-s', type=float, default=None)
    ap.add_argument('--verbose', action='store_true', help='print the firmware log')
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    from gr_robot_control.core.vehicle_emulator import EmulatedVehicle
    host, _, port = a.host.rpartition(':')
    clock = None
    if a.lockstep_clock:
        c_host, _, c_port = a.lockstep_clock.rpartition(':')
        clock = (c_host or '127.0.0.1', int(c_port))
    try:
        from gr_membrane_model.core.truth import load_truth_named
        truth = load_truth_named(a.truth)
        emu = EmulatedVehicle(
            a.transport, a.bind, a.port, host or '127.0.0.1', int(port), robot=a.robot,
            membrane=a.membrane, initial_x_m=a.x, initial_y_m=a.y, initial_yaw_rad=a.yaw,
            battery_v=a.battery_v, drift_ppm=a.drift_ppm, natnet_port=a.natnet_port,
            natnet_rate_hz=a.natnet_rate_hz,
            imu_noise=None if a.imu_noise else {}, verbose=a.verbose,
            lockstep_rate_hz=a.lockstep_rate_hz, lockstep_clock=clock,
            real_time_factor=a.real_time_factor, truth=truth,
            firmware_robot=a.firmware_robot)
    except (ValueError, OSError) as exc:
        print(f'gr-vehicle-emulator: {exc}', file=sys.stderr)
        return 1
    emu.inbound.jitter_s = emu.outbound.jitter_s = a.jitter_ms * 1e-3
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    emu.start()
    where = {'transport': a.transport, 'boot_id': f'{emu.vehicle.boot_id:08x}',
             # the vehicle clock's truth: host_ns(t_us) = boot_mono_ns + wall_minus_mono_ns
             #   + (t_us + boot_ticks_us) · 1000 / (1 + drift)
             'clock': {'boot_mono_ns': emu.boot_mono_ns, 'boot_ticks_us': emu.vehicle.boot_ticks,
                       'drift': emu.drift, 'wall_minus_mono_ns': emu._wall_minus_mono}}
    if emu.address:
        where['udp'] = list(emu.address)
    if emu.pty_path:
        where['serial_port'] = emu.pty_path
    if emu.natnet_port:
        where['natnet_command_port'] = emu.natnet_port
    where['truth_file'] = truth.source or None
    where['plant_t0_wall_ns'] = int(emu.t0_mono * 1e9) + emu._wall_minus_mono   # truth t = 0
    if emu.lockstep:      # the truth's t = 0 on the host's (sim) clock
        where['lockstep_rate_hz'] = emu.lockstep_rate_hz
        where['plant_t0_clock_ns'] = int(round(emu.t0_mono * 1e9))
    print(json.dumps(where), flush=True)
    t_end = None if a.duration_s is None else time.monotonic() + a.duration_s
    try:
        while not stop and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.05)
    finally:
        emu.stop()
        if a.truth_csv:
            with open(a.truth_csv, 'w', newline='') as f:
                w = csv.writer(f)
                w.writerow(['t_s', 'x_m', 'y_m', 'z_m', 'yaw_rad', 'v_mps', 'sp_left_radps',
                            'sp_right_radps', 'omega_radps'])
                w.writerows(emu.truth_rows)
        if a.setpoint_log:
            with open(a.setpoint_log, 'w', newline='') as f:
                w = csv.writer(f)
                w.writerow(['seq', 'cmd_stamp_ns', 'rx_ns'])
                w.writerows(emu.setpoint_log)
        if a.stats_json:
            with open(a.stats_json, 'w') as f:
                json.dump({'lockstep': emu.lockstep_stats, 'log_tail': emu.log[-20:],
                           'natnet_frames_sent': emu.natnet.frames_sent if emu.natnet else 0},
                          f, indent=2)
        if a.capture_log:
            with open(a.capture_log, 'w', newline='') as f:
                w = csv.writer(f)
                w.writerow(['t_us', 'host_ns'])
                w.writerows(emu.capture_log)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
