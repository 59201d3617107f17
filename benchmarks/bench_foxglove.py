"""The live view's cost: the control graph with the Foxglove server and one client subscribed to
every topic, against the same run without the server (goal: p99 latency and RTF within 10 %).

    python benchmarks/bench_foxglove.py [--quick]

1. pose→cmd latency of two graphs (`--kinds`), each against a copy of itself without the
   server, fed in turns (benchmarks/latency_lanes.py: both copies run at once in two ROS
   domains, the pose stream goes to one at a time, 1 s each, the last 0.7 s measured; the copy
   not fed idles). Poses at 240 Hz with θ flipping every 25 ms; the latency of a flip = first
   cmd_vel with the new sign − send time of the first flipped pose (a flip unanswered at the
   next one is kept as a lower bound, "censored"). The controller as the hardware graph runs
   it: `trigger: event`, a command on every fresh estimate, no lead.
   - `bringup`: `gr-bringup hardware` (natnet_bridge, state, controller in one process, as the
     pip setup runs the real vehicle), NatNet 4.1 frames from the emulator on 127.0.0.1 →
     cmd_vel, with `--foxglove` (taps and markers in that process, the server its child) and
     the client (the npm @foxglove/ws-protocol client, node) subscribed to every channel.
   - `processes`: the state and controller processes (the launch file's graph), mocap/pose →
     cmd_vel, with a standalone foxglove_server process over DDS (its defaults: max_rate_hz 50,
     nice_increment 10) and the client.
   Counterbalanced: half the seconds with the served copy second (started, fed, ROS domain),
   half with it first. The figure is the pooled p99 of each condition; beside it, a bootstrap
   over segments of the ratio (5-95 %). `--aa`: no server in either copy, the design's own
   noise.
2. The in-process sim real-time factor (gr-bringup's Bringup, lockstep, 240 Hz mocap, 100 Hz
   control, x8 requested) served as `gr-bringup sim --foxglove` serves it (markers included, the
   taps in the sim's process, the server in its child: nodes/foxglove_link.py) with the client
   subscribed to every channel, against the same run without the server. Every run is a fresh
   process; ABBA-alternating pairs. This machine's CPU speed drifts by up to ±25 % over tens of
   seconds (a fixed Python loop, alone, takes 1.0-1.6 s), more than the effect, so the figure is
   the median over the pairs of served / base (each pair minutes apart at most), beside the
   ratio of the means. `--in-process`: the server in the sim's own process and executor instead
   (serve(in_process=True)), for comparison.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CLIENT_DIR = ROOT / 'tests' / 'foxglove_client'
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / 'tests'))

import bench_control  # noqa: E402
import benchlib  # noqa: E402

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', '78')
# θ flips every 25 ms (bench_control: 100 ms): 40 latency samples a second, so that a
# condition's p99 is not the few slowest of a few hundred; a flip still unanswered at the next
# one keeps its wait so far (a lower bound, counted as censored) instead of leaving the tail
FLIP_EVERY_S = 0.025
SEGMENT_S, SETTLE_S = 1.0, 0.3     # latency_lanes: each lane fed 1 s in turn, 0.7 s measured
PORT_RE = re.compile(r'ws://127\.0\.0\.1:(\d+)')


def node_client() -> str:
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        raise SystemExit('bench_foxglove: node/npm not installed (the client is the npm one)')
    if not (CLIENT_DIR / 'node_modules' / '.package-lock.json').exists():
        subprocess.run([npm, 'ci', '--no-audit', '--no-fund', '--loglevel=error'],
                       cwd=CLIENT_DIR, check=True)
    return node


def start_client(node: str, port: int, seconds: float) -> subprocess.Popen:
    plan = {'url': f'ws://127.0.0.1:{port}', 'subscribe': '*', 'duration_s': seconds}
    return subprocess.Popen([node, str(CLIENT_DIR / 'client.mjs'), json.dumps(plan)],
                            cwd=CLIENT_DIR, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)


def client_counts(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate(timeout=60)
    for line in out.splitlines():
        if '"summary"' in line:
            return json.loads(line)['counts']
    return {}


def lanes_latency(kind: str, seconds: float, st_path: str, node: str, aa: bool = False,
                  swap: bool = False) -> dict:
    """pose→cmd latency of two copies of the graph, one with the server and the client on every
    channel, fed in turns (latency_lanes.py). kind 'bringup': `gr-bringup hardware`
    (natnet_bridge, state, controller in one process, as the pip setup runs the real vehicle;
    Motive → cmd_vel) with and without `--foxglove` (taps and markers in that process, the
    server its child). kind 'processes': the state and controller processes (the launch file's
    graph; mocap/pose → cmd_vel) with and without a standalone foxglove_server process over
    DDS. aa: no server in either lane (the design's own noise: the ratio should be 1). swap:
    the served lane is the first one started, fed first, in the lower domain."""
    from latency_lanes import alternate, Lane
    domain = int(os.environ['ROS_DOMAIN_ID'])
    lanes, client, log = [], None, None
    try:
        for i, name in enumerate(('served', 'base') if swap else ('base', 'served')):
            lane = Lane(name, domain + i, kind, FLIP_EVERY_S)
            lanes.append(lane)
            served = name == 'served' and not aa
            if kind == 'bringup':
                cmd = [str(ROOT / '.bin' / 'gr-bringup'), 'hardware', '--spacetime', st_path,
                       '--namespace', 'bench', '--server-address', '127.0.0.1',
                       '--local-interface', '127.0.0.1', '--transport', 'unicast',
                       '--command-port', str(lane.natnet_port()),
                       # no lead: the 180° flips are not motions to extrapolate (bench_control)
                       '--controller', 'lead_s=0.0']
                out = lane.start('bringup', cmd + (['--foxglove', '--foxglove-port', '0']
                                                   if served else []))
                log = out if served else log
            else:
                ros = [sys.executable, '-m']
                lane.start('state', ros + ['gr_tracking_bridge.nodes.state', '--ros-args',
                                           '-r', '__ns:=/bench'])
                # as the hardware graph runs it (graph.py): a command on every fresh estimate
                lane.start('controller', ros + [
                    'gr_robot_control.nodes.controller', '--ros-args', '-r', '__ns:=/bench',
                    '-p', f'spacetime:={st_path}', '-p', 'state_timeout_s:=0.5',
                    '-p', 'trigger:=event', '-p', 'lead_s:=0.0'])
                if served:    # its defaults: max_rate_hz 50, nice_increment 10
                    log = lane.start('foxglove', ros + [
                        'gr_robot_control.nodes.foxglove_server', '--ros-args',
                        '-r', '__ns:=/bench', '-p', 'port:=0'])
        for lane in lanes:               # start-up, discovery, first commands: each alone
            lane.set_active(True)
            t_end = time.monotonic() + 60.0
            while not lane.tap.latencies and time.monotonic() < t_end:
                time.sleep(0.2)
            lane.set_active(False)
            if not lane.tap.latencies:
                raise RuntimeError(f'{kind} {lane.name}: no commands; logs: {lane.logs}')
        if not aa:
            client = start_client(node, _port(log), 1e6)      # until its SIGTERM
        for lane in lanes[::-1]:         # the server taps every topic, the client subscribes
            lane.set_active(True)
            time.sleep(4.0)
            lane.set_active(False)
        r = alternate(lanes, seconds, SEGMENT_S, SETTLE_S)
        if client is not None:
            client.terminate()
            r['served']['client_counts'] = client_counts(client)
            client = None
    finally:
        if client is not None:
            client.kill()
        for lane in lanes:
            lane.stop()
    return r


def _port(log: Path, timeout_s: float = 30.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = PORT_RE.search(log.read_text(errors='replace'))
        if m:
            return int(m.group(1))
        time.sleep(0.1)
    raise RuntimeError(f'foxglove_server did not start:\n{log.read_text()[-2000:]}')


def rtf_run(sim_seconds: float, st_path: str, served: bool, node: str,
            in_process: bool = False) -> dict:
    from gr_robot_control.cli.bringup import Bringup
    from gr_robot_control.core.graph import GraphOptions
    opts = GraphOptions(spacetime=st_path, real_time_factor=8.0, namespace='bench_rtf',
                        plant={'initial_x_m': 0.3, 'initial_yaw_rad': 1.2,
                               'initial_v_mps': 0.16, 'mocap_rate_hz': 240.0,
                               'imu_rate_hz': 0.0},
                        controller={'control_rate_hz': 100.0}, markers=served)
    b = Bringup(opts, parameter_services=False)   # the demo's fast in-process mode
    client = None
    try:
        nodes = b.start()
        plant = nodes['plant']
        # the same warm-up in both runs (discovery, first commands), then the measured window
        if served:
            from gr_robot_control.nodes.foxglove_server import serve
            server = serve(b, port=0, in_process=in_process)
            b.spin_until(None, 1.5)                      # discovery: every topic served
            client = start_client(node, server.port, 1e6)   # until we stop it
            b.spin_until(None, 2.0)                      # the client subscribes
        else:
            b.spin_until(None, 3.5)
        b.spin_until(lambda: nodes['controller'].commands > 0, 30.0)
        child = getattr(server, 'pid', None) if served else None
        load = os.getloadavg()[0]
        t0_sim, t0, cpu0 = plant.sim.t_s, time.perf_counter(), _own_cpu_s()
        main0 = time.thread_time()
        child0 = bench_control._cpu_s(child) if child else 0.0
        fwd0 = server.forwarded if served else 0     # (the child reports once a second)
        b.spin_until(lambda: plant.sim.t_s - t0_sim >= sim_seconds, 300.0)
        sim = plant.sim.t_s - t0_sim
        wall = time.perf_counter() - t0
        rtf = sim / wall
        # what the client got meanwhile (the link's cycles in a saturated control loop)
        viewer_rate = (server.forwarded - fwd0) / wall if served else 0.0
        cpu_per_sim_s = (_own_cpu_s() - cpu0) / sim
        main_cpu_per_sim_s = (time.thread_time() - main0) / sim
        child_cpu_per_sim_s = (bench_control._cpu_s(child) - child0) / sim if child else 0.0
        if child:
            time.sleep(1.2)     # the child's next counter report
        forwarded = server.forwarded if served else 0
        timeouts = plant.lockstep_timeouts
    finally:
        if client is not None:
            client.terminate()
            client.wait(timeout=10)
        b.shutdown()
    return {'rtf': rtf, 'forwarded': forwarded,
            'viewer_messages_per_s': viewer_rate,
            'cpu_per_sim_s': cpu_per_sim_s,
            'main_thread_cpu_per_sim_s': main_cpu_per_sim_s,
            'server_process_cpu_per_sim_s': child_cpu_per_sim_s,
            'lockstep_timeouts': timeouts, 'load_average_1min': load}


def rtf_in_child(sim_seconds: float, st_path: str, served: bool, in_process: bool) -> dict:
    """rtf_run in a fresh process of its own (this script, --rtf-child): no run inherits the
    previous one's contexts, threads or heap."""
    cmd = [sys.executable, str(Path(__file__).resolve()), '--rtf-child',
           'served' if served else 'base', '--st', st_path, '--seconds', str(sim_seconds)]
    if in_process:
        cmd.append('--in-process')
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    for line in out.stdout.splitlines():
        if line.startswith('{"rtf_child"'):
            return json.loads(line)['rtf_child']
    raise RuntimeError(f'rtf run failed ({out.returncode}):\n{out.stderr[-3000:]}')


def _own_cpu_s() -> float:
    """CPU time of this process, every thread (executor, DDS, the SDK's server threads)."""
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _mean(xs) -> float:
    xs = list(xs)
    return sum(xs) / len(xs) if xs else float('nan')


LATENCY_KINDS = ('bringup', 'processes')
GRAPHS = {'bringup': 'gr-bringup hardware (one process), --foxglove + 1 client on every topic',
          'processes': 'state + controller processes, a foxglove_server process + 1 client on '
                       'every topic'}


def merge_lanes(runs: list[dict]) -> dict:
    """One result per condition from several lanes_latency runs: segments, censored flips and
    client counts summed, CPU averaged."""
    out = {}
    for name in ('base', 'served'):
        rs = [r[name] for r in runs]
        cpu = {}
        for r in rs:
            for k, v in r['cpu_percent'].items():
                cpu.setdefault(k, []).append(v)
        counts = {}
        for r in rs:
            for k, v in r.get('client_counts', {}).items():
                counts[k] = counts.get(k, 0) + v
        out[name] = {'segments_s': [seg for r in rs for seg in r['segments_s']],
                     'censored': sum(r['censored'] for r in rs),
                     'cpu_percent': {k: sum(v) / len(v) for k, v in cpu.items()},
                     'client_counts': counts}
    return out


def summarize_latency(r: dict) -> dict:
    """Pooled percentiles per condition, and a bootstrap over segments (each lane's segments
    resampled with replacement, 2000 times) of the p99 ratio: its 5-95 % interval."""
    import random
    p = benchlib.percentile
    segs = {n: [[x * 1e3 for x in seg] for seg in r[n]['segments_s']] for n in r}
    pooled = {n: [x for seg in segs[n] for x in seg] for n in segs}
    g, e = pooled['served'], pooled['base']
    rng = random.Random(0)
    ratios = []
    for _ in range(2000):
        pick = {n: [x for _ in segs[n] for x in rng.choice(segs[n])] for n in segs}
        ratios.append(p(pick['served'], 99) / p(pick['base'], 99))
    ratios.sort()
    summary = {'p50_ms': [p(g, 50), p(e, 50)], 'p90_ms': [p(g, 90), p(e, 90)],
               'p99_ms': [p(g, 99), p(e, 99)], 'p99_ratio': p(g, 99) / p(e, 99),
               'p99_ratio_5_95': [ratios[100], ratios[1899]],
               'samples': [len(g), len(e)], 'segments': [len(segs['served']), len(segs['base'])],
               'censored': [r['served']['censored'], r['base']['censored']],
               'cpu_percent': {n: r[n]['cpu_percent'] for n in r},
               'client_messages': sum(v for k, v in r['served'].get('client_counts', {}).items()
                                      if not k.startswith('__'))}
    return {'summary': summary, 'latency_ms': segs}


def latency_figures(kind: str, lat: dict) -> list:
    s = lat['summary']
    cpu = s['cpu_percent']['served']
    server = cpu.get('bringup.child', cpu.get('foxglove', float('nan')))
    return [
        benchlib.figure(f'pose→cmd latency p50, {GRAPHS[kind]}', s['p50_ms'][0], 'ms',
                        baseline='the same graph, no server, fed in turns',
                        baseline_value=s['p50_ms'][1], samples=s['samples']),
        benchlib.figure(f'pose→cmd latency p99, {GRAPHS[kind]}', s['p99_ms'][0], 'ms',
                        baseline='the same graph, no server, fed in turns',
                        baseline_value=s['p99_ms'][1], goal='≤ 1.10 × baseline',
                        met=s['p99_ratio'] <= 1.10, samples=s['samples'],
                        ratio_bootstrap_5_95=s['p99_ratio_5_95'], censored=s['censored']),
        benchlib.figure(f'CPU of the Foxglove server process, {kind} graph at 240 Hz', server,
                        '% of one core'),
    ]


def main(argv=None) -> int:
    nan = float('nan')
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--rtf-only', action='store_true', help='skip the latency runs')
    ap.add_argument('--latency-only', action='store_true',
                    help='skip the RTF runs (prints the latency figures, writes no JSON)')
    ap.add_argument('--aa', action='store_true',
                    help="latency: no server in either lane (the design's noise floor); "
                         'implies --latency-only (no JSON)')
    ap.add_argument('--segment-s', type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument('--settle-s', type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument('--kinds', default='bringup,processes',
                    help='latency: the graphs measured (bringup, processes)')
    ap.add_argument('--in-process', action='store_true',
                    help='RTF runs with the server in the sim process (the old design)')
    ap.add_argument('--reps', type=int, default=None,
                    help='RTF: alternating pairs of runs (default 8)')
    ap.add_argument('--latency-seconds', type=float, default=120.0,
                    help='latency: seconds of alternating segments per graph kind (half each '
                         'condition; default 120)')
    ap.add_argument('--rtf-child', choices=['base', 'served'], help=argparse.SUPPRESS)
    ap.add_argument('--st', help=argparse.SUPPRESS)
    ap.add_argument('--seconds', type=float, default=15.0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.latency_only = a.latency_only or a.aa     # an A/A run is never written as the figures
    global LATENCY_KINDS, SEGMENT_S, SETTLE_S
    LATENCY_KINDS = tuple(k for k in a.kinds.split(',') if k)
    SEGMENT_S = a.segment_s or SEGMENT_S
    SETTLE_S = a.settle_s or SETTLE_S
    node = node_client()
    if a.rtf_child:
        r = rtf_run(a.seconds, a.st, a.rtf_child == 'served', node, in_process=a.in_process)
        print(json.dumps({'rtf_child': r}), flush=True)
        return 0
    from closed_loop_support import write_spacetime
    st_path = str(write_spacetime(Path(tempfile.mkdtemp()) / 'bench_st.yaml'))
    seconds = 10.0 if a.quick else 15.0
    rtf_reps = a.reps or (2 if a.quick else 8)
    rtf = {'base': [], 'served': []}
    extra = {'forwarded': []}
    latency = {}
    for kind in ([] if a.rtf_only else LATENCY_KINDS):
        # counterbalanced: half the time with the served copy started second, in the higher
        # domain, fed second; half with the roles of the two lanes swapped (A/A runs showed the
        # two lanes of the three-process graph ~10 % apart at p99 with no server in either)
        half = (40.0 if a.quick else a.latency_seconds) / 2
        runs = [lanes_latency(kind, half, st_path, node, a.aa, swap) for swap in (False, True)]
        latency[kind] = summarize_latency(merge_lanes(runs))
        print(f"latency {kind}: {json.dumps(latency[kind]['summary'])}", flush=True)
    if a.latency_only:
        return 0
    cps = {'base': [], 'served': []}
    main_cps = {'base': [], 'served': []}
    rtf_pairs = []
    for i in range(rtf_reps):
        pair = {}
        for served in ((False, True) if i % 2 == 0 else (True, False)):
            r = rtf_in_child(seconds, st_path, served, a.in_process)
            pair['served' if served else 'base'] = r['rtf']
            rtf['served' if served else 'base'].append(r['rtf'])
            cps['served' if served else 'base'].append(r['cpu_per_sim_s'])
            main_cps['served' if served else 'base'].append(r['main_thread_cpu_per_sim_s'])
            if served:
                extra['forwarded'].append(r['forwarded'])
                extra.setdefault('viewer_messages_per_s', []).append(r['viewer_messages_per_s'])
                extra.setdefault('server_process_cpu_s_per_sim_s', []).append(
                    r['server_process_cpu_per_sim_s'])
            extra.setdefault('lockstep_timeouts', []).append(r['lockstep_timeouts'])
            extra.setdefault('rtf_run_load_average_1min', []).append(
                {'served': served, 'load': r['load_average_1min'], 'rtf': r['rtf']})
            print(f"rtf run served={served}: x{r['rtf']:.3f} load {r['load_average_1min']:.2f}",
                  flush=True)
        rtf_pairs.append(pair)
    extra['cpu_s_per_sim_s'] = cps
    extra['main_thread_cpu_s_per_sim_s'] = main_cps
    extra['rtf_pairs'] = rtf_pairs
    pair_ratios = sorted(q['served'] / q['base'] for q in rtf_pairs)
    extra['rtf_pair_ratios'] = pair_ratios
    rtf_s, rtf_b = _mean(rtf['served']), _mean(rtf['base'])
    cps_s, cps_b = _mean(cps['served']), _mean(cps['base'])
    child_cps = _mean(extra.get('server_process_cpu_s_per_sim_s', []))
    where = 'in the sim process' if a.in_process else 'in its child process'
    pair_median = benchlib.percentile(pair_ratios, 50)
    rtf_figures = [
        benchlib.figure(f'in-process sim RTF, server {where} + 1 client on every topic: median '
                        f'over {len(pair_ratios)} ABBA pairs of served / base', pair_median,
                        'ratio', goal='≥ 0.90', met=pair_median >= 0.90,
                        pair_ratio_range=[pair_ratios[0], pair_ratios[-1]]),
        benchlib.figure(f'in-process sim RTF, server {where} + 1 client on every topic (mean)',
                        rtf_s, 'sim s / wall s', baseline='same runs, no server (mean)',
                        baseline_value=rtf_b),
        # CPU per sim second does not depend on the share of the machine the run gets: it is
        # the cost a loaded machine turns into a lower RTF
        benchlib.figure(f'sim process CPU per sim second, server {where} + 1 client',
                        cps_s, 'CPU s / sim s', baseline='same run, no server',
                        baseline_value=cps_b),
        benchlib.figure(f'sim main thread CPU per sim second, server {where} + 1 client',
                        _mean(main_cps['served']), 'CPU s / sim s', baseline='same run, no server',
                        baseline_value=_mean(main_cps['base'])),
        benchlib.figure('messages per wall second the client received during the RTF runs '
                        '(the sim saturating its core)',
                        _mean(extra.get('viewer_messages_per_s', [])), 'messages / s'),
        benchlib.figure('CPU per sim second of the sim and the server process together',
                        cps_s + child_cps, 'CPU s / sim s', baseline='same run, no server',
                        baseline_value=cps_b),
    ]
    if a.rtf_only:
        for f in rtf_figures:
            print(f"{f['metric']}: {f['value']:.4g} vs {f.get('baseline_value', nan):.4g} "
                  f"(ratio {f.get('ratio', float('nan')):.3f}) met={f.get('met')}")
        print(json.dumps({'rtf_runs': rtf, **extra}))
        return 0
    figures = []
    for kind, lat in latency.items():
        figures += latency_figures(kind, lat)
    figures += rtf_figures
    benchlib.write_result('foxglove', figures,
                          latency={k: {n: v for n, v in lat.items() if n != 'summary'}
                                   for k, lat in latency.items()},
                          rtf_runs=rtf, load_average=os.getloadavg(),
                          rtf_seconds_per_run=seconds, latency_segment_s=SEGMENT_S,
                          latency_settle_s=SETTLE_S, flip_every_s=FLIP_EVERY_S, **extra)
    for f in figures:
        print(f"{f['metric']}: {f['value']:.4g} vs {f.get('baseline_value', nan):.4g} "
              f"(ratio {f.get('ratio', float('nan')):.3f}) met={f.get('met')}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
