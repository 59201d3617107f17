"""Soak: a long accelerated closed-loop sim with recording (issue 7, "Soak").

    python benchmarks/soak.py [--duration-s 1800] [--quick] [--real-time-factor 8]

Runs the in-process sim graph of `gr-bringup sim --record` (plant → state → controller, plus the
recorder; `gr_bringup.cli.bringup.Bringup` on `core/graph.describe`), the way gr-demo does,
for --duration-s of wall time (--quick: 120 s), and checks three things:

* memory: the process RSS (/proc/self/statm) is sampled every --sample-s wall seconds; after a
  warm-up (a quarter of the run, at least 30 s) both the least-squares slope times the remaining
  span and the endpoint difference (median of the last three samples minus the first three)
  must stay below 10 MB. Everything the soak itself keeps is preallocated before the warm-up
  ends (one window of ground truth in a numpy buffer, the per-window figures are a few floats).
* dropped messages: every Python publisher of the graph's nodes is wrapped to count what it
  publishes in a counting window (from a few seconds after the recorder has subscribed to every
  topic, to the end), with the first and last header stamp it published in that window. After
  the run the bag is read back with the `mcap` reader (independent of the recorder's writer) and
  the messages of each topic whose header stamp lies in [first, last] are counted: they must
  equal the published counts. The recorder's own counters (received = written, dropped = 0,
  write_errors = 0) and the bag's metadata.yaml message count are checked too.
* precession stability: the ground truth (sim/ground_truth) is cut into consecutive windows of
  --window-orbits radial periods; each is analysed with
  `gr_membrane_model.core.orbits.analyze_orbit` (the function gr-demo and gr-analyze use). Every
  window's precession per orbit must lie within 1 % of the median over the windows. The offline
  geodesic prediction (`orbits.predict_orbit`) from the initial state is the baseline. Two more
  figures separate the physics from a drift of the orbit itself: each window against the
  geodesic from that window's own initial state (gr-analyze's 3 % closed-loop tolerance), and
  the eccentricity drift per orbit; each window also counts the plant's lockstep timeouts (a
  controller command later than --lockstep-timeout-s wall: the plant went on without it).

The machine load (os.getloadavg) is sampled too and stored in the result: the soak competes for
the CPU with whatever else runs, which sets the delivered real-time factor (not a pass/fail).
Result: benchmarks/results/soak.json (benchlib). Exit code 0 when every goal is met, else 1.
"""
from __future__ import annotations

import argparse
import glob
import math
import os
from pathlib import Path
import shutil
import statistics
import struct
import sys
import tempfile
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402, I100
import numpy as np  # noqa: E402

MB = 1024.0 * 1024.0
PAGE = os.sysconf('SC_PAGE_SIZE')
# message types whose CDR starts with a builtin_interfaces/Time (header.stamp or Clock.clock)
STAMPED_TYPES = ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/TwistStamped',
                 'nav_msgs/msg/Odometry', 'sensor_msgs/msg/Imu',
                 'diagnostic_msgs/msg/DiagnosticArray', 'rosgraph_msgs/msg/Clock')


def rss_bytes() -> int:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * PAGE


def cdr_stamp_ns(data: bytes) -> int:
    """Header stamp of a CDR message whose first field is a builtin_interfaces/Time."""
    sec, nsec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
    return sec * 1_000_000_000 + nsec


def _stamp_ns(msg) -> int | None:
    st = getattr(getattr(msg, 'header', None), 'stamp', None)
    if st is None:
        st = getattr(msg, 'clock', None)
    return None if st is None else st.sec * 1_000_000_000 + st.nanosec


class PublishCounter:
    """Wraps every Python publisher of some nodes: per topic, messages published while
    `counting`, and the first/last header stamp among them."""

    def __init__(self):
        self.counting = False
        self.count: dict[str, int] = {}
        self.first_ns: dict[str, int] = {}
        self.last_ns: dict[str, int] = {}
        self.unstamped: dict[str, int] = {}
        self.total: dict[str, int] = {}

    def wrap(self, node) -> None:
        for pub in list(node.publishers):
            topic = pub.topic_name
            inner = pub.publish

            def publish(msg, _inner=inner, _topic=topic):
                _inner(msg)
                self.total[_topic] = self.total.get(_topic, 0) + 1
                if not self.counting or isinstance(msg, (bytes, bytearray)):
                    return
                ns = _stamp_ns(msg)
                if ns is None:
                    self.unstamped[_topic] = self.unstamped.get(_topic, 0) + 1
                    return
                self.count[_topic] = self.count.get(_topic, 0) + 1
                self.first_ns.setdefault(_topic, ns)
                self.last_ns[_topic] = ns
            pub.publish = publish


class TruthWindows:
    """sim/ground_truth into consecutive windows of fixed sim length, each analysed at its end;
    one preallocated buffer, so the soak's own memory does not grow."""

    def __init__(self, context, namespace: str, window_s: float, rate_hz: float,
                 t_start_s: float, tables=None, lockstep_count=None):
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        self.node = Node('soak_truth', context=context, namespace=namespace,
                         start_parameter_services=False)
        self.window_s = window_s
        self.tables = tables
        self.lockstep_count = lockstep_count or (lambda: 0)
        self._lockstep_at_open = 0
        self.buf = np.empty((int(window_s * rate_hz * 1.5) + 200, 4))
        self.buf.fill(0.0)                      # touch the pages now, not during the run
        self.n = 0
        self.t_start_s = t_start_s
        self.t_window_s: float | None = None
        self.windows: list[dict] = []
        self.errors: list[str] = []
        self.overflow = 0
        self.last_t = -math.inf
        self.node.create_subscription(Odometry, 'sim/ground_truth', self._on, 1000)

    def _on(self, msg) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if t <= self.last_t or t < self.t_start_s:
            return
        self.last_t = t
        if self.t_window_s is None:
            self.t_window_s = t
            self._lockstep_at_open = self.lockstep_count()
        if t >= self.t_window_s + self.window_s:
            self._close_window()
            self.t_window_s = t
            self._lockstep_at_open = self.lockstep_count()
        if self.n >= self.buf.shape[0]:
            self.overflow += 1
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        self.buf[self.n] = (t, p.x, p.y, yaw)
        self.n += 1

    def _close_window(self) -> None:
        from gr_membrane_model.core.orbits import analyze_orbit
        d = self.buf[:self.n]
        self.n = 0
        try:
            st = analyze_orbit(d[:, 0] - d[0, 0], d[:, 1], d[:, 2], smooth=False)
        except ValueError as exc:
            self.errors.append(f'window at {d[0, 0] if len(d) else float("nan"):.1f} s: {exc}')
            return
        w = {'t0_s': float(d[0, 0]), 't1_s': float(d[-1, 0]),
             'precession_rad_per_orbit': float(st.precession_rad_per_orbit),
             'radial_period_s': float(st.radial_period_s),
             'semi_major_axis_m': float(st.semi_major_axis_m),
             'eccentricity': float(st.eccentricity), 'n_orbits': st.n_orbits,
             'lockstep_timeouts': self.lockstep_count() - self._lockstep_at_open}
        # the window's initial state, for its own geodesic prediction after the run (computing
        # it here would stall the executor long enough to trip the plant's lockstep timeout)
        x0, y0 = float(d[0, 1]), float(d[0, 2])
        w['r0_m'] = math.hypot(x0, y0)
        w['heading_rad'] = (float(d[0, 3]) - math.atan2(y0, x0) + math.pi) % (2 * math.pi) \
            - math.pi
        w['samples'] = len(d)
        self.windows.append(w)

    def predict_windows(self) -> None:
        """Per window: the geodesic from its own initial state (as gr-demo does for a run)."""
        from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
        for w in self.windows:
            try:
                pr = predict_orbit(self.tables, w['r0_m'], heading_rad=w['heading_rad'],
                                   t_end_s=w['t1_s'] - w['t0_s'], n_samples=w['samples'])
                sp = analyze_orbit(pr.t, pr.x_m, pr.y_m, smooth=False)
                w['predicted_precession_rad_per_orbit'] = float(sp.precession_rad_per_orbit)
                w['predicted_eccentricity'] = float(sp.eccentricity)
            except ValueError as exc:
                self.errors.append(f'prediction at {w["t0_s"]:.1f} s: {exc}')


def count_bag(bag_dir: Path, windows: dict[str, tuple[int, int]]) -> dict:
    """Per topic: all messages and those whose header stamp is in the given [first, last]."""
    from mcap.reader import make_reader
    total: dict[str, int] = {}
    in_window: dict[str, int] = {}
    types: dict[str, str] = {}
    for path in sorted(glob.glob(str(bag_dir / '*.mcap'))):
        with open(path, 'rb') as f:
            for schema, channel, message in make_reader(f).iter_messages():
                topic = channel.topic
                total[topic] = total.get(topic, 0) + 1
                types[topic] = schema.name if schema else ''
                w = windows.get(topic)
                if w is not None and schema is not None and schema.name in STAMPED_TYPES:
                    ns = cdr_stamp_ns(message.data)
                    if w[0] <= ns <= w[1]:
                        in_window[topic] = in_window.get(topic, 0) + 1
    return {'total': total, 'in_window': in_window, 'types': types}


def linear_slope(t: list[float], y: list[float]) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(t), np.asarray(y), 1)[0])


def rtf_figure(rtf: float, requested: float, wall_s: float, cpu_s: float, ticks: int,
               mocap_hz: float, load_1min: float | None, executor: str) -> dict:
    """The delivered real-time factor against the requested one; when short, why: the wall
    time the loop took per tick against the budget the request allows, and how much of a core
    the process got (the loop is one thread; the rest went to the machine's other load)."""
    met = rtf >= 0.95 * requested
    tick_wall_us = 1e6 * wall_s / max(1, ticks)
    tick_cpu_us = 1e6 * cpu_s / max(1, ticks)
    budget_us = 1e6 / (mocap_hz * requested)
    why = None
    if not met:
        share = cpu_s / wall_s if wall_s > 0 else float('nan')
        why = (f'one sim tick took {tick_wall_us:.0f} µs of wall time ({tick_cpu_us:.0f} µs of '
               f'CPU) on the {executor} executor; ×{requested:g} at {mocap_hz:g} Hz allows '
               f'{budget_us:.0f} µs. The process got {100 * share:.0f} % of a core at a load '
               f'average of {load_1min if load_1min is not None else float("nan"):.1f} on '
               f'{os.cpu_count()} cores: at its full CPU cost per tick the loop reaches '
               f'×{1e6 / (mocap_hz * max(tick_cpu_us, 1e-9)):.1f} ')
        why += ('(CPU-bound: the work of one tick exceeds the budget; see the sim tick and '
                'trivial-node figures of bench_control)'
                if 1e6 / (mocap_hz * max(tick_cpu_us, 1e-9)) < requested
                else '(the rest of the wall time went to the other processes on the machine)')
    return benchlib.figure('real_time_factor', rtf, 'sim s per wall s', baseline='requested',
                           baseline_value=requested, goal='≥ 0.95 × requested', met=met,
                           why_not=why, tick_wall_us=tick_wall_us, tick_cpu_us=tick_cpu_us,
                           tick_budget_us=budget_us, executor=executor,
                           load_avg_1min_median=load_1min)


def run(duration_s: float, real_time_factor: float, sample_s: float, window_orbits: int,
        out_dir: Path, imu_rate_hz: float, lockstep_timeout_s: float = 0.25,
        lead_s: float = 0.04, spacetime: str = 'schwarzschild_isotropic',
        r0_m: float = 0.3, heading_deg: float = 90.0,
        executor: str = 'events') -> tuple[list[dict], dict]:
    from gr_membrane_model.core.orbits import analyze_orbit, predict_orbit
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.spacetime_file import load_spacetime
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.cli.demo_report import pre_periapsis_start
    from gr_bringup.core.graph import GraphOptions

    path = resolve_config('spacetimes', spacetime)
    tables = load_spacetime(path)
    r0_m, heading_deg = pre_periapsis_start(tables, r0_m, heading_deg, 0.1)
    heading = math.radians(heading_deg)
    probe = predict_orbit(tables, r0_m, heading_rad=heading, t_end_s=200.0, n_samples=8000)
    pred = analyze_orbit(probe.t, probe.x_m, probe.y_m, smooth=False)
    t_radial = float(pred.radial_period_s)
    truth_rate_hz = 50.0
    opts = GraphOptions(
        mode='sim', spacetime=str(path), namespace='gr', record=True,
        record_dir=str(out_dir), real_time_factor=real_time_factor,
        plant={'initial_x_m': r0_m, 'initial_y_m': 0.0, 'initial_yaw_rad': heading,
               'initial_v_mps': float(tables.v_mps(r0_m)), 'mocap_rate_hz': 100.0,
               'imu_rate_hz': imu_rate_hz, 'ground_truth_rate_hz': truth_rate_hz,
               'lockstep_timeout_s': lockstep_timeout_s},
        controller={'control_rate_hz': 50.0, 'lead_s': lead_s})
    warmup_s = max(30.0, 0.25 * duration_s)
    counter = PublishCounter()
    rss: list[tuple[float, float]] = []
    load: list[float] = []
    wall0 = time.monotonic()
    bringup = Bringup(opts, parameter_services=False, executor=executor)
    cpu0 = time.process_time()
    try:
        nodes = bringup.start()
        for node in nodes.values():
            counter.wrap(node)
        # windows start once the controller holds the orbit (0.25 sim s after its first
        # command, as gr-demo does); the truth node starts counting from there
        # (k + 1) radial periods hold at least k periapsis-to-periapsis precessions
        truth = TruthWindows(bringup.context, 'gr', (window_orbits + 1) * t_radial, truth_rate_hz,
                             t_start_s=math.inf, tables=tables,
                             lockstep_count=lambda: nodes['plant'].lockstep_timeouts)
        bringup.add_node(truth.node)
        plant, ctrl, rec = nodes['plant'], nodes['controller'], nodes['recorder']
        state = {'next_sample': wall0, 'count_from': None, 'next_print': wall0 + 30.0}

        def published_topics() -> set:
            return {t for t in counter.total if not t.endswith('/rosout')}

        def tick() -> bool:
            now = time.monotonic()
            if truth.t_start_s == math.inf and ctrl.first_command_s is not None:
                truth.t_start_s = ctrl.first_command_s + 0.25
            if state['count_from'] is None and published_topics() and \
                    published_topics() <= set(rec._subs):
                state['count_from'] = now + 3.0
            if state['count_from'] is not None and now >= state['count_from'] and \
                    not counter.counting:
                counter.counting = True
            if now >= state['next_sample']:
                rss.append((now - wall0, rss_bytes() / MB))
                load.append(os.getloadavg()[0])
                state['next_sample'] += sample_s
            if now >= state['next_print']:
                state['next_print'] += 60.0
                print(f'  soak {now - wall0:6.0f} / {duration_s:.0f} s wall, sim '
                      f'{plant.sim.t_s:7.1f} s, rss {rss[-1][1]:.1f} MB, windows '
                      f'{len(truth.windows)}, recorder {rec.written} written', flush=True)
            return now - wall0 >= duration_s
        bringup.spin_until(tick, duration_s + 60.0)
        counter.counting = False
        sim_end_s = plant.sim.t_s
        cpu_s, ticks = time.process_time() - cpu0, plant._ticks
        t_spin_end = time.monotonic()
        bringup.spin_until(lambda: time.monotonic() - t_spin_end > 1.0, 5.0)  # deliver the last
        rec_counts = {'received': rec.received, 'written': rec.written, 'dropped': rec.dropped,
                      'write_errors': rec.write_errors}
        ctrl_mode = ctrl.core.safety.mode(plant.sim.t_s, ctrl.core.r_m)[0].value
        bag_dir = Path(rec.bag_dir)
        watchdog_trips = plant.sim.watchdog_trips
        lockstep_timeouts = plant.lockstep_timeouts
    finally:
        bringup.shutdown()
    wall = time.monotonic() - wall0
    rec_counts['written_after_close'] = rec.written   # close() drains the queue
    rec_counts['received_after_close'] = rec.received

    # -- dropped messages: the bag read back against what was published --------------------
    stamp_windows = {t: (counter.first_ns[t], counter.last_ns[t]) for t in counter.count}
    bag = count_bag(bag_dir, stamp_windows)
    per_topic = {}
    missing_total = 0
    for topic, n_pub in sorted(counter.count.items()):
        n_bag = bag['in_window'].get(topic, 0)
        per_topic[topic] = {'published': n_pub, 'in_bag': n_bag, 'type': bag['types'].get(topic)}
        if topic in bag['types'] and bag['types'][topic] in STAMPED_TYPES:
            missing_total += max(0, n_pub - n_bag)
        else:
            per_topic[topic]['not_checked'] = 'not recorded or not header-stamped'
    import yaml
    meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())
    meta_count = int(meta['rosbag2_bagfile_information']['message_count'])
    bag_total = sum(bag['total'].values())
    published_checked = sum(v['published'] for v in per_topic.values()
                            if 'not_checked' not in v)

    # -- memory ----------------------------------------------------------------------------
    after = [(t, m) for t, m in rss if t >= warmup_s]
    if len(after) >= 6:
        t_a, m_a = zip(*after)
        slope = linear_slope(list(t_a), list(m_a))
        slope_growth = slope * (t_a[-1] - t_a[0])
        end_growth = statistics.median(m_a[-3:]) - statistics.median(m_a[:3])
        rss_warm = statistics.median(m_a[:3])
    else:
        slope_growth = end_growth = rss_warm = float('nan')

    # -- precession stability --------------------------------------------------------------
    truth.predict_windows()
    prec = [w['precession_rad_per_orbit'] for w in truth.windows
            if math.isfinite(w['precession_rad_per_orbit'])]
    med = statistics.median(prec) if prec else float('nan')
    dev = max(abs(p - med) / abs(med) for p in prec) if prec and med else float('nan')

    rel_err = [abs(w['precession_rad_per_orbit'] - w['predicted_precession_rad_per_orbit'])
               / abs(w['predicted_precession_rad_per_orbit']) for w in truth.windows
               if w.get('predicted_precession_rad_per_orbit')]
    max_rel_err = max(rel_err) if rel_err else float('nan')
    pred_med = statistics.median([w['predicted_precession_rad_per_orbit'] for w in truth.windows
                                  if w.get('predicted_precession_rad_per_orbit')]
                                 or [float('nan')])
    ecc = [w['eccentricity'] for w in truth.windows]
    ecc_drift = ((ecc[-1] - ecc[0]) * t_radial
                 / (truth.windows[-1]['t0_s'] - truth.windows[0]['t0_s'])
                 if len(ecc) >= 2 else float('nan'))
    met_mem = bool(math.isfinite(slope_growth) and slope_growth < 10.0 and end_growth < 10.0)
    met_drop = bool(missing_total == 0 and rec_counts['dropped'] == 0
                    and rec_counts['write_errors'] == 0
                    and rec_counts['written_after_close'] == rec_counts['received_after_close']
                    and meta_count == bag_total and published_checked > 0)
    met_prec = bool(len(prec) >= 2 and dev < 0.01)
    figures = [
        benchlib.figure('rss_growth_after_warmup_slope', slope_growth, 'MB',
                        baseline='rss at end of warm-up', baseline_value=rss_warm,
                        goal='< 10 MB', met=met_mem, warmup_s=warmup_s,
                        endpoint_growth_mb=end_growth, samples=len(rss)),
        benchlib.figure('messages_missing_from_bag', float(missing_total), 'messages',
                        baseline='header-stamped messages published in the counting window',
                        baseline_value=float(published_checked),
                        ratio=(published_checked - missing_total) / published_checked
                        if published_checked else None,
                        ratio_meaning='fraction of published messages found in the bag',
                        goal='0 dropped', met=met_drop, recorder=rec_counts,
                        bag_messages=bag_total, metadata_message_count=meta_count),
        benchlib.figure('precession_max_rel_deviation_between_windows', dev, 'fraction',
                        baseline='offline geodesic precession (predict_orbit)',
                        baseline_value=float(pred.precession_rad_per_orbit),
                        ratio=med / float(pred.precession_rad_per_orbit)
                        if pred.precession_rad_per_orbit else None,
                        ratio_meaning='median measured precession / predicted',
                        goal='< 0.01', met=met_prec, windows=len(prec),
                        median_precession_rad_per_orbit=med),
        benchlib.figure('precession_max_rel_error_vs_window_geodesic', max_rel_err, 'fraction',
                        baseline="geodesic from each window's own initial state",
                        baseline_value=pred_med, ratio=med / pred_med if pred_med else None,
                        ratio_meaning='median measured precession / median window prediction',
                        goal='< 0.03 (closed-loop tolerance of gr-analyze)',
                        met=bool(rel_err and max_rel_err < 0.03),
                        windows_with_lockstep_timeouts=sum(
                            1 for w in truth.windows if w['lockstep_timeouts'])),
        benchlib.figure('eccentricity_drift_per_orbit', ecc_drift, '1/orbit',
                        baseline='eccentricity of the first window',
                        baseline_value=ecc[0] if ecc else None,
                        ratio=ecc_drift / ecc[0] if ecc and ecc[0] else None,
                        ratio_meaning='relative eccentricity change per orbit'),
        rtf_figure(sim_end_s / wall, real_time_factor, wall, cpu_s, ticks, 100.0,
                   statistics.median(load) if load else None, executor),
    ]
    details = {
        'duration_s': duration_s, 'wall_s': wall, 'sim_s': sim_end_s, 'spacetime': spacetime,
        'initial': {'r0_m': r0_m, 'heading_deg': heading_deg}, 'imu_rate_hz': imu_rate_hz,
        'predicted_radial_period_s': t_radial, 'window_orbits': window_orbits,
        'windows': truth.windows, 'window_errors': truth.errors,
        'truth_buffer_overflow': truth.overflow, 'controller_mode_at_end': ctrl_mode,
        'plant_watchdog_trips': watchdog_trips, 'lockstep_timeouts': lockstep_timeouts,
        'per_topic': per_topic, 'bag_topic_totals': bag['total'], 'bag_dir': str(bag_dir),
        'rss_mb': [[round(t, 1), round(m, 2)] for t, m in rss],
        'load_avg_1min': [round(x, 2) for x in load],
        'cpu_count': os.cpu_count(),
    }
    return figures, details


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration-s', type=float, default=1800.0, help='wall time [s]')
    ap.add_argument('--quick', action='store_true', help='120 s instead of --duration-s')
    ap.add_argument('--real-time-factor', type=float, default=8.0,
                    help='requested sim speed-up (the machine may deliver less)')
    ap.add_argument('--sample-s', type=float, default=5.0, help='RSS sample period [s wall]')
    ap.add_argument('--window-orbits', type=int, default=None,
                    help='precessions per window: windows last this + 1 radial periods '
                         '(default 3; 1 with --quick)')
    ap.add_argument('--imu-rate-hz', type=float, default=0.0,
                    help='plant IMU rate (0: off, as gr-demo)')
    ap.add_argument('--lockstep-timeout-s', type=float, default=0.25,
                    help="plant's longest wall wait for the controller's command (the graph's "
                         'default 0.25 s; larger keeps load spikes out of the physics)')
    ap.add_argument('--lead-s', type=float, default=0.04,
                    help="controller lead_s: compensates the loop's delay (motor lag + half a "
                         'control period) as gr-demo does; 0 lets the orbit circularise')
    ap.add_argument('--executor', default='events', choices=('events', 'single', 'multi'),
                    help='rclpy executor of the graph (the default of gr-bringup: events)')
    ap.add_argument('--keep-bag', type=Path, default=None,
                    help='record here and keep the bag (default: a temporary directory)')
    a = ap.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    duration = 120.0 if a.quick else a.duration_s
    window_orbits = a.window_orbits or (1 if a.quick else 3)
    tmp = None
    out_dir = a.keep_bag
    if out_dir is None:
        tmp = tempfile.mkdtemp(prefix='gr_soak_')
        out_dir = Path(tmp)
    try:
        figures, details = run(duration, a.real_time_factor, a.sample_s, window_orbits,
                               out_dir, a.imu_rate_hz, a.lockstep_timeout_s,
                               lead_s=a.lead_s, executor=a.executor)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    details['quick'] = a.quick
    details['lead_s'] = a.lead_s
    details['executor'] = a.executor
    benchlib.write_result('soak', figures, **details)
    # the speed is reported (with why_not when short); the exit code is about the soak's checks
    return 0 if all(f.get('met', True) for f in figures if f['metric'] != 'real_time_factor') \
        else 1


if __name__ == '__main__':
    raise SystemExit(main())
