"""Fault recovery (issue 7, the pieces after tests/test_fault_injection.py):

* tilt fallback: with state_source mocap and fallback_source tilt, a mocap dropout of 0.5 s hands
  the controller to tilt/odom (commands go on, /diagnostics says active_source tilt at WARN) and
  the first new pose hands it back; with no fresh fallback the stale stop applies unchanged;
* kill -9 mid-run on the multi-process graph of the plant (standing in for the motor driver),
  the NatNet bridge and the tilt filter: the controller commands zero within its state timeout
  (+ ramp + margin) when its state source dies, and a restarted node rejoins and the robot is
  driven again.
"""
from __future__ import annotations

import math
import socket
import time

from closed_loop_support import write_spacetime
from controller_probe import NO_SETTLE, NO_SETTLE_ARGS
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.controller import (ControlLaw, Controller, ControllerConfig, Mode,
                                              SourceSelector)
from gr_robot_control.core.robot import load_robot
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

RELIABLE1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
# the kill probes: deep (a 1 s stall of this process's executor with depth 1 left only the
# newest command), and best effort. Reliable delivery is in order: one datagram dropped on
# loopback UDP under load (the kill tests run on UDPv4, below) held every later command in this
# reader until the writer's next heartbeat, and the first zero was seen 2.5-3 s after the kill
# in a full-suite run (0.23-0.25 s in every isolated run). Best effort loses the one datagram.
PROBE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
MARGIN_S = 0.5          # loaded 2-core machine, several processes
TIMEOUT_S, RAMP_S = 0.2, 0.05
NS = ['-r', '__ns:=/gr']
CTRL_NS = NS + NO_SETTLE_ARGS   # these controllers need no e-stop settle hold
# Fast DDS's default shared-memory transport stalls every write to a SIGKILLed reader's full
# port for its 1 s health check (until the dead participant's lease expires), so the
# controller publishing cmd_vel to a killed tilt filter ran at ~1 Hz and stopped 1-3 s late in
# 3 of 5 runs. The kill tests run their processes on UDPv4 loopback, the transport a lab
# should use where nodes may die (docs/closed_loop.md, "Fault recovery").
KILL_ENV = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}


# ------------------------------------------------------------------ the selector (core)
def _selector(**cfg) -> SourceSelector:
    return SourceSelector(ControllerConfig.from_mapping({'state_timeout_s': TIMEOUT_S, **cfg}))


def test_fallback_is_ignored_while_mocap_is_fresh_and_never_before_mocap_was_seen():
    s = _selector(fallback_source='tilt')
    assert not s.accept('tilt', 1.0)              # mocap never seen: no hand-over at start-up
    assert s.accept('mocap', 1.0)
    assert not s.accept('tilt', 1.0 + 0.5 * TIMEOUT_S - 0.01)
    assert s.active == 'mocap' and s.switches == 0


def test_stale_mocap_hands_over_to_tilt_before_the_stale_stop_and_back_on_the_next_pose():
    s = _selector(fallback_source='tilt')
    s.accept('mocap', 1.0)
    t_switch = 1.0 + 0.5 * TIMEOUT_S + 0.001
    assert s.accept('tilt', t_switch) and s.active == 'tilt' and s.on_fallback
    assert t_switch - 1.0 < TIMEOUT_S             # before the controller would ramp down
    assert s.accept('tilt', 1.4)
    assert s.primary_age_s(1.4) == pytest.approx(0.4)
    assert s.accept('mocap', 1.5) and s.active == 'mocap'
    assert not s.accept('tilt', 1.51)
    assert s.switches == 2


def test_a_tilt_controller_falls_back_on_mocap_while_the_tilt_estimate_is_silent():
    s = _selector(state_source='tilt', fallback_source='mocap')
    assert not s.accept('mocap', 1.0)             # tilt never seen: mocap does not drive
    assert s.accept('tilt', 1.0) and s.active == 'tilt'
    assert not s.accept('mocap', 1.0 + 0.5 * TIMEOUT_S - 0.01)   # tilt still fresh
    assert s.accept('mocap', 1.0 + 0.5 * TIMEOUT_S + 0.001) and s.on_fallback
    assert s.accept('tilt', 1.3) and s.active == 'tilt' and not s.on_fallback
    assert s.switches == 2


def test_a_fallback_hands_over_only_on_an_estimate_it_trusts():
    s = _selector(fallback_source='tilt')             # fallback_max_sigma_r_m 0.05 by default
    s.accept('mocap', 1.0)
    t = 1.0 + 0.5 * TIMEOUT_S + 0.001
    # the tilt filter's start (σ_r 0.3 m), a broken covariance: no hand-over, nothing fed
    assert not s.accept('tilt', t, 0.3) and not s.accept('tilt', t, math.nan)
    assert s.active == 'mocap' and s.untrusted == 2 and s.switches == 0
    assert s.accept('tilt', t + 0.01, 0.004) and s.active == 'tilt'    # converged: it drives
    assert not s.accept('tilt', t + 0.02, 0.08)                        # diverged: fed no more
    assert s.accept('tilt', t + 0.03, None)           # a source that reports no σ is trusted
    anything = _selector(fallback_source='tilt', fallback_max_sigma_r_m=0.0)
    anything.accept('mocap', 1.0)
    assert anything.accept('tilt', t, 0.3)


def test_without_a_fallback_tilt_never_feeds_a_mocap_controller():
    s = _selector()
    s.accept('mocap', 1.0)
    assert not s.accept('tilt', 5.0) and s.active == 'mocap'


def test_a_backwards_clock_jump_counts_mocap_as_fresh():
    s = _selector(fallback_source='tilt')
    s.accept('mocap', 100.0)
    assert not s.accept('tilt', 10.0)


@pytest.mark.parametrize('cfg, match', [
    ({'fallback_source': 'imu'}, 'fallback_source must be one of none|tilt'),
    ({'fallback_source': 'tilt', 'state_source': 'tilt'},
     r'fallback_source must differ from state_source \(tilt\), got tilt'),
])
def test_invalid_fallback_configuration_is_rejected_naming_the_field(cfg, match):
    with pytest.raises(ValueError, match=match):
        ControllerConfig.from_mapping(cfg)


def _controller(tmp_path, **cfg) -> Controller:
    config = ControllerConfig.from_mapping({'state_timeout_s': TIMEOUT_S, 'stop_ramp_s': RAMP_S,
                                            'control_rate_hz': 100.0, **cfg})
    law = ControlLaw(load_spacetime(write_spacetime(tmp_path / 'st.yaml')), flat_floor())
    return Controller(config, law, load_robot(resolve_config('robots', 'lab_vehicle')))


def _dropout(c: Controller, tilt: bool, tilt_estimate=lambda t: (0.31, 0.005),
             dropout_s: float = 0.5) -> list[tuple[float, object]]:
    """1 s of mocap, dropout_s without (tilt at 100 Hz if `tilt`, its (r, σ_r) at t from
    tilt_estimate), then mocap again until 2.5 s; 100 Hz steps."""
    out = []
    for i in range(250):
        t = 10.0 + 0.01 * i
        mocap = not (1.0 <= t - 10.0 < 1.0 + dropout_s)
        for src, on in (('mocap', mocap), ('tilt', tilt)):
            r, sigma = (0.3, 0.001) if src == 'mocap' else tilt_estimate(t)
            if on and c.selector.accept(src, t, sigma):
                c.update_state(t, r, math.pi / 2, 0.15, 0.0)
        out.append((t, c.step(t)))
    return out


def test_controller_drives_on_tilt_through_a_mocap_dropout(tmp_path):
    c = _controller(tmp_path, fallback_source='tilt')
    run = _dropout(c, tilt=True)
    moving = [cmd for t, cmd in run if t >= 10.5]
    assert all(cmd.mode is Mode.RUN and cmd.v_mps > 0.05 and math.isfinite(cmd.omega_radps)
               for cmd in moving)
    assert c.selector.active == 'mocap' and c.selector.switches == 2
    assert c.r_m == 0.3                           # the last estimate came from mocap again


def test_controller_without_a_fresh_fallback_stops_then_resumes(tmp_path):
    c = _controller(tmp_path, fallback_source='tilt')
    run = _dropout(c, tilt=False)
    zero = [t for t, cmd in run if t >= 11.0 and cmd.v_mps == 0.0]
    assert zero and zero[0] - 10.99 <= TIMEOUT_S + RAMP_S + 0.02
    assert run[-1][1].mode is Mode.RUN and run[-1][1].v_mps > 0.0
    assert c.selector.switches == 0


def test_an_unconverged_fallback_stops_the_robot_without_latching_then_drives_once_trusted(
        tmp_path):
    """The failure of a loaded run: the tilt filter had not converged when mocap died (r̂ = 0.66 m
    beyond the table's 0.54 m, σ_r ≈ 0.3 m); driving on it latched the table geofence for good.
    An untrusted fallback feeds nothing: the stale stop, then the hand-over once σ_r is small."""
    c = _controller(tmp_path, fallback_source='tilt')
    assert not c.law.contains(0.66)
    converged_at = 10.0 + 1.6                 # 0.6 s into a 1.2 s mocap dropout

    def tilt(t):
        return (0.66, 0.3) if t < converged_at else (0.305, 0.004)
    run = _dropout(c, tilt=True, tilt_estimate=tilt, dropout_s=1.2)
    assert c.safety.latched_reason == ''
    stale = [cmd for t, cmd in run if 11.0 + TIMEOUT_S + RAMP_S + 0.02 <= t < converged_at]
    assert stale and all(cmd.mode is Mode.STALE and cmd.v_mps == 0.0 for cmd in stale)
    on_tilt = [cmd for t, cmd in run if converged_at + 0.1 <= t < 12.2]
    # driving again from rest on tilt (the rate limiter's standing start)
    assert on_tilt and all(cmd.mode is Mode.RUN and cmd.v_mps > 0.0 for cmd in on_tilt)
    assert on_tilt[-1].v_mps > 0.05
    assert c.selector.untrusted > 0 and c.selector.switches == 2   # to tilt, back to mocap
    assert run[-1][1].mode is Mode.RUN and c.r_m == 0.3


def test_switching_the_fallback_off_while_on_it_returns_to_mocap_only(tmp_path):
    c = _controller(tmp_path, fallback_source='tilt')
    c.selector.accept('mocap', 1.0)
    assert c.selector.accept('tilt', 1.2) and c.selector.on_fallback
    c.set_config(ControllerConfig.from_mapping({**c.config.__dict__, 'fallback_source': 'none'}))
    assert c.selector.active == 'mocap' and not c.selector.accept('tilt', 1.3)


# ------------------------------------------------------------------ in-process controller
class _TwoSourceProbe:
    """state/odom (r = 0.3 m) and tilt/odom (r = 0.31 m, so the source shows) at 100 Hz;
    records cmd_vel and the controller's /diagnostics."""

    def __init__(self, ros_graph):
        from gr_tracking_bridge.nodes.state import state_qos
        self.node = ros_graph.create_node('recovery_probe', namespace='/gr')
        self.pub_state = self.node.create_publisher(Odometry, 'state/odom', state_qos(0.1))
        self.pub_tilt = self.node.create_publisher(Odometry, 'tilt/odom',
                                                   qos_profile_sensor_data)
        self.cmds: list[tuple[float, float, float]] = []
        self.diag: list[tuple[float, DiagnosticStatus]] = []
        self.node.create_subscription(TwistStamped, 'cmd_vel', lambda m: self.cmds.append(
            (time.time(), m.twist.linear.x, m.twist.angular.z)), RELIABLE1)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.mocap = True
        self.last_mocap_s = 0.0
        self.node.create_timer(0.01, self._tick)

    def _on_diag(self, msg):
        self.diag += [(time.time(), s) for s in msg.status if s.name == 'controller']

    def _odom(self, r_m: float) -> Odometry:
        m = Odometry()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.header.frame_id = 'membrane'
        m.pose.pose.position.x = r_m
        m.pose.pose.orientation.z = math.sin(math.pi / 4)
        m.pose.pose.orientation.w = math.cos(math.pi / 4)
        m.twist.twist.linear.x = 0.15
        return m

    def _tick(self):
        if self.mocap:
            self.pub_state.publish(self._odom(0.3))
            self.last_mocap_s = time.time()
        self.pub_tilt.publish(self._odom(0.31))

    def source_after(self, t: float) -> list[tuple[str, int, str]]:
        return [({kv.key: kv.value for kv in s.values}['active_source'], s.level, s.message)
                for ts, s in self.diag if ts > t]


def test_mocap_dropout_with_tilt_fallback_keeps_commanding_and_says_so(ros_graph, tmp_path):
    from gr_robot_control.nodes.controller import ControllerNode
    node = ros_graph.add_node(ControllerNode(
        context=ros_graph.context, namespace='/gr', parameter_overrides=[
            Parameter('spacetime', value=str(write_spacetime(tmp_path / 'st.yaml'))),
            Parameter('state_timeout_s', value=TIMEOUT_S), Parameter('stop_ramp_s', value=RAMP_S),
            Parameter('fallback_source', value='tilt'),
            Parameter('diagnostics_period_s', value=0.1), Parameter(**NO_SETTLE)]))
    probe = _TwoSourceProbe(ros_graph)
    ros_graph.wait_for(lambda: probe.cmds and probe.cmds[-1][1] > 0.05, 20.0, 'driving')
    assert node.core.selector.active == 'mocap' and node.core.r_m == pytest.approx(0.3)
    probe.mocap = False
    time.sleep(0.02)
    t_last = probe.last_mocap_s
    time.sleep(0.5)
    during = [c for c in probe.cmds if c[0] > t_last]
    on_tilt = node.core.selector.active
    r_during = node.core.r_m
    probe.mocap = True
    t_back = time.time()
    # commands went on through the dropout, from tilt (non-zero, finite)
    assert on_tilt == 'tilt' and r_during == pytest.approx(0.31)
    assert len(during) > 10
    assert all(v > 0.05 and math.isfinite(v) and math.isfinite(w) for _t, v, w in during)
    diag_tilt = [d for d in probe.source_after(t_last + 0.15) if d[0] == 'tilt']
    assert diag_tilt and all(level == DiagnosticStatus.WARN and 'tilt fallback' in msg
                             for _s, level, msg in diag_tilt)
    # poses return → back to mocap, and diagnostics say so
    ros_graph.wait_for(lambda: any(s == 'mocap' for s, _l, _m in probe.source_after(t_back)),
                       10.0, 'diagnostics back on mocap')
    assert node.core.selector.active == 'mocap' and node.core.selector.switches == 2
    assert node.core.safety.latched_reason == ''
    assert probe.cmds[-1][1] > 0.05


# ------------------------------------------------------------------ kill -9 (processes)
def _cmd_probe(ros_graph, name):
    probe = ros_graph.create_node(name, namespace='/gr')
    # cmd_vel by its stamp (the controller's now(), wall clock here): when the controller
    # decided, not when this loaded test process got round to receiving it
    cmds: list[tuple[float, float]] = []
    truth: list[tuple[float, float]] = []
    probe.create_subscription(TwistStamped, 'cmd_vel', lambda m: cmds.append(
        (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.twist.linear.x)), PROBE_QOS)
    probe.create_subscription(Odometry, 'sim/ground_truth', lambda m: truth.append(
        (time.time(), m.twist.twist.linear.x)), 10)
    return cmds, truth


def _gaps(times, t0):
    """The three longest gaps between arrivals from 0.5 s before t0: (gap, start - t0)."""
    t = [x for x in times if x > t0 - 0.5]
    return sorted(((round(b - a, 3), round(a - t0, 3)) for a, b in zip(t, t[1:])),
                  reverse=True)[:3]


def _resumed(times, t0, before_s=0.5, after_s=3.0, silent_s=0.1):
    """When arrivals resume after the last silence (> silent_s) that began between before_s
    before and after_s after t0; t0 when there was none."""
    t = [x for x in times if x > t0 - before_s]
    ends = [b for a, b in zip(t, t[1:]) if -before_s <= a - t0 <= after_s and b - a > silent_s]
    return max(ends) if ends else t0


def _moving_since(rows, t, v_min=0.05):
    return any(s > t and v > v_min for s, v in rows[-20:])


def _assert_zero_within_state_timeout(ros_graph, cmds, t_kill):
    ros_graph.wait_for(lambda: any(s > t_kill and v == 0.0 for s, v in cmds), 10.0, 'zero')
    zero_at = next(s for s, v in cmds if s > t_kill and v == 0.0)
    print(f'zero {zero_at - t_kill:.3f} s after the kill')
    assert zero_at - t_kill <= TIMEOUT_S + RAMP_S + MARGIN_S


def _kill_then_restart(ros_graph, victim, ctrl, cmds, restart, moving_since, what):
    """SIGKILL `victim` mid-run: the controller commands zero within its state timeout and
    lives on; `restart()` starts the node again and `moving_since(t)` must come true.
    Returns (the restarted process, its start time)."""
    victim.kill()
    t_kill = time.time()
    _assert_zero_within_state_timeout(ros_graph, cmds, t_kill)
    assert ctrl.alive()
    again = restart()
    t_restart = time.time()
    ros_graph.wait_for(lambda: moving_since(t_restart) or not again.alive(), 60.0, what)
    assert again.alive() and ctrl.alive()
    return again, t_restart


def test_kill_9_of_the_plant_stops_the_commands_and_a_restarted_plant_is_driven_again(
        node_process, ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    plant_args = NS + ['-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2',
                       '-p', 'initial_v_mps:=0.0', '-p', 'cmd_timeout_s:=0.5',
                       '-p', 'imu_rate_hz:=0.0']
    plant = node_process('gr_membrane_model.nodes.plant', env=KILL_ENV, ros_args=plant_args)
    node_process('gr_tracking_bridge.nodes.state', env=KILL_ENV, ros_args=NS)
    ctrl = node_process('gr_robot_control.nodes.controller', env=KILL_ENV, ros_args=CTRL_NS + [
        '-p', f'spacetime:={st}', '-p', f'state_timeout_s:={TIMEOUT_S}',
        '-p', f'stop_ramp_s:={RAMP_S}'])
    cmds, truth = _cmd_probe(ros_graph, 'plant_kill_probe')
    # orbiting, and the probe hears the controller: a probe matched late (a missed discovery
    # announcement, up to 3 s) heard its first command 2.3 s after the kill once, a stop that
    # had come in time
    ros_graph.wait_for(lambda: (_moving_since(truth, 0.0) and _moving_since(cmds, 0.0))
                       or not plant.alive(), 60.0, 'orbiting, commands heard')
    # the motor driver died: no more poses, so the controller ramps to zero on stale state
    _plant2, t_restart = _kill_then_restart(
        ros_graph, plant, ctrl, cmds,
        lambda: node_process('gr_membrane_model.nodes.plant', env=KILL_ENV, ros_args=plant_args,
                             name='plant_restarted'),
        lambda t: _moving_since(truth, t), 'the restarted plant driven again')
    again = next(s for s, v in truth if s > t_restart and v > 0.05)
    print(f'plant driven again {again - t_restart:.2f} s after the restart')
    assert _moving_since(cmds, t_restart)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_kill_9_of_the_natnet_bridge_stops_the_robot_and_a_restarted_bridge_rejoins(
        node_process, ros_graph, tmp_path):
    """Hardware mode on loopback: plant (its own mocap diverted) → sim/ground_truth → NatNet
    emulator → UDP 127.0.0.1 → natnet_bridge → mocap/pose → state → controller."""
    st = write_spacetime(tmp_path / 'st.yaml')
    port = _free_udp_port()
    node_process('gr_membrane_model.nodes.plant', env=KILL_ENV, ros_args=NS + [
        '-r', 'mocap/pose:=sim/mocap_direct', '-p', 'initial_x_m:=0.3',
        '-p', 'initial_yaw_rad:=1.2', '-p', 'imu_rate_hz:=0.0'])
    node_process('gr_tracking_bridge.nodes.natnet_emulator', env=KILL_ENV, ros_args=NS + [
        '-p', 'bind_address:=127.0.0.1', '-p', f'command_port:={port}', '-p', 'rate_hz:=120.0'])
    bridge_args = NS + ['-p', 'server_address:=127.0.0.1', '-p', 'local_interface:=127.0.0.1',
                        '-p', 'transport:=unicast', '-p', f'command_port:={port}',
                        '-p', 'keepalive_s:=0.2']
    bridge = node_process('gr_tracking_bridge.nodes.natnet_bridge', env=KILL_ENV,
                          ros_args=bridge_args)
    node_process('gr_tracking_bridge.nodes.state', env=KILL_ENV, ros_args=NS)
    ctrl = node_process('gr_robot_control.nodes.controller', env=KILL_ENV, ros_args=CTRL_NS + [
        '-p', f'spacetime:={st}', '-p', f'state_timeout_s:={TIMEOUT_S}',
        '-p', f'stop_ramp_s:={RAMP_S}'])
    cmds, _truth = _cmd_probe(ros_graph, 'bridge_kill_probe')
    ros_graph.wait_for(lambda: _moving_since(cmds, 0.0) or not bridge.alive(), 60.0,
                       'driving through NatNet')
    _kill_then_restart(
        ros_graph, bridge, ctrl, cmds,
        lambda: node_process('gr_tracking_bridge.nodes.natnet_bridge', env=KILL_ENV,
                             ros_args=bridge_args, name='natnet_bridge_restarted'),
        lambda t: _moving_since(cmds, t), 'commands resume through the restarted bridge')


def _unsteered_membrane(tmp_path):
    """The lab_spandex slope (the tilt filter needs one) on a vehicle it does not steer
    (C = 0), as in tests/test_tilt_closed_loop.py."""
    from gr_membrane_model.core.membrane import membrane_file_text
    from gr_membrane_model.core.membrane_profile import load_membrane, MembraneProfile
    lab = load_membrane(resolve_config('membranes', 'lab_spandex'))
    path = tmp_path / 'lab_spandex_unsteered.yaml'
    path.write_text(membrane_file_text(MembraneProfile(
        name='lab_spandex_unsteered', r_table_m=lab.r_table_m, z_table_m=lab.z_table_m,
        radius_m=lab.radius_m, k_coefficient=0.0), 'lab_spandex shape, C = 0 (test)'))
    return path


def test_kill_9_of_the_tilt_filter_stops_a_tilt_controller_and_a_restart_rejoins(
        node_process, ros_graph, tmp_path):
    """state_source tilt: plant imu/data → tilt_filter → tilt/odom → controller."""
    st = write_spacetime(tmp_path / 'st.yaml')
    membrane = _unsteered_membrane(tmp_path)
    node_process('gr_membrane_model.nodes.plant', env=KILL_ENV, ros_args=NS + [
        '-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2', '-p', 'imu_rate_hz:=200.0',
        '-p', f'membrane:={membrane}'])
    tilt_args = NS + ['-p', f'membrane_file:={membrane}']
    tilt = node_process('gr_tracking_bridge.nodes.tilt_filter', env=KILL_ENV, ros_args=tilt_args)
    ctrl = node_process('gr_robot_control.nodes.controller', env=KILL_ENV, ros_args=CTRL_NS + [
        '-p', f'spacetime:={st}', '-p', f'membrane:={membrane}', '-p', 'state_source:=tilt',
        '-p', f'state_timeout_s:={TIMEOUT_S}', '-p', f'stop_ramp_s:={RAMP_S}'])
    cmds, _truth = _cmd_probe(ros_graph, 'tilt_kill_probe')
    ros_graph.wait_for(lambda: _moving_since(cmds, 0.0, 0.02) or not tilt.alive(), 60.0,
                       'driving on the tilt estimate')
    _kill_then_restart(
        ros_graph, tilt, ctrl, cmds,
        lambda: node_process('gr_tracking_bridge.nodes.tilt_filter', env=KILL_ENV,
                             ros_args=tilt_args, name='tilt_filter_restarted'),
        lambda t: _moving_since(cmds, t, 0.02), 'commands resume on the restarted tilt filter')


def test_kill_9_of_the_state_node_hands_a_mocap_controller_to_the_real_tilt_filter(
        node_process, ros_graph, tmp_path):
    """state_source mocap + fallback_source tilt on the process graph, with a running tilt
    filter: the state node (mocap) dies → commands go on from tilt/odom and /diagnostics says
    active_source tilt; a restarted state node hands the controller back to mocap."""
    st = write_spacetime(tmp_path / 'st.yaml')
    membrane = _unsteered_membrane(tmp_path)
    node_process('gr_membrane_model.nodes.plant', env=KILL_ENV, ros_args=NS + [
        '-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2', '-p', 'imu_rate_hz:=200.0',
        '-p', f'membrane:={membrane}'])
    state = node_process('gr_tracking_bridge.nodes.state', env=KILL_ENV, ros_args=NS)
    node_process('gr_tracking_bridge.nodes.tilt_filter', env=KILL_ENV,
                 ros_args=NS + ['-p', f'membrane_file:={membrane}'])
    ctrl = node_process('gr_robot_control.nodes.controller', env=KILL_ENV, ros_args=CTRL_NS + [
        '-p', f'spacetime:={st}', '-p', f'membrane:={membrane}', '-p', 'fallback_source:=tilt',
        '-p', f'state_timeout_s:={TIMEOUT_S}', '-p', f'stop_ramp_s:={RAMP_S}',
        '-p', 'diagnostics_period_s:=0.2'])
    cmds, _truth = _cmd_probe(ros_graph, 'fallback_probe')
    diag: list[tuple[float, dict, int]] = []
    ros_graph.create_node('fallback_diag').create_subscription(
        DiagnosticArray, '/diagnostics', lambda m: diag.extend(
            (time.time(), {kv.key: kv.value for kv in s.values} | {'message': s.message},
             s.level)
            for s in m.status if s.name == 'controller'), 10)
    tilt_r: list[tuple[float, float, float]] = []      # (arrival, r̂, σ_r) of tilt/odom
    true_r: list[float] = []
    truth_t: list[float] = []
    watch = ros_graph.create_node('fallback_tilt_watch', namespace='/gr')
    watch.create_subscription(Odometry, 'tilt/odom', lambda m: tilt_r.append(
        (time.time(), m.pose.pose.position.x, math.sqrt(max(m.pose.covariance[0], 0.0)))),
        qos_profile_sensor_data)
    watch.create_subscription(Odometry, 'sim/ground_truth', lambda m: (
        true_r.append(math.hypot(m.pose.pose.position.x, m.pose.pose.position.y)),
        truth_t.append(time.time())), 10)

    def tilt_tracks() -> bool:
        # the fallback is worth handing to only once it has converged on the robot (the
        # controller refuses σ_r > fallback_max_sigma_r_m; a fixed sleep here let a starved
        # tilt filter be killed into before it had, and the hand-over then had nothing to use)
        return bool(tilt_r and true_r) and tilt_r[-1][2] <= 0.01 and \
            abs(tilt_r[-1][1] - true_r[-1]) <= 0.02
    ros_graph.wait_for(lambda: _moving_since(cmds, 0.0) or not ctrl.alive(), 60.0, 'orbiting')
    ros_graph.wait_for(lambda: tilt_tracks() or not ctrl.alive(), 30.0,
                       'the tilt estimate converged on the robot')
    state.kill()
    t_kill = time.time()

    def on_tilt_and_running():
        return next((t for t, d, _l in diag if t > t_kill and d['active_source'] == 'tilt'
                     and d['message'].startswith('run')), None)
    ros_graph.wait_for(lambda: on_tilt_and_running() is not None or not ctrl.alive(), 10.0,
                       'diagnostics: running on the tilt fallback')
    t_run = on_tilt_and_running()

    # The plant stands in for both the mocap system and the IMU, in one process. Fast DDS's
    # shared-memory transport (always on under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) holds
    # a writer to a SIGKILLed reader's port for its 1 s health check, again and again until the
    # dead participant's lease ends: in some runs the plant, whose mocap/pose writer fed the
    # killed state node, stood still for 1.0-3.0 s after the kill (measured: its ground truth
    # silent that long), and the simulated world, robot and IMU alike, with it. Nothing can run
    # on tilt while the world stands still. So the hand-over is judged from when the world
    # moves again: running on tilt within 2.5 s of the later of the kill and the plant's
    # resumption, then driving for a second of the running world. On the vehicle the IMU is
    # another process (vehicle_link) than the mocap path.
    def world_resumed() -> float:
        return max(t_kill, _resumed(truth_t, t_kill))

    def a_second_of_the_running_world() -> bool:
        now = time.time()
        return bool(truth_t) and truth_t[-1] > now - 0.1 and \
            now > max(t_run, world_resumed()) + 1.0
    ros_graph.wait_for(lambda: a_second_of_the_running_world() or not ctrl.alive(), 20.0,
                       'a second of the running world after the hand-over')
    # (shown on a failure: which input fell silent, when and for how long)
    print('longest gaps after the kill [s, at s]: plant', _gaps(truth_t, t_kill),
          'tilt/odom', _gaps([t for t, _r, _s in tilt_r], t_kill))
    said = [(round(t - t_kill, 2), d['message'], d['r_m']) for t, d, _l in diag if t > t_kill]
    t_world = world_resumed()
    assert t_run - t_world <= 2.5, (round(t_world - t_kill, 3), said)
    t_from = max(t_run, t_world)
    after = [(s, v) for s, v in cmds if s > t_from]
    trace = [(round(s - t_kill, 3), round(v, 3)) for s, v in after if not v > 0.02][:40]
    assert len(after) > 20 and all(math.isfinite(v) for s, v in after)
    # driving on tilt from then on (a broken hand-over stops the robot for good: ≈ 0 % moving)
    moving = sum(1 for _s, v in after if v > 0.02) / len(after)
    assert moving >= 0.8 and all(v > 0.02 for _s, v in after[-10:]), \
        (moving, round(t_world - t_kill, 3), trace, said)
    assert all(level == DiagnosticStatus.WARN for t, d, level in diag
               if t > t_kill + 0.5 and d['active_source'] == 'tilt')
    node_process('gr_tracking_bridge.nodes.state', env=KILL_ENV, ros_args=NS,
                 name='state_restarted')
    t_restart = time.time()
    ros_graph.wait_for(lambda: any(t > t_restart and d['active_source'] == 'mocap'
                                   for t, d, _l in diag), 30.0, 'back on mocap')
    assert ctrl.alive() and _moving_since(cmds, t_restart)
