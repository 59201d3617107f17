"""The live view's cost: the control graph with the Foxglove server and one client subscribed to
every topic, against the same run without the server (goal: p99 latency and RTF within 10 %).

    python benchmarks/bench_foxglove.py [--quick]

1. pose→cmd latency of two graphs (`--kinds`), each against a copy of itself without the
   server, fed in turns (benchmarks/latency_lanes.py: both copies run at once in two ROS
   domains, the pose stream goes to one at a time, 1 s each, the last 0.7 s measured; the copy
   not fed idles). Poses at 240 Hz with θ flipping every 12.5 ms; the latency of a flip = first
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
   subscribed to every channel, against the same sim without the server. This machine's CPU
   speed drifts by up to ±25 % over tens of seconds, more than the effect, so both sims run at
   once and take turns (benchmarks/rtf_lanes.py): the one not measured is stopped (SIGSTOP,
   its whole process group), each runs 1.5 s in turn and the last 1.2 s is measured.
   Counterbalanced as the latency is. The figure is the pooled served / base RTF, with a
   bootstrap over windows (5-95 %). `--in-process`: the server in the sim's own process and
   executor instead (serve(in_process=True)), for comparison.
"""
from __future__ import annotations

import argparse
import contextlib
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

import benchlib  # noqa: E402

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', '78')
# θ flips every 12.5 ms, 3 poses at 240 Hz (bench_control: 100 ms): 80 latency samples a second,
# so that a condition's p99 is not the few slowest of a few hundred (at 25 ms the p99 ratio's
# bootstrap interval was ±12-17 % wide in 120 s, at 12.5 ms ±7 % for gr-bringup); a flip still
# unanswered at the next one keeps its wait so far (a lower bound, counted as censored)
FLIP_EVERY_S = 0.0125
SEGMENT_S, SETTLE_S = 1.0, 0.3     # latency_lanes: each lane fed 1 s in turn, 0.7 s measured
RTF_WINDOW_S, RTF_SETTLE_S = 1.5, 0.3   # rtf_lanes: each sim runs 1.5 s in turn, 1.2 s measured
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
                        'gr_live_view.nodes.foxglove_server', '--ros-args',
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


@contextlib.contextmanager
def _rtf_graph(st_path: str, served: bool, node: str, in_process: bool = False):
    """The RTF runs' sim (Bringup, lockstep, x8 asked), warmed up the same way served or not,
    commanding: yields (bringup, plant, server or None)."""
    from gr_bringup.cli.bringup import Bringup
    from gr_bringup.core.graph import GraphOptions
    opts = GraphOptions(spacetime=st_path, real_time_factor=8.0, namespace='bench_rtf',
                        plant={'initial_x_m': 0.3, 'initial_yaw_rad': 1.2,
                               'initial_v_mps': 0.16, 'mocap_rate_hz': 240.0,
                               'imu_rate_hz': 0.0},
                        controller={'control_rate_hz': 100.0}, markers=served)
    b = Bringup(opts, parameter_services=False)   # the demo's fast in-process mode
    client = server = None
    try:
        nodes = b.start()
        # the same warm-up in both runs (discovery, first commands), then the measured window
        if served:
            from gr_live_view.nodes.hosting import serve
            server = serve(b, port=0, in_process=in_process)
            b.spin_until(None, 1.5)                      # discovery: every topic served
            client = start_client(node, server.port, 1e6)   # until we stop it
            b.spin_until(None, 2.0)                      # the client subscribes
        else:
            b.spin_until(None, 3.5)
        b.spin_until(lambda: nodes['controller'].commands > 0, 30.0)
        yield b, nodes['plant'], server
    finally:
        if client is not None:
            client.terminate()
            client.wait(timeout=10)
        b.shutdown()


def rtf_lane(st_path: str, served: bool, node: str, in_process: bool = False) -> None:
    """A lane of rtf_lanes.py: the RTF runs' sim until SIGINT, printing `ready` once it
    commands, then its progress every SAMPLE_PERIOD_S, and a summary at the end. The samples
    are taken by the control loop between two callbacks (Bringup.add_pump): a thread of its own
    would wait for the GIL of a saturated loop for ~0.35 s instead of 0.05."""
    import threading
    from rtf_lanes import die_with_parent, SAMPLE_PERIOD_S
    die_with_parent()
    with _rtf_graph(st_path, served, node, in_process) as (b, plant, server):
        b.handle_signals()
        stat = f'/proc/self/task/{threading.main_thread().native_id}/schedstat'
        due = [0.0]

        def sample() -> None:
            now = time.monotonic()
            if now < due[0]:
                return
            due[0] = now + SAMPLE_PERIOD_S
            with open(stat) as f:
                ns = int(f.read().split()[0])
            fwd = server.forwarded if server is not None else 0   # (reported each 1 s)
            os.write(1, f's {now:.6f} {plant.sim.t_s:.6f} {ns} {fwd}\n'.encode())
        b.add_pump(sample, SAMPLE_PERIOD_S)
        print('ready', flush=True)
        b.spin_until(None, None)
        if server is not None:
            time.sleep(1.2)     # the server child's next counter report
        print(json.dumps({'rtf_lane': {
            'forwarded': server.forwarded if server is not None else 0,
            'lockstep_timeouts': plant.lockstep_timeouts, 'sim_s': plant.sim.t_s}}),
            flush=True)


def lanes_rtf(half_s: float, st_path: str, in_process: bool) -> dict:
    """The sim's RTF served and not, two sims run in turns (rtf_lanes.py), counterbalanced:
    half the seconds with the served sim second (started, run, ROS domain), half first."""
    import rtf_lanes
    d0 = int(os.environ.get('ROS_DOMAIN_ID', '78'))
    me = str(Path(__file__).resolve())
    runs = []
    for names in (('base', 'served'), ('served', 'base')):
        cmds = {n: [sys.executable, me, '--rtf-lane', n, '--st', st_path]
                + (['--in-process'] if in_process else []) for n in names}
        runs.append(rtf_lanes.run(cmds, {n: d0 + i for i, n in enumerate(names)}, half_s,
                                  RTF_WINDOW_S, RTF_SETTLE_S))
    ws = {n: [w for r in runs for w in r[n]['windows']] for n in ('base', 'served')}
    summary = rtf_lanes.summarize(ws)
    summary['forwarded_per_s'] = _mean(r['served']['forwarded_per_s'] for r in runs)
    # (a stop can cost the plant one on resume: its wait for a command is on the wall clock)
    summary['lockstep_timeouts'] = {n: [r[n]['summary'].get('lockstep_timeouts') for r in runs]
                                    for n in ws}
    return {'summary': summary, 'windows': ws}


def rtf_lane_figures(s: dict, in_process: bool) -> list:
    where = 'in the sim process' if in_process else 'in its child process'
    cpu = s['served']['cpu_percent']
    return [
        benchlib.figure(f'in-process sim RTF, server {where} + 1 client on every topic, '
                        'served / base (two sims in turns, pooled)', s['ratio'], 'ratio',
                        goal='≥ 0.90', met=s['ratio'] >= 0.90,
                        ratio_bootstrap_5_95=s['ratio_5_95'],
                        windows=[s['served']['windows'], s['base']['windows']]),
        benchlib.figure(f'in-process sim RTF, server {where} + 1 client on every topic',
                        s['served']['rtf'], 'sim s / wall s',
                        baseline='the same sim, no server, run in turns',
                        baseline_value=s['base']['rtf']),
        # CPU per sim second: the cost a loaded machine turns into a lower RTF
        benchlib.figure(f'sim main thread CPU per sim second, server {where} + 1 client',
                        s['served']['main_cpu_s_per_sim_s'], 'CPU s / sim s',
                        baseline='the same sim, no server',
                        baseline_value=s['base']['main_cpu_s_per_sim_s']),
        benchlib.figure('sim process CPU while it runs, server + 1 client', cpu['sim'],
                        '% of one core', baseline='the same sim, no server',
                        baseline_value=s['base']['cpu_percent']['sim']),
        benchlib.figure('CPU of the server child and of the client while the sim saturates '
                        'its core', cpu.get('server', float('nan')) + cpu.get('client', 0.0),
                        '% of one core', server=cpu.get('server'), client=cpu.get('client')),
        benchlib.figure('messages per second the server forwarded to the client while the sim '
                        'saturates its core', s['forwarded_per_s'], 'messages / s'),
    ]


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
    ap.add_argument('--flip-every-s', type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument('--kinds', default='bringup,processes',
                    help='latency: the graphs measured (bringup, processes)')
    ap.add_argument('--in-process', action='store_true',
                    help='RTF runs with the server in the sim process (the old design)')
    ap.add_argument('--rtf-seconds', type=float, default=180.0,
                    help='RTF: seconds of alternating windows (half each condition; default '
                         '180)')
    ap.add_argument('--latency-seconds', type=float, default=180.0,
                    help='latency: seconds of alternating segments per graph kind (half each '
                         'condition; default 180)')
    ap.add_argument('--rtf-lane', choices=['base', 'served'], help=argparse.SUPPRESS)
    ap.add_argument('--st', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.latency_only = a.latency_only or a.aa     # an A/A run is never written as the figures
    global LATENCY_KINDS, SEGMENT_S, SETTLE_S, FLIP_EVERY_S
    LATENCY_KINDS = tuple(k for k in a.kinds.split(',') if k)
    SEGMENT_S = a.segment_s or SEGMENT_S
    SETTLE_S = a.settle_s or SETTLE_S
    FLIP_EVERY_S = a.flip_every_s or FLIP_EVERY_S
    node = node_client()
    if a.rtf_lane:
        rtf_lane(a.st, a.rtf_lane == 'served', node, in_process=a.in_process)
        return 0
    from closed_loop_support import write_spacetime
    st_path = str(write_spacetime(Path(tempfile.mkdtemp()) / 'bench_st.yaml'))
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
    rtf = lanes_rtf((40.0 if a.quick else a.rtf_seconds) / 2, st_path, a.in_process)
    print(f"rtf: {json.dumps(rtf['summary'])}", flush=True)
    rtf_figures = rtf_lane_figures(rtf['summary'], a.in_process)
    if a.rtf_only:
        for f in rtf_figures:
            print(f"{f['metric']}: {f['value']:.4g} vs {f.get('baseline_value', nan):.4g} "
                  f"(ratio {f.get('ratio', float('nan')):.3f}) met={f.get('met')}")
        return 0
    figures = []
    for kind, lat in latency.items():
        figures += latency_figures(kind, lat)
    figures += rtf_figures
    benchlib.write_result('foxglove', figures,
                          latency={k: {n: v for n, v in lat.items() if n != 'summary'}
                                   for k, lat in latency.items()},
                          rtf={k: v for k, v in rtf.items() if k != 'summary'},
                          load_average=os.getloadavg(), rtf_window_s=RTF_WINDOW_S,
                          rtf_settle_s=RTF_SETTLE_S, latency_segment_s=SEGMENT_S,
                          latency_settle_s=SETTLE_S, flip_every_s=FLIP_EVERY_S)
    for f in figures:
        print(f"{f['metric']}: {f['value']:.4g} vs {f.get('baseline_value', nan):.4g} "
              f"(ratio {f.get('ratio', float('nan')):.3f}) met={f.get('met')}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
