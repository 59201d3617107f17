"""A recorded run replayed into the controller: `gr-bag play --topics /gr/mocap/pose --clock`
into a fresh state node + controller (no plant) gives the commands the original run recorded.

1. An accelerated sim run (in-process bringup, plant in lockstep, recorder on) of a fast
   spacetime (radial period ≈ 10 s) for a bit more than one orbit.
2. `python -m gr_recording.cli.bag play BAG --topics /gr/mocap/pose --clock 50 --rate R`
   as a subprocess on the test's domain. The controller ran on sim time in the recording, so it
   does in the replay: the player's `/clock` (bag time = the recorder's sim log time) is its
   clock. The state node and controller get exactly the parameters the sim graph gives them
   (`core/graph.describe`: use_sim_time, trigger: state, no QoS deadline).
3. Every replayed cmd_vel is compared with the recorded cmd_vel nearest in stamp: most carry
   exactly the recorded stamp and the recorded values (to ~1e-6), the rest are within the
   bounds justified in the comparison below.
"""
from __future__ import annotations

import importlib
import math
import subprocess
import sys

from closed_loop_support import write_spacetime
from geometry_msgs.msg import TwistStamped
from gr_bringup.cli.bringup import Bringup
from gr_bringup.core.graph import describe, GraphOptions
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_recording.core.bag.reader import BagReader
import numpy as np
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from ros_harness import ros_env

NS = 'gr'
RATE_HZ = 50.0          # mocap and control rate of the recorded run
SIM_S = 12.0            # sim seconds recorded: a bit more than one radial period
# replay speed (bag s per wall s): < 1 leaves the loaded machine time to deliver each /clock
# tick before the state it belongs to
PLAY_RATE = 0.75
# periodic /clock between messages (gr-bag adds one at each message, which is what stamps the
# commands); few, so that one rarely falls between a pose and its command: at 50 Hz a loaded
# parallel phase once left only 46 % of the commands on their recorded stamp
CLOCK_HZ = 10.0
SKIP_S = 1.0            # start-up of the replay excluded from the comparison (see below)
GRACE_S = 0.2           # the controller's state_timeout_s


def _options(spacetime, record_dir, r0_m, v0_mps):
    return GraphOptions(
        mode='sim', spacetime=str(spacetime), namespace=NS, record=True,
        record_dir=str(record_dir), real_time_factor=8.0,
        plant={'initial_x_m': r0_m, 'initial_y_m': 0.0, 'initial_yaw_rad': math.radians(70.0),
               'initial_v_mps': v0_mps, 'mocap_rate_hz': RATE_HZ, 'imu_rate_hz': 0.0,
               'ground_truth_rate_hz': 10.0},
        controller={'control_rate_hz': RATE_HZ})


def _record(opts, domain_id):
    b = Bringup(opts, domain_id=domain_id, parameter_services=False)
    try:
        nodes = b.start()
        plant = nodes['plant']
        assert b.spin_until(lambda: plant.sim.t_s >= SIM_S, 60.0), 'sim run did not finish'
        bag_dir = nodes['recorder'].bag_dir
    finally:
        b.shutdown()
    return bag_dir


def _recorded_cmds(bag_dir):
    out = []
    with BagReader(bag_dir) as r:
        topics = set(r.topics)
        for m in r.messages([f'/{NS}/cmd_vel']):
            msg = deserialize_message(m.data, TwistStamped)
            out.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,
                        msg.twist.linear.x, msg.twist.angular.z))
    return topics, np.array(out)


def _replay_nodes(ros_graph, opts):
    """The state node and controller exactly as the sim graph configures them."""
    nodes = {}
    for spec in describe(opts):
        if spec.name not in ('state', 'controller'):
            continue
        cls = getattr(importlib.import_module(spec.module), spec.class_name)
        node = cls(context=ros_graph.context, namespace=opts.namespace,
                   parameter_overrides=[Parameter(k, value=v)
                                        for k, v in spec.parameters.items()])
        ros_graph.add_node(node)
        nodes[spec.name] = node
    assert nodes['controller'].get_clock().ros_time_is_active   # on the player's /clock
    return nodes


def test_controller_replayed_against_recorded_poses_gives_the_recorded_commands(
        ros_graph, ros_domain_id, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    tables = load_spacetime(st)
    opts = _options(st, tmp_path / 'rec', 0.3, float(tables.v_mps(0.3)))
    bag_dir = _record(opts, ros_domain_id)
    topics, rec = _recorded_cmds(bag_dir)
    assert f'/{NS}/mocap/pose' in topics
    assert len(rec) > 0.8 * RATE_HZ * SIM_S, len(rec)

    nodes = _replay_nodes(ros_graph, opts)
    probe = ros_graph.create_node('probe', namespace=f'/{NS}')
    got = []
    probe.create_subscription(
        TwistStamped, 'cmd_vel', lambda m: got.append(
            (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.twist.linear.x,
             m.twist.angular.z)),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    play = subprocess.run(
        [sys.executable, '-m', 'gr_recording.cli.bag', 'play', str(bag_dir),
         '--topics', f'/{NS}/mocap/pose', '--clock', str(CLOCK_HZ), '--rate', str(PLAY_RATE),
         '--wait-for-subscribers', '10', '--delay', '0.5'],
        env=ros_env(ros_domain_id), capture_output=True, text=True, timeout=60)
    assert play.returncode == 0, play.stderr
    assert 'played' in play.stderr, play.stderr
    ros_graph.wait_for(lambda: nodes['controller'].commands >= len(got) and got, 5.0,
                       'replayed commands received')
    rep = np.array(got)
    assert nodes['state'].filter.rejected == 0

    # --- the comparison ------------------------------------------------------------------
    # Stamps: a replayed command is stamped with the controller's clock, the player's /clock.
    # `gr-bag play --clock` sets it to each message's log time just before the message, and the
    # recorder logged each pose at the sim time at which the original controller commanded it,
    # so a command computed before the next periodic tick carries exactly the recorded stamp;
    # one computed after a tick carries a later one: by (pose → state → controller latency) ×
    # PLAY_RATE, a few ms on the loaded machine. Values: the replayed poses and states are the
    # recorded ones (same header stamps; the state node's differentiator is deterministic); the
    # law is a function of (r, θ) and the rate-limited speed v, whose dt comes from the clock,
    # so v may differ by a_max·Δstamp and ω = k sin θ / v by the same relative amount.
    # The first SKIP_S of the replay are left out: the state node's velocity filter (20 Hz
    # cutoff) and the limiter start from whichever pose the replay delivers first (best
    # effort: the first may be lost while discovery completes). A pose lost later, or a
    # command that falls one control instant off, is computed from the neighbouring pose:
    # off by about one period's change of ω, and its limiter state carries that a few periods;
    # on this shared machine that was up to a few % of the commands, so the tight bounds are on
    # 90 % of them.
    period_s = 1.0 / RATE_HZ
    t0 = rep[0, 0]
    window = rep[(rep[:, 0] >= t0 + SKIP_S) & (rep[:, 0] <= rec[-1, 0] - 0.1)]
    span_s = rec[-1, 0] - 0.1 - t0 - SKIP_S
    assert len(window) > 0.8 * RATE_HZ * span_s, (len(window), span_s)
    idx = np.clip(np.searchsorted(rec[:, 0], window[:, 0]), 1, len(rec) - 1)
    nearest = np.where(np.abs(rec[idx, 0] - window[:, 0]) < np.abs(rec[idx - 1, 0] -
                                                                   window[:, 0]), idx, idx - 1)
    dt = np.abs(rec[nearest, 0] - window[:, 0])
    dv = np.abs(rec[nearest, 1] - window[:, 1])
    dw = np.abs(rec[nearest, 2] - window[:, 2])
    w_rel = dw / np.maximum(np.abs(rec[nearest, 2]), 1e-3)
    a_max = nodes['controller'].core.robot.max_accel_mps2
    w_step = float(np.max(np.abs(np.diff(rec[:, 2]))))   # ω's largest change per period
    exact = float(np.mean(dt == 0.0))
    print(play.stderr.strip().splitlines()[-1])
    print(f'replayed {len(rep)} commands (recorded {len(rec)}); compared {len(window)}: '
          f'stamp equal {exact:.0%}, |Δstamp| p95 {np.quantile(dt, 0.95) * 1e3:.3f} ms, '
          f'max {dt.max() * 1e3:.3f} ms; |Δv| median {np.median(dv):.1e} p95 '
          f'{np.quantile(dv, 0.95):.1e} max {dv.max():.1e} m/s; |Δω|/|ω| median '
          f'{np.median(w_rel):.1e} p95 {np.quantile(w_rel, 0.95):.1e}; |Δω| max '
          f'{dw.max():.1e} rad/s (one period: {w_step:.1e})')
    assert exact >= 0.5, exact                     # the same command at the same stamp
    assert np.quantile(dt, 0.9) <= 0.005, np.quantile(dt, 0.9)
    assert np.median(dv) <= 1e-5 and np.median(w_rel) <= 1e-4, (np.median(dv),
                                                                np.median(w_rel))
    assert np.quantile(dv, 0.9) <= a_max * 0.005, np.quantile(dv, 0.9)
    assert np.quantile(w_rel, 0.9) <= 0.01, np.quantile(w_rel, 0.9)
    # and none is wild: when the loaded machine holds the player back, poses arrive in a burst
    # and the state node (best effort, depth 5) or the controller (latest state at the next
    # control instant) may skip some; every command still lies within what the original run
    # commanded within ±GRACE_S of its stamp (the state timeout: beyond it the controller
    # would have stopped), widened by what a limiter a few periods off can add: a_max × 2
    # periods in v, two periods' change in ω
    for t, v, w in window:
        near = rec[np.abs(rec[:, 0] - t) <= GRACE_S]
        ev, ew = a_max * 2 * period_s, 2 * w_step
        assert near[:, 1].min() - ev <= v <= near[:, 1].max() + ev, (t - t0, v, near[:, 1])
        assert near[:, 2].min() - ew <= w <= near[:, 2].max() + ew, (t - t0, w, near[:, 2])
