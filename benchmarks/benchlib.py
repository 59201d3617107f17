"""Helpers shared by the benchmark scripts: timing, machine facts, the result JSON."""
from __future__ import annotations

import json
import os
from pathlib import Path
import platform
import statistics
import time
from typing import Callable

RESULTS = Path(__file__).resolve().parent / 'results'


def machine() -> dict:
    return {'python': platform.python_version(), 'platform': platform.platform(),
            'cpus': os.cpu_count(), 'processor': platform.processor() or platform.machine()}


def best_of(fn: Callable[[], object], repeat: int = 5) -> tuple[float, list[float]]:
    """Minimum and all wall times (s) of `repeat` calls of fn()."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), times


def figure(metric: str, value: float, unit: str, baseline: str | None = None,
           baseline_value: float | None = None, ratio: float | None = None,
           ratio_meaning: str | None = None, goal: str | None = None,
           met: bool | None = None, **extra) -> dict:
    f = {'metric': metric, 'value': value, 'unit': unit}
    if baseline is not None:
        f.update(baseline=baseline, baseline_value=baseline_value)
        if ratio is None and baseline_value not in (None, 0) and value is not None:
            ratio = value / baseline_value
        f['ratio'] = ratio
        if ratio_meaning:
            f['ratio_meaning'] = ratio_meaning
    if goal is not None:
        f['goal'] = goal
        f['met'] = met
    f.update(extra)
    return f


def write_result(name: str, figures: list[dict], **details) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f'{name}.json'
    data = {'name': name, 'date': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'machine': machine(),
            'figures': figures, 'details': details}
    tmp = out.with_suffix('.json.tmp')
    tmp.write_text(json.dumps(data, indent=2, default=float) + '\n')
    os.replace(tmp, out)
    print(json.dumps({'name': name, 'figures': figures}, indent=1, default=float))
    return out


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    if not s:
        return float('nan')
    k = (len(s) - 1) * q / 100.0
    lo, hi = int(k), min(int(k) + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


median = statistics.median


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used so far (/proc/PID/stat)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def children(pid: int) -> list[int]:
    """The pids of a process's children (those of its main thread; /proc/PID/task/PID/children),
    [] once it is gone."""
    try:
        return [int(k) for k in Path(f'/proc/{pid}/task/{pid}/children').read_text().split()]
    except (OSError, ValueError):
        return []


def turns(items: list, n: int) -> list:
    """n turns of two (or more) items, A B B A A B ...: neither always follows the other."""
    order = []
    for i in range(n // 2):
        order += items if i % 2 == 0 else items[::-1]
    return order


def udp_loopback_latency(n: int, payload: bytes = b'', period_s: float = 0.005) -> list[float]:
    """One-way latency [s] of n datagrams (payload + an 8-byte send time) between two sockets
    on 127.0.0.1, one every period_s: the floor under any UDP protocol on this machine."""
    import socket
    import threading
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(('127.0.0.1', 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(('127.0.0.1', 0))
    lat = []

    def receive():
        for _ in range(n):
            data, _ = rx.recvfrom(65536)
            lat.append(time.perf_counter_ns() - int.from_bytes(data[-8:], 'little'))
    t = threading.Thread(target=receive)
    t.start()
    for _ in range(n):
        tx.sendto(payload + time.perf_counter_ns().to_bytes(8, 'little'), rx.getsockname())
        time.sleep(period_s)
    t.join(10.0)
    rx.close()
    tx.close()
    return [x * 1e-9 for x in lat]
