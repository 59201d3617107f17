"""Pool several runs of bench_foxglove.py: each condition's latency samples and RTF windows of all
the runs together, the same figures and bootstrap intervals as one run gives.

    python benchmarks/pool_foxglove.py benchmarks/results/foxglove.json \
        benchmarks/results/foxglove_runs/*.json.gz

One run's p99 interval is ±5-9 % wide on this machine; three runs' pooled, ±4 %. The files are
the JSON bench_foxglove.py writes (`.json`, or gzipped `.json.gz`).
"""
from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path
import sys

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_foxglove  # noqa: E402
import rtf_lanes  # noqa: E402


def load(path: str) -> dict:
    opener = gzip.open if path.endswith('.gz') else open
    with opener(path, 'rt') as f:
        return json.load(f)['details']


def pooled(runs: list[dict]) -> dict:
    out = {}
    for kind in bench_foxglove.LATENCY_KINDS:
        lat = [r['latency'][kind]['latency_ms'] for r in runs if kind in r.get('latency', {})]
        if not lat:
            continue
        # summarize_latency's input: segments in seconds per condition
        r = {n: {'segments_s': [[x * 1e-3 for x in seg] for one in lat for seg in one[n]],
                 'censored': 0, 'cpu_percent': {}, 'client_counts': {}}
             for n in ('served', 'base')}
        out[kind] = bench_foxglove.summarize_latency(r)['summary']
    ws = {n: [w for r in runs if 'rtf' in r for w in r['rtf']['windows'][n]]
          for n in ('served', 'base')}
    if ws['served'] and ws['base']:
        s = rtf_lanes.summarize(ws)
        out['rtf'] = {'ratio': s['ratio'], 'ratio_5_95': s['ratio_5_95'],
                      'windows': [s['served']['windows'], s['base']['windows']],
                      'main_cpu_ratio': s['served']['main_cpu_s_per_sim_s']
                      / s['base']['main_cpu_s_per_sim_s']}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('files', nargs='+', help='bench_foxglove JSON results (.json, .json.gz)')
    a = ap.parse_args(argv)
    out = pooled([load(f) for f in a.files])
    for kind in bench_foxglove.LATENCY_KINDS:
        if kind in out:
            s = out[kind]
            lo, hi = s['p99_ratio_5_95']
            print(f"latency {kind}: p99 {s['p99_ms'][0]:.3f} / {s['p99_ms'][1]:.3f} ms = "
                  f"{s['p99_ratio']:.3f} (5-95 % {lo:.3f}-{hi:.3f}), p50 ratio "
                  f"{s['p50_ms'][0] / s['p50_ms'][1]:.3f}, samples {s['samples']}")
    if 'rtf' in out:
        s = out['rtf']
        lo, hi = s['ratio_5_95']
        print(f"rtf: served / base {s['ratio']:.3f} (5-95 % {lo:.3f}-{hi:.3f}), windows "
              f"{s['windows']}, main thread CPU per sim s ratio {s['main_cpu_ratio']:.3f}")
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
