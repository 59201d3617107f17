"""Closed-loop control graph: pose→cmd latency, CPU per node, in-process sim speed by executor.

    python benchmarks/bench_control.py [--quick] [--only latency,cpu,sim]

1. Latency, pose → state → controller → cmd_vel, three DDS hops, every node its own process,
   the controller as the hardware graph runs it (`trigger: event`: a command on every fresh
   estimate, the timer only a watchdog), at 240 Hz and at 360 Hz mocap: this script publishes
   mocap/pose (r = 0.3 m) and flips the heading θ between ±90° every 100 ms; the latency of one
   flip is the arrival of the first cmd_vel whose ω has the new sign minus the publish time of
   the first flipped pose. Baseline in the same run: the same pose stream through an echo chain
   (two trivial rclpy nodes, separate processes, republishing on arrival: the same three hops and
   processes), reading the same pose topic at the same time (same frames, same load). Missed
   frames: poses without a command (graph) or without an echo (by stamp). CPU of each process
   (user+system from /proc, % of one core) beside the echo nodes'. The timer-triggered
   controller (100 Hz, the old hardware mode) is measured once more at 240 Hz.
   (lead_s 0 here: the 180° flips are not motions a prediction should extrapolate.)
2. CPU per node: plant, state and controller as separate processes closing the loop at
   240 Hz mocap (wall time; controller trigger event). Baseline: an echo node at 240 Hz.
3. The in-process sim (gr-bringup's Bringup, lockstep, real_time_factor 100 requested = as fast
   as the loop goes) on each rclpy executor: SingleThreadedExecutor, MultiThreadedExecutor and
   rclpy.experimental.EventsExecutor, at 240 Hz mocap / 100 Hz control and 50 Hz / 50 Hz, with
   and without the recorder (as `gr-bringup sim --record` runs it: the recorder on its own
   executor thread with the EventsExecutor). Baseline in the same run, on the same executor: a
   ring of three trivial in-process rclpy nodes relaying PoseStamped → Odometry → TwistStamped
   (the graph's message types); the sim tick's wall cost is compared with the cost of the same
   number of message deliveries through that ring. Lockstep determinism: two runs, the ground
   truth at the same sim ticks, must agree to 1e-3 (relative to r).
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / 'tests'))

import benchlib  # noqa: E402

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', '78')


_cpu_s = benchlib.process_cpu_s   # (bench_foxglove uses it too)


def echo_main(topic_in: str, topic_out: str) -> int:
    """A trivial rclpy node: republish every PoseStamped on arrival."""
    from geometry_msgs.msg import PoseStamped
    from nodes.spin import spin_until_shutdown    # tests/nodes: the tool processes' ending
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    rclpy.init()
    node = rclpy.create_node('echo_' + topic_out.replace('/', '_'))
    pub = node.create_publisher(PoseStamped, topic_out, qos_profile_sensor_data)
    node.create_subscription(PoseStamped, topic_in, pub.publish, qos_profile_sensor_data)
    return spin_until_shutdown(node)


class Procs:
    def __init__(self):
        self.procs = {}

    def start(self, name, cmd):
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        self.procs[name] = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL, start_new_session=True)

    def node(self, name, module, *ros_args):
        self.start(name, [sys.executable, '-m', module, '--ros-args', '-r', '__ns:=/bench',
                          *ros_args])

    def cpu(self):
        return {n: _cpu_s(p.pid) for n, p in self.procs.items() if p.poll() is None}

    def stop(self):
        stop_all(self.procs.values(), 10.0)
        self.procs.clear()


def stop_all(procs, timeout_s: float) -> None:
    """SIGINT to every process still running, as Ctrl-C; SIGKILL to the process group of any
    that has not exited timeout_s later."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


class Tap:
    """The replies of one chain to the flipping pose stream: flip latencies, reply stamps, and
    (graph) the controller's own command count from /diagnostics."""

    def __init__(self, source, reply_topic, reply_type, echo: bool):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.source = source
        self.echo = echo
        # a deep reader history: a reply this (loaded) process takes late is not replaced
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT if echo
                         else ReliabilityPolicy.RELIABLE)
        source.node.create_subscription(reply_type, reply_topic, self._on_reply, qos)
        self.flip_t = None
        self.latencies = []
        self.censored = 0        # flips with no reply by the next flip (censor=True)
        self.reply_ns = []
        self.diag = []           # (stamp ns, commands published) of the controller, recording

    def flip(self, t: float, censor: bool) -> None:
        """The pose stream flipped at perf_counter time t. censor: a flip still unanswered
        keeps its wait so far as a lower bound (counted in `censored`) instead of being lost."""
        if censor and self.flip_t is not None:
            self.latencies.append(t - self.flip_t)
            self.censored += 1
        self.flip_t = t

    def _on_reply(self, msg):
        if self.source.recording:
            self.reply_ns.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        if self.flip_t is None:
            return
        if hasattr(msg, 'twist'):
            s = math.copysign(1.0, msg.twist.angular.z) if msg.twist.angular.z else 0.0
        else:
            s = math.copysign(1.0, msg.pose.orientation.z)
        if s == self.source.sign:
            self.latencies.append(time.perf_counter() - self.flip_t)
            self.flip_t = None

    def missed_frames(self) -> dict:
        """Poses sent while recording that got no reply. Echo: by the echoed stamp (exact).
        Graph: the poses sent between the first and the last controller diagnostics of the
        recording minus the steps estimates triggered in between, by the controller's own
        count (`estimate_steps`: a command this process took late, or that a newer one
        replaced in the depth-1 command QoS, still counts as computed, and a watchdog step in a
        gap of the stream does not hide a lost frame; ± the frames in flight at each end). The
        timer trigger computes at most one command per period: its `commands` count. Also the
        commands received here, for comparison."""
        sent_ns = self.source.sent_ns
        if not sent_ns:
            return {'missed': 0, 'sent': 0}
        if self.echo:
            got = set(self.reply_ns)
            return {'missed': sum(1 for t in sent_ns if t not in got), 'sent': len(sent_ns)}
        lo, hi = sent_ns[0], sent_ns[-1] + int(1e9 / self.source.rate_hz)
        received = sum(1 for t in self.reply_ns if lo <= t < hi)
        out = {'sent': len(sent_ns), 'received_here': received,
               'missed_received_here': max(0, len(sent_ns) - received)}
        if len(self.diag) >= 2:
            (s0, c0), (s1, c1) = self.diag[0], self.diag[-1]
            n = sum(1 for t in sent_ns if s0 <= t < s1)
            out.update(missed=max(0, n - (c1 - c0)), sent_between_diagnostics=n,
                       commands_between_diagnostics=c1 - c0)
        else:
            out['missed'] = out['missed_received_here']
        return out


class FlipSource:
    """Publishes mocap/pose at rate_hz with θ flipping every 100 ms to every chain at once (the
    graph's state node and the echo chain's first node read the same topic, so both see the
    same frames at the same moments); each Tap times its chain's replies."""

    def __init__(self, node, out_topic, rate_hz=240.0, flip_every_s=0.1, censor=False):
        """censor: a flip whose reply has not come by the next flip keeps its wait so far as a
        lower bound (counted in Tap.censored) instead of being lost; then a shorter flip_every_s
        (more flips, a steadier p99) cannot drop the slowest replies from the tail."""
        from rclpy.qos import qos_profile_sensor_data
        from geometry_msgs.msg import PoseStamped
        from diagnostic_msgs.msg import DiagnosticArray
        self.node = node
        self.rate_hz = rate_hz
        self.PoseStamped = PoseStamped
        self.pub = node.create_publisher(PoseStamped, out_topic, qos_profile_sensor_data)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.taps = {}
        self.sign = 1.0
        self.i = 0
        self.flip_every = max(2, int(round(rate_hz * flip_every_s)))
        self.censor = censor
        self.recording = False
        self.sent_ns = []        # stamps of the poses sent while recording

    def tap(self, name, reply_topic, reply_type, echo):
        self.taps[name] = Tap(self, reply_topic, reply_type, echo)
        return self.taps[name]

    def tick(self):
        self.i += 1
        if self.i % self.flip_every == 0:
            self.sign = -self.sign
            t = time.perf_counter()
            for tap in self.taps.values():
                tap.flip(t, self.censor)
        m = self.PoseStamped()
        now = self.node.get_clock().now()
        m.header.stamp = now.to_msg()
        m.header.frame_id = 'membrane'
        m.pose.position.x = 0.3
        yaw = self.sign * math.pi / 2
        m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        self.pub.publish(m)
        if self.recording:
            self.sent_ns.append(now.nanoseconds)

    def _on_diag(self, msg):
        graph = self.taps.get('graph')
        for st in msg.status:
            if st.name == 'controller' and self.recording and graph is not None:
                kv = {v.key: v.value for v in st.values}
                # the steps estimates triggered (the watchdog's, in a gap of the stream, do
                # not hide a missed frame); the commands count of a timer-driven controller
                n = kv.get('estimate_steps') if kv.get('trigger') == 'event' else None
                n = kv.get('commands') if n is None else n
                if n is not None:
                    graph.diag.append((msg.header.stamp.sec * 1_000_000_000
                                       + msg.header.stamp.nanosec, int(n)))


def _spin_source(source, seconds, context_node, executor=None):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ex = executor or SingleThreadedExecutor()
    ex.add_node(context_node)
    period = 1.0 / source.rate_hz
    t_next = time.perf_counter()
    t_end = t_next + seconds
    while time.perf_counter() < t_end and rclpy.ok():
        now = time.perf_counter()
        if now >= t_next:
            source.tick()
            t_next += period
            if t_next < now:
                t_next = now + period
        ex.spin_once(timeout_sec=max(0.0, min(period, t_next - time.perf_counter())))
    ex.remove_node(context_node)


def latency_phase(seconds: float, st_path: str, rate_hz: float,
                  controller_params: dict) -> dict:
    """The graph (state, controller processes) and the echo chain (two processes) on the same
    pose stream at the same time: the same frames, the same machine load."""
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    rclpy.init()
    procs = Procs()
    try:
        procs.node('state', 'gr_tracking_bridge.nodes.state')
        args = []
        for k, v in {'spacetime': st_path, 'state_timeout_s': 0.5, **controller_params}.items():
            args += ['-p', f'{k}:={v}']
        procs.node('controller', 'gr_robot_control.nodes.controller', *args)
        me = [sys.executable, str(Path(__file__).resolve()), '--echo']
        procs.start('echo_a', me + ['/bench/mocap/pose', '/bench/echo_a'])
        procs.start('echo_b', me + ['/bench/echo_a', '/bench/echo_b'])
        node = rclpy.create_node('bench_source', namespace='/bench')
        src = FlipSource(node, 'mocap/pose', rate_hz)
        src.tap('graph', 'cmd_vel', TwistStamped, echo=False)
        src.tap('echo', '/bench/echo_b', PoseStamped, echo=True)
        _spin_source(src, 8.0, node)                 # discovery and warm-up
        for tap in src.taps.values():
            tap.latencies.clear()
        c0 = procs.cpu()
        src.recording = True
        _spin_source(src, seconds, node)
        src.recording = False
        c1 = procs.cpu()
        _spin_source(src, 0.3, node)                 # replies of the last recorded poses
        cpu = {n: 100.0 * (c1[n] - c0[n]) / seconds for n in c1 if n in c0}
        out = {}
        for name, tap in src.taps.items():
            out[name] = {'latency_s': list(tap.latencies), **tap.missed_frames(),
                         'cpu': {n: c for n, c in cpu.items()
                                 if n.startswith('echo') == (name == 'echo')}}
        node.destroy_node()
    finally:
        procs.stop()
        rclpy.try_shutdown()
    return out


def cpu_phase(seconds: float, st_path: str) -> dict:
    procs = Procs()
    procs.node('plant', 'gr_membrane_model.nodes.plant', '-p', 'initial_x_m:=0.3',
               '-p', 'initial_yaw_rad:=1.2', '-p', 'initial_v_mps:=0.2')
    procs.node('state', 'gr_tracking_bridge.nodes.state')
    procs.node('controller', 'gr_robot_control.nodes.controller', '-p', f'spacetime:={st_path}',
               '-p', 'trigger:=event', '-p', 'lead_s:=-1.0')
    try:
        time.sleep(8.0)
        c0 = procs.cpu()
        time.sleep(seconds)
        c1 = procs.cpu()
    finally:
        procs.stop()
    return {n: 100.0 * (c1[n] - c0[n]) / seconds for n in c1 if n in c0}


# --- 3. the in-process sim ------------------------------------------------------------------
RING_TYPES = ('geometry_msgs.msg.PoseStamped', 'nav_msgs.msg.Odometry',
              'geometry_msgs.msg.TwistStamped')


def ring_cost_s(executor_name: str, seconds: float) -> float:
    """Wall seconds per message delivery through three trivial in-process rclpy nodes in a ring
    (PoseStamped → Odometry → TwistStamped → PoseStamped: each callback publishes a preallocated
    message of the next type), on a fresh context and executor of this kind."""
    import importlib
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    from gr_bringup.cli.bringup import make_executor
    types = []
    for t in RING_TYPES:
        mod, name = t.rsplit('.', 1)
        types.append(getattr(importlib.import_module(mod), name))
    ctx = Context()
    rclpy.init(context=ctx)
    ex = make_executor(executor_name, ctx)
    nodes, count = [], [0]
    try:
        for i in range(3):
            n = rclpy.create_node(f'ring{i}', namespace='bench_ring', context=ctx,
                                  start_parameter_services=False)
            nodes.append(n)
        qos = [qos_profile_sensor_data, qos_profile_sensor_data,
               QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)]
        pubs = [n.create_publisher(types[i], f'ring_{i}', qos[i]) for i, n in enumerate(nodes)]
        for i, n in enumerate(nodes):
            out_pub, out_msg = pubs[i], types[i]()

            def relay(_msg, out_pub=out_pub, out_msg=out_msg):
                count[0] += 1
                out_pub.publish(out_msg)
            n.create_subscription(types[i - 1], f'ring_{(i - 1) % 3}', relay, qos[i - 1])
            ex.add_node(n)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
        # keep one message circulating; restart it if best effort lost it
        best = float('inf')
        t_stop = time.monotonic() + seconds
        while time.monotonic() < t_stop:
            pubs[0].publish(types[0]())
            c0, t0 = count[0], time.perf_counter()
            while time.perf_counter() - t0 < 0.5:
                ex.spin_once(timeout_sec=0.05)
            n = count[0] - c0
            if n > 0:
                best = min(best, (time.perf_counter() - t0) / n)
        return best
    finally:
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def _count_deliveries(nodes) -> dict:
    """Wrap every publisher of the graph's nodes: deliveries = publishes × in-process readers."""
    counts = {'deliveries': 0, 'publishes': 0}
    for node in nodes.values():
        for pub in list(node.publishers):
            orig = pub.publish

            def publish(msg, orig=orig, pub=pub):
                counts['publishes'] += 1
                counts['deliveries'] += pub.get_subscription_count()
                return orig(msg)
            pub.publish = publish
    return counts


def sim_phase(wall_s: float, st_path: str, mocap_hz: float, control_hz: float,
              executor: str, record: bool, truth_every: int = 0, cli: bool = False) -> dict:
    """Run the in-process sim graph for wall_s after the controller engaged (cli: with the
    parameter services, exactly as the gr-bringup command builds it; else gr-demo's mode)."""
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    rec_dir = tempfile.mkdtemp(prefix='bench_rec_')
    opts = GraphOptions(spacetime=st_path, real_time_factor=100.0, namespace='bench_rtf',
                        record=record, record_dir=rec_dir,
                        plant={'initial_x_m': 0.3, 'initial_yaw_rad': 1.2,
                               'initial_v_mps': 0.16, 'mocap_rate_hz': mocap_hz},
                        controller={'control_rate_hz': control_hz})
    b = Bringup(opts, parameter_services=cli, executor=executor)
    truth = []
    try:
        nodes = b.start()
        plant = nodes['plant']
        if truth_every:
            sim, tick = plant.sim, plant.sim.tick

            def recording_tick():
                tick()
                if sim.t_ns % (truth_every * sim.dt_ns) == 0:
                    truth.append((sim.t_ns, float(sim.y[0]), float(sim.y[1])))
            sim.tick = recording_tick
        if record:   # wait until the recorder subscribed to the graph's topics
            b.spin_until(lambda: len(nodes['recorder']._subs) >= 5, 30.0)
        b.spin_until(lambda: nodes['controller'].commands > 0, 30.0)
        counts = _count_deliveries(nodes)
        t0_sim, ticks0 = plant.sim.t_s, plant._ticks
        t0, c0 = time.perf_counter(), time.process_time()
        b.spin_until(lambda: time.perf_counter() - t0 >= wall_s, wall_s + 60.0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ticks = plant._ticks - ticks0
        out = {'executor': executor, 'record': record, 'mocap_hz': mocap_hz, 'cli': cli,
               'control_hz': control_hz, 'wall_s': wall, 'cpu_s': cpu,
               'sim_s': plant.sim.t_s - t0_sim, 'ticks': ticks,
               'rtf': (plant.sim.t_s - t0_sim) / wall,
               'tick_wall_s': wall / max(1, ticks),
               'deliveries_per_tick': counts['deliveries'] / max(1, ticks),
               'publishes_per_tick': counts['publishes'] / max(1, ticks),
               'lockstep_timeouts': plant.lockstep_timeouts, 'truth': truth}
        if record:
            r = nodes['recorder']
            out['recorder'] = {'received': r.received, 'dropped': r.dropped}
        return out
    finally:
        b.shutdown()
        shutil.rmtree(rec_dir, ignore_errors=True)


def core_costs_s(st_path: str, n: int = 2000) -> dict:
    """Wall seconds per call of the ROS-free work in one sim tick, outside any executor: the
    plant's physics tick with its mocap sample, the state estimator's update, the controller's
    update_state and step (the law on the spacetime tables)."""
    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.plant import PlantConfig, PlantSim, read_wheel_geometry
    from gr_membrane_model.core.spacetime_file import load_spacetime
    from gr_membrane_model.core.membrane_profile import load_membrane_named
    from gr_robot_control.core.controller import ControlLaw, Controller, ControllerConfig
    from gr_robot_control.core.robot import load_robot
    from gr_tracking_bridge.core.state_estimator import PoseDifferentiator, StateConfig
    membrane = load_membrane_named('flat_floor')
    sim = PlantSim(PlantConfig(initial_x_m=0.3, initial_yaw_rad=1.2, initial_v_mps=0.16),
                   membrane, read_wheel_geometry(resolve_config('robots', 'lab_vehicle')))
    sim.set_command(0.16, 0.3, 0.0)
    t0 = time.perf_counter()
    for _ in range(n):
        sim.tick()
        sim.mocap()
    plant = (time.perf_counter() - t0) / n
    est = PoseDifferentiator(StateConfig())
    t0 = time.perf_counter()
    for i in range(n):
        est.update(i / 240.0, 0.3 + 1e-4 * i, 0.0, 0.0, 0.1)
    state = (time.perf_counter() - t0) / n
    ctl = Controller(ControllerConfig(), ControlLaw(load_spacetime(st_path), membrane),
                     load_robot(resolve_config('robots', 'lab_vehicle')))
    t0 = time.perf_counter()
    for i in range(n):
        ctl.update_state(i / 100.0, 0.3, 1.2, 0.16, 0.3, stamp_s=i / 100.0)
    update = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for i in range(n):
        ctl.step(i / 100.0)
    step = (time.perf_counter() - t0) / n
    return {'plant_tick_and_mocap': plant, 'state_update': state,
            'controller_update_state': update, 'controller_step': step}


def determinism(a: list, b: list) -> float:
    """Largest position difference at the same sim ticks, relative to r."""
    tb = {t: (x, y) for t, x, y in b}
    worst = 0.0
    n = 0
    for t, x, y in a:
        if t in tb:
            xb, yb = tb[t]
            worst = max(worst, math.hypot(x - xb, y - yb) / max(1e-6, math.hypot(x, y)))
            n += 1
    return worst if n > 10 else float('nan')


def _pct(xs, q):
    return benchlib.percentile([x * 1e3 for x in xs], q)


def _why_missed(g: dict, e: dict) -> str | None:
    if g['missed'] == 0:
        return None
    n = g.get('sent_between_diagnostics', g['sent'])
    return (f'the echo chain, on the same frames at the same time, missed {e["missed"]} of '
            f'{e["sent"]} ({100 * e["missed"] / max(1, e["sent"]):.1f} %), the graph '
            f'{g["missed"]} of {n} ({100 * g["missed"] / max(1, n):.1f} %): frames overwritten '
            'in a best-effort reader (depth 5) while its process waited for a core (load '
            f'average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores); the processes of '
            'the graph need more CPU per frame than an echo node (see the CPU figures)')


def latency_figures(rate_hz: float, lat: dict, label: str, goal: bool) -> list:
    g, e = lat['graph'], lat['echo']
    p99, e99 = _pct(g['latency_s'], 99), _pct(e['latency_s'], 99)
    figs = [
        benchlib.figure(f'pose→cmd latency p50 ({label}, {rate_hz:g} Hz mocap, 3 processes)',
                        _pct(g['latency_s'], 50), 'ms',
                        baseline='echo chain (2 trivial rclpy nodes, 3 hops), p50',
                        baseline_value=_pct(e['latency_s'], 50), samples=len(g['latency_s'])),
        benchlib.figure(f'pose→cmd latency p99 ({label}, {rate_hz:g} Hz mocap, 3 processes)',
                        p99, 'ms', baseline='echo chain p99, same run', baseline_value=e99,
                        samples=len(g['latency_s']),
                        **({'goal': '≤ 1.5 × echo p99', 'met': p99 <= 1.5 * e99} if goal
                           else {})),
        benchlib.figure(f'missed frames ({label}, {rate_hz:g} Hz mocap): poses without a command'
                        + (' (one command per control period by design)' if not goal else ''),
                        g['missed'], 'frames', baseline='echo chain: poses without an echo',
                        baseline_value=e['missed'], ratio=None, sent=g['sent'],
                        **({'goal': '0', 'met': g['missed'] == 0,
                            'why_not': _why_missed(g, e)}
                           if goal else {})),
    ]
    echo_cpu = sum(e['cpu'].values()) / max(1, len(e['cpu']))
    for name in ('state', 'controller'):
        figs.append(benchlib.figure(
            f'CPU of the {name} process ({label}, {rate_hz:g} Hz mocap)',
            g['cpu'].get(name, float('nan')), '% of one core',
            baseline=f'one echo node at {rate_hz:g} Hz (mean of the two)',
            baseline_value=echo_cpu))
    return figs


def sim_figures(runs: list, rings: dict, core: dict) -> list:
    """Tick cost against the trivial-node floor, and the real-time factor; where a goal is not
    met, `why_not` says which measured cost stops it and by how much."""
    figs = []
    for r in runs:
        ex, rec = r['executor'], r['record']
        rate = f'{r["mocap_hz"]:g}/{r["control_hz"]:g} Hz'
        what = f'{rate}, {ex} executor, ' + ('with the recorder' if rec else 'no recorder') \
            + (', gr-bringup sim --record as built by the command' if r.get('cli') else '')
        floor = r['deliveries_per_tick'] * rings[ex]
        ratio = r['tick_wall_s'] / floor
        work = core['plant_tick_and_mocap'] + core['state_update'] \
            + core['controller_update_state'] \
            + core['controller_step'] * r['control_hz'] / r['mocap_hz']
        share = r['cpu_s'] / r['wall_s'] if r['wall_s'] > 0 else float('nan')
        why_tick = None if ratio <= 2.0 else (
            f'the tick costs {r["tick_wall_s"] * 1e6:.0f} µs against {floor * 1e6:.0f} µs for '
            f'its {r["deliveries_per_tick"]:.2f} deliveries through trivial nodes (×{ratio:.2f}); '
            f'the ROS-free work of the tick alone (plant physics + mocap, estimator, law; '
            f'measured outside ROS in this run) is {work * 1e6:.0f} µs = '
            f'{work / floor:.2f} × that floor, and rclpy builds each taken message as Python '
            'objects (Odometry: ~15 of them) in either case')
        figs.append(benchlib.figure(
            f'sim tick wall cost ({what})', r['tick_wall_s'] * 1e6, 'µs',
            baseline=f'{r["deliveries_per_tick"]:.2f} deliveries (this tick\'s messages) through '
                     f'trivial in-process rclpy nodes, {ex} executor', baseline_value=floor * 1e6,
            goal='≤ 2 × baseline', met=ratio <= 2.0, why_not=why_tick,
            cpu_s_per_tick=r['cpu_s'] / max(1, r['ticks'])))
        goal = 10.0 if r['mocap_hz'] >= 240 else 25.0
        floor_rtf = 1.0 / (r['mocap_hz'] * floor)
        why = None if r['rtf'] >= goal else (
            f'×{goal:g} at {r["mocap_hz"]:g} Hz allows {1e6 / (goal * r["mocap_hz"]):.0f} µs of '
            f'wall per tick; the tick took {r["tick_wall_s"] * 1e6:.0f} µs. Messages alone, at '
            f'the trivial-node cost of this run, allow ×{floor_rtf:.1f}; the process got '
            f'{100 * share:.0f} % of a core (load average {os.getloadavg()[0]:.1f} on '
            f'{os.cpu_count()} cores)')
        figs.append(benchlib.figure(
            f'in-process sim real-time factor ({what})', r['rtf'], 'sim s / wall s',
            baseline='real time', baseline_value=1.0, goal=f'≥ {goal:g}',
            met=r['rtf'] >= goal, why_not=why, lockstep_timeouts=r['lockstep_timeouts'],
            floor_rtf=floor_rtf))
    return figs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--only', default='latency,cpu,sim',
                    help='comma-separated phases: latency, cpu, sim')
    ap.add_argument('--echo', nargs=2, metavar=('IN', 'OUT'), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo:
        return echo_main(*a.echo)
    from closed_loop_support import write_spacetime
    from gr_bringup.core.graph import describe, GraphOptions
    phases = set(a.only.split(','))
    seconds = 10.0 if a.quick else 30.0
    st_path = str(write_spacetime(Path(tempfile.mkdtemp()) / 'bench_st.yaml'))
    load = {'start': os.getloadavg()}
    figures, details = [], {}
    if 'latency' in phases:
        hw = next(s for s in describe(GraphOptions(mode='hardware')) if s.name == 'controller')
        event = {'trigger': hw.parameters['trigger'], 'lead_s': 0.0}
        for rate in (240.0, 360.0):
            lat = latency_phase(seconds, st_path, rate, event)
            details[f'latency_event_{rate:g}'] = lat
            figures += latency_figures(rate, lat, f'trigger {event["trigger"]}', goal=True)
        lat = latency_phase(seconds, st_path, 240.0, {'trigger': 'timer', 'lead_s': 0.0})
        details['latency_timer_240'] = lat
        figures += latency_figures(240.0, lat, 'trigger timer, 100 Hz (before)', goal=False)
        load['after_latency'] = os.getloadavg()
    if 'cpu' in phases:
        cpu = cpu_phase(seconds, st_path)
        details['cpu_closed_loop'] = cpu
        echo = details.get('latency_event_240', {}).get('echo', {}).get('cpu', {})
        echo_cpu = sum(echo.values()) / len(echo) if echo else float('nan')
        for name in ('plant', 'state', 'controller'):
            figures.append(benchlib.figure(
                f'CPU of the {name} process (closed loop, 240 Hz mocap, trigger event)',
                cpu.get(name, float('nan')), '% of one core',
                baseline='one echo node at 240 Hz', baseline_value=echo_cpu))
        load['after_cpu'] = os.getloadavg()
    if 'sim' in phases:
        wall = 4.0 if a.quick else 8.0
        rings, runs = {}, []
        plan = [('single', 240.0, 100.0, False), ('multi', 240.0, 100.0, False)]
        plan += [('events', m, c, rec) for m, c in ((240.0, 100.0), (50.0, 50.0))
                 for rec in (False, True)]
        plan += [('single', 50.0, 50.0, False), ('single', 240.0, 100.0, True)]
        plan = [p + (False,) for p in plan] + [('events', 240.0, 100.0, True, True)]
        for ex, m, c, rec, cli in plan:
            rings[ex] = min(rings.get(ex, float('inf')), ring_cost_s(ex, 2.0 if a.quick else 4.0))
            runs.append(sim_phase(wall, st_path, m, c, ex, rec, cli=cli))
            print(f'  sim {ex} {m:g}/{c:g} rec={rec}: ×{runs[-1]["rtf"]:.2f}', flush=True)
        core = core_costs_s(st_path)
        details['core_s_per_call'] = core
        per_tick = {240.0: core['plant_tick_and_mocap'] + core['state_update']
                    + core['controller_update_state'] + core['controller_step'] * 100 / 240,
                    50.0: sum(core.values())}
        for m, c in ((240.0, 100.0), (50.0, 50.0)):
            figures.append(benchlib.figure(
                f'ROS-free work of one sim tick ({m:g}/{c:g} Hz: plant physics + mocap, state '
                'estimator, controller law)', per_tick[m] * 1e6, 'µs',
                baseline='trivial ring per message delivery, events executor',
                baseline_value=rings['events'] * 1e6))
        for ex, us in rings.items():
            figures.append(benchlib.figure(
                f'trivial in-process rclpy node ring, per message delivery ({ex} executor)',
                us * 1e6, 'µs', baseline='EventsExecutor, same run',
                baseline_value=rings['events'] * 1e6))
        figures += sim_figures(runs, rings, core)
        # lockstep determinism: two runs, the same sim ticks
        d = [sim_phase(wall, st_path, 240.0, 100.0, 'events', False, truth_every=24)
             for _ in range(2)]
        dev = determinism(d[0]['truth'], d[1]['truth'])
        figures.append(benchlib.figure(
            'lockstep determinism: two runs (events, 240/100 Hz), max position difference at '
            'the same sim ticks / r', dev, '', baseline='tolerance', baseline_value=1e-3,
            goal='≤ 1e-3', met=dev <= 1e-3,
            compared_ticks=len({t for t, _, _ in d[0]['truth']}
                               & {t for t, _, _ in d[1]['truth']})))
        for r in runs + d:
            r.pop('truth', None)
        details['sim'] = runs
        details['rings_s_per_message'] = rings
        load['after_sim'] = os.getloadavg()
    if phases != {'latency', 'cpu', 'sim'}:     # keep the other phases' figures of the last run
        figures, details = _merge_previous(phases, figures, details)
    benchlib.write_result('control', figures, load_average=load, **details)
    return 0


def _phase_of(metric: str) -> str:
    if metric.startswith(('pose→cmd', 'missed frames')) or (
            metric.startswith('CPU of') and 'closed loop' not in metric):
        return 'latency'
    return 'cpu' if metric.startswith('CPU of') else 'sim'


def _merge_previous(phases: set, figures: list, details: dict) -> tuple[list, dict]:
    """With --only: the figures and details of the phases not run now, from the last result
    (each keeps its own run's baselines; `run` says when it was measured)."""
    import json
    path = benchlib.RESULTS / 'control.json'
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return figures, details
    kept = [dict(f, run=f.get('run', old.get('date'))) for f in old.get('figures', [])
            if _phase_of(f['metric']) not in phases]
    for k, v in old.get('details', {}).items():
        prefix = ('latency' if k.startswith('latency_')
                  else 'cpu' if k.startswith('cpu_') else 'sim')
        if k != 'load_average' and prefix not in phases and k not in details:
            details[k] = v
    return kept + figures, details


if __name__ == '__main__':
    raise SystemExit(main())
