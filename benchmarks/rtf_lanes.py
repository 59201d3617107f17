"""Two sim processes run in turns, each stopped while the other runs: a paired RTF design.

The in-process sim real-time factor is a saturated core's speed, and this machine's speed drifts
by ±25 % over tens of seconds (a fixed Python loop, alone, takes 1.0-1.6 s). Fresh runs of one
condition after the other, even in ABBA pairs, then scatter by more than the 10 % a goal asks to
resolve: the served / base ratio of single pairs ranged 0.87-1.04 within one run of the
benchmark, and its median over 8 pairs went from 0.95 to 0.76 between runs an hour apart.

Here both conditions run as long-lived processes at once, each in its own ROS domain, each in a
process group of its own (the sim, and for the served one its server child and the client).
The group not measured is stopped (SIGSTOP): it takes no CPU, so the other runs as if alone.
The two are switched every `window_s` (A B B A A B ...), and the first `settle_s` after a group
resumes is not measured. So both conditions see the same machine within seconds of each other.

A lane's child (bench_foxglove.py --rtf-lane) prints `ready` once its graph runs, then, from
its control loop, every SAMPLE_PERIOD_S a line `s <monotonic s> <sim s> <main thread CPU ns>
<messages forwarded>` (the server child's count, reported once a second). A window's speed is
the sim time between its first and last sample over the monotonic time between them.

Stopping a process at any instant is what a debugger or an overloaded machine does too. It can
cost a lockstep timeout on resume (the plant's wait for a command is timed on the wall clock):
counted, and equal in both lanes.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import benchlib  # noqa: E402

SAMPLE_PERIOD_S = 0.05
PARENT_ENV = 'GR_RTF_LANE_PARENT'


def die_with_parent() -> None:
    """In a lane's sim, first thing: SIGKILL when the process that started it dies, however
    it dies (a stopped lane would otherwise stay, and the other spin on). The group's other
    members, the server child and the client, then get SIGHUP and SIGCONT from the kernel (an
    orphaned process group with stopped members)."""
    import ctypes
    parent = os.environ.get(PARENT_ENV)
    if parent is None:
        return
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    if os.getppid() != int(parent):
        os._exit(1)             # it died before the prctl


class SimLane:
    """One condition's sim, a process group of its own, stopped unless measured."""

    def __init__(self, name: str, domain_id: int, cmd: list[str]):
        self.name = name
        self.out = Path(tempfile.NamedTemporaryFile('w+', suffix=f'.rtf.{name}.log',
                                                    delete=False).name)
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED='1',
                   **{PARENT_ENV: str(os.getpid())})
        with open(self.out, 'w') as f:
            self.proc = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                                         start_new_session=True)
        # measured windows: from, to (monotonic s), CPU s of the group's processes meanwhile
        self.windows: list[dict] = []

    def ready(self) -> bool:
        if self.proc.poll() is not None:
            raise RuntimeError(f'rtf lane {self.name} ended ({self.proc.returncode}):\n'
                               f'{self.out.read_text(errors="replace")[-3000:]}')
        return any(line == 'ready' for line in self.out.read_text(errors='replace').split('\n'))

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def cpu_s(self) -> dict:
        """CPU s so far of the sim process and of its children by kind: `server` (the
        foxglove_server child, python), `client` (node)."""
        out = {'sim': benchlib.process_cpu_s(self.proc.pid)}
        for kid in benchlib.children(self.proc.pid):
            try:
                comm = Path(f'/proc/{kid}/comm').read_text().strip()
                cpu = benchlib.process_cpu_s(kid)
            except (OSError, ValueError):
                continue
            kind = 'client' if comm.startswith('node') else 'server'
            out[kind] = out.get(kind, 0.0) + cpu
        return out

    def stop(self, timeout_s: float = 20.0) -> str:
        """Resume, then SIGINT (the sim's clean stop), SIGKILL to the group if it lingers;
        returns what the child printed."""
        self.signal(signal.SIGCONT)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(timeout=5.0)
        self.signal(signal.SIGKILL)     # anything of the group left (the client, the server)
        text = self.out.read_text(errors='replace')
        self.out.unlink(missing_ok=True)
        return text


def samples(text: str) -> list[tuple[float, float, int, int]]:
    out = []
    for line in text.split('\n'):
        if line.startswith('s '):
            try:
                _, mono, sim, ns, fwd = line.split()
                out.append((float(mono), float(sim), int(ns), int(fwd)))
            except ValueError:
                continue        # a line cut by the kill
    return out


def window_rates(text: str, windows: list[dict]) -> list[dict]:
    """Per measured window: sim s, wall s, main thread CPU s (from the first and the last
    sample inside it) and the CPU s of the group's processes over the window."""
    ss = samples(text)
    out = []
    for w in windows:
        inside = [s for s in ss if w['t0'] <= s[0] <= w['t1']]
        if len(inside) < 2:
            continue
        a, b = inside[0], inside[-1]
        if b[1] > a[1]:
            out.append({'sim_s': b[1] - a[1], 'wall_s': b[0] - a[0],
                        'main_cpu_s': (b[2] - a[2]) * 1e-9, 'cpu_s': w['cpu_s'],
                        'span_s': w['t1'] - w['t0']})
    return out


def alternate(lanes: list[SimLane], seconds: float, window_s: float, settle_s: float) -> None:
    """Run the lanes in turns (A B B A ...) for `seconds` in all, the other stopped."""
    for lane in lanes:
        lane.signal(signal.SIGSTOP)
    for lane in benchlib.turns(lanes, max(2, int(round(seconds / window_s)))):
        lane.signal(signal.SIGCONT)
        t_on = time.monotonic()
        time.sleep(settle_s)
        t0, c0 = time.monotonic(), lane.cpu_s()
        time.sleep(window_s - settle_s)
        lane.signal(signal.SIGSTOP)
        t1, c1 = time.monotonic(), lane.cpu_s()
        lane.windows.append({'t_on': t_on, 't0': t0, 't1': t1,
                             'cpu_s': {k: c1[k] - c0[k] for k in c1 if k in c0}})


def run(cmds: dict[str, list[str]], domains: dict[str, int], seconds: float,
        window_s: float, settle_s: float, ready_timeout_s: float = 90.0) -> dict:
    """Start a lane per condition, wait until each runs, alternate, stop: per condition its
    windows' figures and what its child printed last (its summary line)."""
    lanes, texts = [], {}
    term = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _exit_on_term)     # `timeout`, CI: stop the lanes first
    try:
        for name, cmd in cmds.items():
            lanes.append(SimLane(name, domains[name], cmd))
        deadline = time.monotonic() + ready_timeout_s
        while not all(lane.ready() for lane in lanes):
            if time.monotonic() > deadline:
                raise RuntimeError('rtf lanes: not ready in time')
            time.sleep(0.2)
        alternate(lanes, seconds, window_s, settle_s)
        for lane in lanes:
            lane.ready()          # raises if the lane's sim ended meanwhile
    finally:
        for lane in lanes:
            try:
                texts[lane.name] = lane.stop()
            except Exception as exc:  # noqa: B902 - the other lane is stopped all the same
                texts[lane.name] = f'stop failed: {exc!r}'
        signal.signal(signal.SIGTERM, term)
    out = {}
    for lane in lanes:
        ws = window_rates(texts[lane.name], lane.windows)
        if len(ws) < 0.9 * len(lane.windows):
            raise RuntimeError(f'rtf lane {lane.name}: {len(lane.windows) - len(ws)} of '
                               f'{len(lane.windows)} windows without progress:\n'
                               f'{texts[lane.name][-3000:]}')
        out[lane.name] = {'windows': ws,
                          'forwarded_per_s': forwarded_rate(texts[lane.name], lane.windows),
                          'summary': lane_summary(texts[lane.name])}
    return out


def _exit_on_term(signum, _frame) -> None:
    raise SystemExit(128 + signum)


def lane_summary(text: str) -> dict:
    """The lane's last line, `{"rtf_lane": {...}}` (forwarded, lockstep_timeouts, sim_s)."""
    import json
    for line in reversed(text.splitlines()):
        if line.startswith('{"rtf_lane"'):
            return json.loads(line)['rtf_lane']
    return {}


def forwarded_rate(text: str, windows: list[dict]) -> float:
    """Messages a second the server forwarded while the lane ran (its count is reported once
    a second, so over the whole alternation, not per window)."""
    ss = [s for s in samples(text)
          if windows and windows[0]['t_on'] <= s[0] <= windows[-1]['t1']]
    running = sum(w['t1'] - w['t_on'] for w in windows)
    return (ss[-1][3] - ss[0][3]) / running if len(ss) > 1 and running > 0 else 0.0


def pooled(ws: list[dict]) -> dict:
    sim = sum(w['sim_s'] for w in ws)
    wall = sum(w['wall_s'] for w in ws)
    cpu = sum(w['main_cpu_s'] for w in ws)
    nan = float('nan')
    procs = {}
    for w in ws:
        for k, v in w['cpu_s'].items():
            procs[k] = procs.get(k, 0.0) + v
    span = sum(w['span_s'] for w in ws)
    return {'rtf': sim / wall if wall else nan,
            'main_cpu_s_per_sim_s': cpu / sim if sim else nan,
            'cpu_percent': {k: 100.0 * v / span for k, v in procs.items()} if span else {},
            'windows': len(ws), 'wall_s': wall, 'sim_s': sim}


def summarize(ws: dict[str, list[dict]]) -> dict:
    """Per condition ('served', 'base') its pooled figures; the RTF ratio served / base and
    its bootstrap interval."""
    out = {n: pooled(ws[n]) for n in ('served', 'base')}
    out['ratio'] = out['served']['rtf'] / out['base']['rtf']
    out['ratio_5_95'] = bootstrap_ratio(ws['served'], ws['base'])
    return out


def bootstrap_ratio(served: list[dict], base: list[dict], n: int = 2000, seed: int = 0):
    """5-95 % interval of pooled(served).rtf / pooled(base).rtf, windows resampled."""
    import random
    rng = random.Random(seed)
    rs = []
    for _ in range(n):
        a = pooled([rng.choice(served) for _ in served])['rtf']
        b = pooled([rng.choice(base) for _ in base])['rtf']
        rs.append(a / b)
    rs.sort()
    return [rs[int(0.05 * n)], rs[int(0.95 * n) - 1]]


if __name__ == '__main__':
    sys.exit('rtf_lanes: used by bench_foxglove.py')
