"""`gr-analyze BAG... --out DIR`: recorded runs against the geodesics their spacetime predicts.

Writes DIR/report.json (measured, predicted, per-orbit arrays, comparison), per-run overlay and
residual figures, a precession-vs-1/ℓ and a Kepler figure across runs, and DIR/report.html.
Errors: one line `gr-analyze: error: ...` on stderr, exit code 1.
"""
from __future__ import annotations

import argparse
import sys


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-analyze', description=__doc__.splitlines()[0])
    ap.add_argument('bags', nargs='+', metavar='BAG', help='bag directories or .mcap files')
    ap.add_argument('--out', required=True, help='output directory for report and figures')
    ap.add_argument('--topic', default=None,
                    help='trajectory topic (default: state/odom, mocap/pose, sim/ground_truth)')
    ap.add_argument('--spacetime', default=None,
                    help='spacetime name or file instead of the one stored in the bag')
    ap.add_argument('--skip-s', type=float, default=None,
                    help='ignore the first seconds of each run [s] (default: automatic, from '
                         'where the vehicle first holds its programmed speed v(r) within 3 %%)')
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    from gr_recording.core.analysis import analyze_bags
    from gr_recording.core.bag.errors import BagError
    try:
        report = analyze_bags(args.bags, args.out, args.topic, args.spacetime, args.skip_s)
    except (BagError, ValueError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'gr-analyze: error: {msg}', file=sys.stderr)
        return 1
    for r in report['runs']:
        m, p, c = r['measured'], r['predicted'], r['comparison']

        def f(v, scale=1.0):
            return 'n/a' if v is None else f'{v * scale:.4g}'
        print(f'{r["label"]}: {m["n_orbits"]} orbits on {r["trajectory_topic"]}; precession '
              f'{f(m["precession_rad_per_orbit"])} rad (predicted '
              f'{f(p["precession_rad_per_orbit"])}, Δ {f(c["precession_rel_error"], 100)} %); '
              f'T {f(m["radial_period_s"])} s (predicted {f(p["radial_period_s"])}, '
              f'Δ {f(c["radial_period_rel_error"], 100)} %)')
    print(f'report: {args.out}/report.json, {report["html"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
