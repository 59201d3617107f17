"""Run every benchmarks/bench_*.py and write benchmarks/results/SUMMARY.md.

Contract for a benchmark script `benchmarks/bench_<name>.py`:
- runnable as `python benchmarks/bench_<name>.py [--quick]`, exit code 0 on success;
- writes `benchmarks/results/<name>.json` (use `benchlib.write_result`), whose `figures` list holds
  one entry per measured figure: `metric`, `value`, `unit`, and, where it has one, the baseline
  measured in the same run: `baseline` (what it is), `baseline_value`, `ratio` (value/baseline or
  as the entry's `ratio_meaning` says), plus the `goal` and whether it is `met`.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
import subprocess
import sys
import time

HERE = Path(__file__).resolve().parent
RESULTS = HERE / 'results'


def _fmt(x):
    if isinstance(x, float):
        return f'{x:.4g}'
    return '' if x is None else str(x)


def write_summary() -> Path:
    rows = []
    for path in sorted(RESULTS.glob('*.json')):
        try:
            data = json.loads(path.read_text())
        except ValueError:
            continue
        for f in data.get('figures', []):
            rows.append((data.get('name', path.stem), f))
    lines = ['# Benchmark summary', '',
             'Every figure beside its baseline measured in the same run '
             "(machine: see each JSON's `machine`).", '',
             '| benchmark | metric | value | unit | baseline | baseline value | ratio | goal '
             '| met |',
             '|---|---|---|---|---|---|---|---|---|']
    for name, f in rows:
        met = f.get('met')
        lines.append('| ' + ' | '.join([
            name, f.get('metric', ''), _fmt(f.get('value')), f.get('unit', ''),
            f.get('baseline', ''), _fmt(f.get('baseline_value')), _fmt(f.get('ratio')),
            f.get('goal', '') + (f' (not met: {f["why_not"]})' if f.get('why_not') else ''),
            '' if met is None else ('yes' if met else 'NO')]) + ' |')
    out = RESULTS / 'SUMMARY.md'
    out.write_text('\n'.join(lines) + '\n')
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('names', nargs='*', help='only these benchmarks (bench_<name>.py)')
    ap.add_argument('--quick', action='store_true', help='shorter runs, for a smoke check')
    ap.add_argument('--summary-only', action='store_true',
                    help='only rewrite SUMMARY.md from the JSON results present')
    args = ap.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.summary_only:
        print(write_summary().read_text())
        return 0
    scripts = sorted(HERE.glob('bench_*.py'))
    if args.names:
        scripts = [s for s in scripts if s.stem[len('bench_'):] in args.names]
    failed = []
    for script in scripts:
        t0 = time.monotonic()
        print(f'== {script.stem}', flush=True)
        cmd = [sys.executable, str(script)] + (['--quick'] if args.quick else [])
        rc = subprocess.call(cmd, cwd=HERE.parent)
        print(f'   {script.stem}: exit {rc} in {time.monotonic() - t0:.1f} s', flush=True)
        if rc != 0:
            failed.append(script.stem)
    summary = write_summary()
    print(summary.read_text())
    if failed:
        print('failed: ' + ', '.join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
