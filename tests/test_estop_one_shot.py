"""The e-stop the README tells an operator to use stops the robot every time.

The operator is reproduced exactly, each try a new process (tests/estop_oneshot.py): the old
recommendation, `ros2 topic pub --once -w 1 /gr/estop ...`, publishes as soon as its writer
matched the controller and exits 0.1 s later, so its one sample is lost whenever the
controller had not matched the writer yet; `gr-estop` publishes latched, republishes, and exits
only once the controller's latched `estop/latched` confirms the stop. Both run interleaved, in
the serial phase of `make test` (a new process each try is a load the parallel phase's
discovery-timed tests do not take well). GR_ESTOP_TRIES sets the gr-estop tries
(default 8; the old command gets half); `make bench` (benchmarks/bench_estop.py) runs 200.
"""
from __future__ import annotations

import math
import os

import estop_oneshot
from process_support import Proc, script
import pytest

TRIES = int(os.environ.get('GR_ESTOP_TRIES', '8'))


@pytest.mark.slow
def test_gr_estop_stops_a_moving_robot_every_time_and_the_old_one_shot_is_measured(
        ros_graph, ros_domain_id, tmp_path):
    out = estop_oneshot.run(ros_graph, ros_domain_id, tmp_path / 'logs',
                            estop_oneshot.interleaved(TRIES, TRIES // 2))
    new, old = out['gr-estop'], out['ros2 topic pub --once -w 1']
    print(f'stop rate: gr-estop {new.stopped}/{new.tries}, the old one-shot '
          f'{old.stopped}/{old.tries}; from the process start to the zero command: '
          + ', '.join(f'{o.command} p50 {o.p50_s:.3f} s, max {o.max_s:.3f} s'
                      for o in (new, old)))
    # ≥ 99.5 % of the tries (all of them, below 200 tries), each exit 0 (= confirmed)
    assert new.stopped >= math.ceil(0.995 * new.tries), (new, old)
    assert new.nonzero_exits == 0, new
    assert old.tries == TRIES // 2 and old.nonzero_exits == 0


def _gr_estop(ros_domain_id, tmp_path, name, *args) -> Proc:
    return Proc(script('gr_robot_control', 'gr-estop') + list(args), ros_domain_id,
                tmp_path / 'logs', name)


def test_gr_estop_confirms_stop_status_and_reset_as_console_scripts(
        ros_graph, ros_domain_id, tmp_path):
    rig = estop_oneshot.OneShotRig(ros_graph, ros_domain_id, tmp_path / 'logs')
    try:
        stop = _gr_estop(ros_domain_id, tmp_path, 'stop')
        assert stop.wait_exit(30.0) == 0, stop.describe()
        assert 'stopped: /gr/estop/latched is true' in stop.stdout()
        t = max(c[0] for c in rig.probe.cmds)
        ros_graph.wait_for(lambda: len(rig.probe.since(t)) > 10, 5.0, 'commands after it')
        assert all(v == 0.0 and w == 0.0 for _s, v, w in rig.probe.since(t))
        status = _gr_estop(ros_domain_id, tmp_path, 'status', 'status')
        assert status.wait_exit(30.0) == 0 and status.stdout().strip() == 'latched'
        reset = _gr_estop(ros_domain_id, tmp_path, 'reset', 'reset')
        assert reset.wait_exit(30.0) == 0, reset.describe()
        assert 'reset answered: cleared: e-stop engaged' in reset.stdout()
        assert 'released: /gr/estop/latched is false' in reset.stdout()
        ros_graph.wait_for(rig.probe.moving, 10.0, 'driving again after the reset')
        for p in (stop, status, reset):
            assert 'Traceback' not in p.stderr(), p.describe()
    finally:
        problems = rig.close()
    assert not problems, '\n'.join(problems)


def test_gr_estop_without_a_controller_fails_in_time_and_bad_arguments_name_the_field(
        ros_domain_id, tmp_path):
    alone = _gr_estop(ros_domain_id, tmp_path, 'alone', '--timeout-s', '1.5')
    assert alone.wait_exit(30.0) == 1, alone.describe()
    assert 'no controller confirmed the e-stop on /gr/estop within 1.5 s' in alone.stderr()
    assert 'use the hardware stop' in alone.stderr()
    reset = _gr_estop(ros_domain_id, tmp_path, 'reset_alone', 'reset', '--timeout-s', '1')
    assert reset.wait_exit(30.0) == 1
    assert '/gr/controller/reset did not answer within 1 s' in reset.stderr()
    bad = _gr_estop(ros_domain_id, tmp_path, 'bad', '--retry-s', '0')
    assert bad.wait_exit(30.0) == 2 and '--retry-s must be > 0, got 0.0' in bad.stderr()
    bad = _gr_estop(ros_domain_id, tmp_path, 'bad_ns', '--namespace', 'gr')
    assert bad.wait_exit(30.0) == 2 and '--namespace must be absolute' in bad.stderr()
