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
