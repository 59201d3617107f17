"""The live view's cost: the control graph with the Foxglove server and one client subscribed to
every topic, against the same run without the server (goal: p99 latency and RTF within 10 %).

    python benchmarks/bench_foxglove.py [--quick]

1. pose→cmd latency, as bench_control measures it (mocap/pose at 240 Hz with θ flipping every
   100 ms; state and controller each in their own process, the controller as the hardware graph
   runs it: `trigger: event`, a command on every fresh estimate; latency of a flip = first
   cmd_vel with the new sign − publish time of the first flipped pose), with a foxglove_server
   process (its defaults: max_rate_hz 50, nice_increment 10) and a client (the npm
   @foxglove/ws-protocol client, node) subscribed to every channel, against the same graph
   without them. Runs alternate ABBA (base, served, served, base, ...) so a change in the
   machine's load, or a warm second run, hits both.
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


def latency_run(seconds: float, st_path: str, served: bool, node: str) -> dict:
    import rclpy
    from geometry_msgs.msg import TwistStamped
    procs = bench_control.Procs()
    procs.node('state', 'gr_tracking_bridge.nodes.state')
    # as the hardware graph runs it (graph.py): a command on every fresh estimate; no lead (the
    # 180° flips are not motions a prediction should extrapolate), as bench_control
    procs.node('controller', 'gr_robot_control.nodes.controller', '-p',
               f'spacetime:={st_path}', '-p', 'state_timeout_s:=0.5', '-p', 'trigger:=event',
               '-p', 'lead_s:=0.0')
    log = None
    if served:
        log = tempfile.NamedTemporaryFile('w+', suffix='.log', delete=False)
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        procs.procs['foxglove'] = subprocess.Popen(
            [sys.executable, '-m', 'gr_robot_control.nodes.foxglove_server', '--ros-args',
             '-r', '__ns:=/bench', '-p', 'port:=0'], env=env, stdout=log, stderr=log,
            start_new_session=True)
    rclpy.init()
    client = None
    try:
        src_node = rclpy.create_node('bench_source', namespace='/bench')
        src = bench_control.FlipSource(src_node, 'mocap/pose')
        tap = src.tap('graph', 'cmd_vel', TwistStamped, echo=False)
        bench_control._spin_source(src, 6.0, src_node)       # discovery and warm-up
        counts = {}
        if served:
            port = _port(Path(log.name))
            bench_control._spin_source(src, 2.0, src_node)   # the server subscribes
            client = start_client(node, port, seconds + 4.0)
            bench_control._spin_source(src, 2.0, src_node)
        else:
            bench_control._spin_source(src, 4.0, src_node)   # the same warm-up
        tap.latencies.clear()
        c0 = _cpu(procs, client)
        bench_control._spin_source(src, seconds, src_node)
        c1 = _cpu(procs, client)
        lat = list(tap.latencies)
        cpu = {n: 100.0 * (c1[n] - c0[n]) / seconds for n in c1 if n in c0}
        if client is not None:
            counts = client_counts(client)
        src_node.destroy_node()
    finally:
        rclpy.try_shutdown()
        procs.stop()
    return {'latency_s': lat, 'client_counts': counts, 'cpu_percent': cpu}


def _cpu(procs, client) -> dict:
    out = procs.cpu()
    if client is not None and client.poll() is None:
        out['client'] = bench_control._cpu_s(client.pid)
    return out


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


def main(argv=None) -> int:
    nan = float('nan')
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--rtf-only', action='store_true', help='skip the latency runs')
    ap.add_argument('--latency-only', action='store_true',
                    help='skip the RTF runs (prints the latency figures, writes no JSON)')
    ap.add_argument('--in-process', action='store_true',
                    help='RTF runs with the server in the sim process (the old design)')
    ap.add_argument('--reps', type=int, default=None,
                    help='alternating pairs (default 4 latency, 8 RTF)')
    ap.add_argument('--rtf-child', choices=['base', 'served'], help=argparse.SUPPRESS)
    ap.add_argument('--st', help=argparse.SUPPRESS)
    ap.add_argument('--seconds', type=float, default=15.0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    node = node_client()
    if a.rtf_child:
        r = rtf_run(a.seconds, a.st, a.rtf_child == 'served', node, in_process=a.in_process)
        print(json.dumps({'rtf_child': r}), flush=True)
        return 0
    from closed_loop_support import write_spacetime
    st_path = str(write_spacetime(Path(tempfile.mkdtemp()) / 'bench_st.yaml'))
    seconds = 10.0 if a.quick else 15.0
    reps = a.reps or (2 if a.quick else 4)
    rtf_reps = a.reps or (2 if a.quick else 8)
    lat = {'base': [], 'served': []}
    rtf = {'base': [], 'served': []}
    extra = {'client_counts': [], 'forwarded': [], 'cpu_percent': [], 'p99_pairs_ms': []}
    orders = [(False, True) if i % 2 == 0 else (True, False) for i in range(reps)]
    for order in ([] if a.rtf_only else orders):   # ABBA: neither condition always runs second
        pair = []
        for served in order:
            r = latency_run(seconds, st_path, served, node)
            lat['served' if served else 'base'] += r['latency_s']
            pair.append((served, benchlib.percentile([x * 1e3 for x in r['latency_s']], 99)))
            extra['cpu_percent'].append({'served': served, **r['cpu_percent']})
            if served:
                extra['client_counts'].append(r['client_counts'])
        extra['p99_pairs_ms'].append(pair)
    if a.latency_only:
        p = benchlib.percentile
        g, e = [x * 1e3 for x in lat['served']], [x * 1e3 for x in lat['base']]
        print(f'latency p50 {p(g, 50):.3f} vs {p(e, 50):.3f} ms, p99 {p(g, 99):.3f} vs '
              f'{p(e, 99):.3f} ms (ratio {p(g, 99) / p(e, 99):.3f}); pairs '
              f'{extra["p99_pairs_ms"]}; cpu {extra["cpu_percent"]}')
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
    p = benchlib.percentile
    g = [x * 1e3 for x in lat['served']]
    e = [x * 1e3 for x in lat['base']]
    p99, p99_base = p(g, 99), p(e, 99)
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
    figures = [
        benchlib.figure('pose→cmd latency p50 with foxglove_server + 1 client on every topic',
                        p(g, 50), 'ms', baseline='same graph, no server', baseline_value=p(e, 50),
                        samples=len(g)),
        benchlib.figure('pose→cmd latency p99 with foxglove_server + 1 client on every topic',
                        p99, 'ms', baseline='same graph, no server p99', baseline_value=p99_base,
                        goal='≤ 1.10 × baseline', met=p99 <= 1.10 * p99_base, samples=len(g)),
        *rtf_figures,
        benchlib.figure('CPU of the foxglove_server process (latency runs, 240 Hz graph)',
                        _mean([c['foxglove'] for c in extra['cpu_percent'] if 'foxglove' in c]),
                        '% of one core', baseline='the controller process, same runs',
                        baseline_value=_mean([c['controller'] for c in extra['cpu_percent']
                                              if c['served']])),
    ]
    benchlib.write_result('foxglove', figures, latency_ms={'served': g, 'base': e},
                          rtf_runs=rtf, load_average=os.getloadavg(),
                          seconds_per_run=seconds, alternating_pairs=reps, **extra)
    for f in figures:
        print(f"{f['metric']}: {f['value']:.4g} vs {f.get('baseline_value', nan):.4g} "
              f"(ratio {f.get('ratio', float('nan')):.3f}) met={f.get('met')}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
