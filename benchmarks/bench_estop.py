"""The operator's e-stop: how often each command stops a moving robot (issue 22).

    python benchmarks/bench_estop.py [--quick] [--tries N]

Each try is a new process against a moving robot, as an operator's command is
(tests/estop_oneshot.py): `gr-estop` (the recommended command) and, interleaved with it, the
old recommendation `ros2 topic pub --once -w 1 /gr/estop std_msgs/msg/Bool "{data: true}"`
(exactly what ros2cli does), half as often, plus its best-effort variant. One host, loopback.
Writes benchmarks/results/estop.json: each command's stop rate (the old one-shot is the
baseline) and the time from the process start to the zero command.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import tempfile

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / 'tests'))

import benchlib  # noqa: E402
import estop_oneshot  # noqa: E402
from ros_harness import DomainLease, InProcessGraph  # noqa: E402

OLD = 'ros2 topic pub --once -w 1'
OLD_BE = 'ros2 topic pub --once -w 1 --qos-reliability best_effort'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='20 tries of gr-estop')
    ap.add_argument('--tries', type=int, default=200, help='tries of gr-estop (default 200)')
    args = ap.parse_args(argv)
    n = 20 if args.quick else args.tries
    plan = []
    for i, cmd in enumerate(estop_oneshot.interleaved(n, n // 2)):
        plan.append(cmd)
        if cmd == OLD and i % 4 == 1:
            plan.append(OLD_BE)
    lease = DomainLease()
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    graph = InProcessGraph(lease.domain_id)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = estop_oneshot.run(graph, lease.domain_id, Path(tmp), plan)
    finally:
        graph.shutdown()
        lease.release()
    new, old = out['gr-estop'], out[OLD]
    figures = [benchlib.figure('gr-estop stop rate', new.rate, 'fraction of tries',
                               baseline=f'{OLD} (README before), interleaved',
                               baseline_value=old.rate, goal='>= 0.995', met=new.rate >= 0.995,
                               tries=new.tries, baseline_tries=old.tries)]
    if OLD_BE in out:
        be = out[OLD_BE]
        figures.append(benchlib.figure(f'{OLD_BE} stop rate', be.rate, 'fraction of tries',
                                       tries=be.tries))
    for o in out.values():
        figures.append(benchlib.figure(f'{o.command}: process start to zero cmd_vel, p50',
                                       o.p50_s, 's', max_s=o.max_s))
    benchlib.write_result('estop', figures, plan_length=len(plan),
                          nonzero_exits={o.command: o.nonzero_exits for o in out.values()})
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
