"""Fault injection (issue 7, first section): the documented safe behaviour under abuse.

* the clock jumps backwards (sim restart, a bag replayed in a loop with --clock): the stale-state
  stop and the e-stop heartbeat still fire within their timeouts, counted from the jump;
* mocap dropout of 0.5 s: the controller with no fallback configured stops
  within state_timeout_s + stop_ramp_s and resumes when poses return;
* a parameter-change storm while driving: every invalid change rejected, every valid one applied
  whole, the node keeps commanding;
* e-stop during a spacetime switch: zero at once and latched whatever the switch does; the switch
  is atomic; after ~/reset the robot drives under the new spacetime;
* IMU spikes, saturation and NaN into the tilt filter: dropped/counted or bounded, no crash,
  outputs stay finite;
* kill -9 of the controller mid-orbit (separate processes): the plant, standing in for the motor
  driver, stops within its cmd_timeout_s; a restarted controller rejoins and drives again.
"""
from __future__ import annotations

import math
import random
import time

from closed_loop_support import write_flat, write_spacetime
from controller_probe import NO_SETTLE, NO_SETTLE_ARGS, RELIABLE1, StateProbe
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.controller import ControlLaw, Controller, ControllerConfig, Mode
from gr_robot_control.core.robot import load_robot
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

MARGIN_S = 0.3          # loaded 2-core machine


# ------------------------------------------------------------------ clock jumps (core)
def _core(tmp_path, **cfg) -> Controller:
    st = load_spacetime(write_spacetime(tmp_path / 'st.yaml'))
    config = ControllerConfig.from_mapping({'state_timeout_s': 0.2, 'stop_ramp_s': 0.05,
                                            'control_rate_hz': 100.0, **cfg})
    robot = load_robot(resolve_config('robots', 'lab_vehicle'))
    return Controller(config, ControlLaw(st, flat_floor()), robot)


def _run(c: Controller, t0: float, t1: float, dt: float = 0.01, state=True):
    modes = []
    t = t0
    while t < t1:
        if state:
            c.update_state(t, 0.3, math.pi / 2, 0.15, 0.0)
        modes.append((t, c.step(t)))
        t += dt
    return modes


def test_state_stale_after_a_backwards_clock_jump_still_stops_the_robot(tmp_path):
    c = _core(tmp_path)
    assert _run(c, 100.0, 101.0)[-1][1].mode is Mode.RUN
    # the clock restarts at 10 s and the state source goes silent at the same time
    after = _run(c, 10.0, 11.0, state=False)
    stopped = [t for t, cmd in after if cmd.v_mps == 0.0 and cmd.omega_radps == 0.0]
    assert stopped and stopped[0] - 10.0 <= 0.2 + 0.05 + 0.02
    assert all(cmd.mode is Mode.STALE for t, cmd in after if t > 10.3)


def test_fresh_state_after_a_backwards_clock_jump_keeps_driving(tmp_path):
    c = _core(tmp_path)
    _run(c, 100.0, 101.0)
    after = _run(c, 10.0, 11.0)
    assert all(cmd.mode is Mode.RUN for _t, cmd in after)
    assert after[-1][1].v_mps > 0.05


def test_estop_heartbeat_after_a_backwards_clock_jump_still_latches(tmp_path):
    c = _core(tmp_path, estop_timeout_s=0.5)
    c.safety.note_estop(100.0, False)
    _run(c, 100.0, 100.4)
    after = _run(c, 10.0, 11.0)           # heartbeat silent from the jump on
    latched = [t for t, cmd in after if cmd.mode is Mode.LATCHED]
    assert latched and latched[0] - 10.0 <= 0.5 + 0.02
    assert 'heartbeat' in c.safety.latched_reason


# ------------------------------------------------------------------ in-process controller
@pytest.fixture
def driving(ros_graph, tmp_path):
    from gr_robot_control.nodes.controller import ControllerNode
    st = write_spacetime(tmp_path / 'st.yaml')
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('state_timeout_s', value=0.2),
        Parameter('stop_ramp_s', value=0.05), Parameter(**NO_SETTLE)])
    ros_graph.add_node(node)
    probe = StateProbe(ros_graph, name='fault_probe', v_mps=0.15)
    # driving steadily (0.3 s of commands): with no e-stop settle hold (NO_SETTLE) the first
    # commands come while the graph is still starting up
    ros_graph.wait_for(lambda: probe.moving() and len(probe.cmds) > 30, 20.0,
                       'the controller driving')
    return node, probe


def test_mocap_dropout_of_half_a_second_stops_then_resumes(driving, ros_graph):
    node, probe = driving
    probe.publishing = False
    time.sleep(0.02)
    t_last = probe.last_pub_s
    time.sleep(0.5)
    probe.publishing = True
    ros_graph.wait_for(lambda: probe.first_zero_after(t_last) is not None, 10.0, 'zero')
    assert probe.first_zero_after(t_last) - t_last <= 0.2 + 0.05 + MARGIN_S
    t_back = time.time()
    ros_graph.wait_for(lambda: probe.moving() and probe.cmds[-1][0] > t_back, 10.0, 'resumed')
    assert node.core.safety.latched_reason == ''        # a dropout never latches


def test_parameter_change_storm_keeps_the_node_consistent_and_driving(
        driving, ros_graph, tmp_path):
    node, probe = driving
    rng = random.Random(7)
    bad_file = tmp_path / 'bad.yaml'
    bad_file.write_text('/**:\n  ros__parameters: {spacetime: {name: x}}\n')
    good_file = write_spacetime(tmp_path / 'st2.yaml', name='storm_target')
    choices = [
        ('control_rate_hz', lambda: rng.choice([50.0, 100.0, 0.0, -1.0, 1e9, float('nan')])),
        ('state_timeout_s', lambda: rng.choice([0.1, 0.3, 0.0, -0.2, 20.0])),
        ('stop_ramp_s', lambda: rng.choice([0.0, 0.05, 0.1, -1.0, 99.0])),
        ('r_soft_m', lambda: rng.choice([0.5, 0.8, 1.05, 2.0, -1.0])),
        ('lead_s', lambda: rng.choice([0.0, 0.02, 0.6, -0.1])),
        ('spacetime', lambda: rng.choice([str(good_file), str(bad_file), '/no/such.yaml'])),
    ]
    accepted = rejected = 0
    t0 = time.monotonic()
    for _ in range(150):
        name, value = rng.choice(choices)
        res = node.set_parameters([Parameter(name, value=value())])[0]
        if res.successful:
            accepted += 1
        else:
            rejected += 1
            assert res.reason                       # every rejection says why
        cfg = node.params.config if hasattr(node, 'params') else None
        if cfg is not None:
            assert cfg.r_soft_m < cfg.r_hard_m and cfg.control_rate_hz >= 1.0
            assert math.isfinite(cfg.control_rate_hz)
    assert accepted > 10 and rejected > 10
    assert time.monotonic() - t0 < 60.0
    # restore a sane configuration, then the robot must still be driving
    for p in (Parameter('control_rate_hz', value=100.0), Parameter('state_timeout_s', value=0.2),
              Parameter('stop_ramp_s', value=0.05), Parameter('r_soft_m', value=1.0),
              Parameter('lead_s', value=0.0), Parameter('spacetime', value=str(good_file))):
        assert node.set_parameters([p])[0].successful, p.name
    t1 = time.time()
    ros_graph.wait_for(lambda: probe.moving() and probe.cmds[-1][0] > t1, 10.0, 'driving')
    ros_graph.wait_for(lambda: probe.facts and probe.facts[-1]['name'] == 'storm_target', 10.0,
                       'the last good spacetime is the published one')
    assert node.core.law.tables.name == 'storm_target'


def test_estop_during_a_spacetime_switch_stops_and_latches(driving, ros_graph, tmp_path):
    node, probe = driving
    flat = write_flat(tmp_path / 'flat.yaml')
    t0 = time.time()
    probe.pub_estop.publish(Bool(data=True))
    res = node.set_parameters([Parameter('spacetime', value=str(flat))])[0]
    assert res.successful
    ros_graph.wait_for(lambda: probe.first_zero_after(t0) is not None, 10.0, 'zero')
    assert probe.first_zero_after(t0) - t0 <= 0.01 + MARGIN_S
    time.sleep(0.3)
    # every command since the first zero (≥ 10; a loaded test process may have received fewer
    # than 10 in the 0.3 s, so the last 10 could predate the e-stop)
    first = probe.first_zero_after(t0)
    ros_graph.wait_for(lambda: len(probe.since(first)) >= 10, 10.0, 'commands while latched')
    assert all(v == 0.0 and w == 0.0 for _s, v, w in probe.since(first))
    assert 'e-stop' in node.core.safety.latched_reason
    assert node.core.law.tables.name == 'test_flat'      # the switch happened, whole
    ros_graph.wait_for(lambda: probe.facts and probe.facts[-1]['name'] == 'test_flat', 10.0,
                       'new fact')
    probe.pub_estop.publish(Bool(data=False))
    cli = probe.node.create_client(Trigger, '/gr/controller/reset')
    assert cli.wait_for_service(timeout_sec=10.0)
    fut = cli.call_async(Trigger.Request())
    ros_graph.wait_for(fut.done, 10.0, 'reset')
    t1 = time.time()
    ros_graph.wait_for(lambda: probe.moving() and probe.cmds[-1][0] > t1, 10.0, 'driving')
    ros_graph.wait_for(lambda: probe.cmds[-1][2] == 0.0, 10.0, 'flat: k = 0 ⇒ ω = 0')


# ------------------------------------------------------------------ IMU abuse (tilt filter)
def test_imu_spikes_saturation_and_nan_never_crash_the_tilt_filter(ros_graph):
    from gr_tracking_bridge.nodes.tilt_filter import TiltFilter
    node = TiltFilter(context=ros_graph.context, namespace='/gr',
                      parameter_overrides=[Parameter('startup_bias_s', value=0.0)])
    ros_graph.add_node(node)
    probe = ros_graph.create_node('imu_probe', namespace='/gr')
    pub = probe.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
    cmd = probe.create_publisher(TwistStamped, 'cmd_vel', RELIABLE1)
    outs: list[Odometry] = []
    probe.create_subscription(Odometry, 'tilt/odom', outs.append, qos_profile_sensor_data)
    rng = random.Random(3)
    kinds = ['ok', 'spike', 'saturated', 'nan', 'inf', 'zero_quat']
    sent = dict.fromkeys(kinds, 0)
    t_ns = probe.get_clock().now().nanoseconds
    for i in range(600):
        kind = 'ok' if i < 200 else rng.choice(kinds)
        sent[kind] += 1
        m = Imu()
        t_ns += 5_000_000                                  # 200 Hz stamps
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        m.header.frame_id = 'imu_link'
        a = [0.0, 0.0, 9.80665]
        g = [0.0, 0.0, 0.0]
        if kind == 'spike':
            a = [rng.uniform(-500, 500) for _ in range(3)]
            g = [rng.uniform(-100, 100) for _ in range(3)]
        elif kind == 'saturated':
            a = [156.9, -156.9, 156.9]                     # a ±16 g part pinned at its rails
            g = [34.9, 34.9, -34.9]                        # ±2000 deg/s
        elif kind == 'nan':
            a[rng.randrange(3)] = float('nan')
        elif kind == 'inf':
            g[rng.randrange(3)] = float('inf')
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = a
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = g
        m.orientation_covariance[0] = -1.0                 # no orientation estimate (REP 145)
        pub.publish(m)
        if i % 10 == 0:
            c = TwistStamped()
            c.header.stamp = probe.get_clock().now().to_msg()
            c.twist.linear.x = 0.0
            cmd.publish(c)
        time.sleep(0.002)
    ros_graph.wait_for(lambda: node.bad_inputs > 0 and len(outs) > 5, 20.0, 'tilt output')
    time.sleep(0.3)
    assert node.callback_errors == 0
    assert node.bad_inputs >= 1                             # NaN/inf dropped and counted
    for o in outs:
        vals = [o.pose.pose.position.x, o.pose.pose.orientation.z, o.pose.pose.orientation.w]
        assert all(math.isfinite(v) for v in vals), o


# ------------------------------------------------------------------ kill -9 (processes)
NS = ['-r', '__ns:=/gr']


def test_kill_9_of_the_controller_stops_the_plant_and_a_restart_rejoins(node_process,
                                                                        ros_graph, tmp_path):
    """plant (wall clock, motor watchdog cmd_timeout_s = 0.5 s), state and controller as
    processes; the controller is SIGKILLed mid-orbit, then started again."""
    st = write_spacetime(tmp_path / 'st.yaml')
    plant = node_process('gr_membrane_model.nodes.plant', ros_args=NS + [
        '-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2', '-p', 'initial_v_mps:=0.0',
        '-p', 'cmd_timeout_s:=0.5', '-p', 'imu_rate_hz:=0.0'])
    node_process('gr_tracking_bridge.nodes.state', ros_args=NS)
    ctrl_args = NS + NO_SETTLE_ARGS + ['-p', f'spacetime:={st}']
    ctrl = node_process('gr_robot_control.nodes.controller', ros_args=ctrl_args)
    probe = ros_graph.create_node('kill_probe', namespace='/gr')
    truth: list[tuple[float, float]] = []
    # by the plant's stamp (its now(), the wall clock): when the motors stopped, not when
    # this loaded test process received it
    probe.create_subscription(Odometry, 'sim/ground_truth', lambda m: truth.append(
        (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.twist.twist.linear.x)), 10)

    def moving_since(t):
        return any(s > t and v > 0.08 for s, v in truth[-20:])
    ros_graph.wait_for(lambda: moving_since(0.0) or not ctrl.alive(), 60.0, 'orbiting')
    assert ctrl.alive() and plant.alive()
    ctrl.kill()
    t_kill = time.time()
    ros_graph.wait_for(lambda: any(s > t_kill and abs(v) < 0.005 for s, v in truth[-20:]),
                       10.0, 'the plant stopped')
    stopped_at = next(s for s, v in truth if s > t_kill and abs(v) < 0.005)
    print(f'plant at rest {stopped_at - t_kill:.3f} s after the kill')
    # watchdog 0.5 s + motor lag (0.03 s, to 0.5 % of 0.16 m/s: ~5 τ) + a loaded machine
    assert stopped_at - t_kill <= 0.5 + 0.2 + 0.5
    assert plant.alive()
    # a restarted controller rejoins (the plant and state never noticed) and drives again
    ctrl2 = node_process('gr_robot_control.nodes.controller', ros_args=ctrl_args,
                         name='controller_restarted')
    t_restart = time.time()
    ros_graph.wait_for(lambda: moving_since(t_restart) or not ctrl2.alive(), 60.0, 'rejoined')
    assert ctrl2.alive() and plant.alive()


def test_sim_clock_jump_backwards_keeps_the_state_triggered_controller_commanding(
        ros_graph, tmp_path):
    """use_sim_time with trigger=state (the accelerated sim's setting); a second /clock source
    (e.g. a bag played with --clock by mistake) jumps time back by 90 s: commands must go on
    (not stop until the clock catches up), and stop within the state timeout if the state goes
    silent right after the jump."""
    from rosgraph_msgs.msg import Clock
    from gr_robot_control.nodes.controller import ControllerNode
    from gr_tracking_bridge.nodes.state import state_qos
    st = write_spacetime(tmp_path / 'st.yaml')
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('use_sim_time', value=True),
        Parameter('trigger', value='state'), Parameter('use_qos_deadline', value=False),
        Parameter('state_timeout_s', value=0.2), Parameter('stop_ramp_s', value=0.05)])
    ros_graph.add_node(node)
    probe = ros_graph.create_node('clock_probe', namespace='/gr')
    pub_clock = probe.create_publisher(Clock, '/clock', 10)
    pub_state = probe.create_publisher(Odometry, 'state/odom', state_qos(0.1))
    cmds: list[tuple[float, float]] = []
    probe.create_subscription(TwistStamped, 'cmd_vel', lambda m: cmds.append(
        (time.time(), m.twist.linear.x)), RELIABLE1)
    sim = {'t_ns': 100_000_000_000, 'state': True}

    def tick():
        sim['t_ns'] += 10_000_000
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(sim['t_ns'], 1_000_000_000)
        pub_clock.publish(c)
        if sim['state']:
            m = Odometry()
            m.header.stamp = c.clock
            m.header.frame_id = 'membrane'
            m.pose.pose.position.x = 0.3
            m.pose.pose.orientation.z = math.sin(math.pi / 4)
            m.pose.pose.orientation.w = math.cos(math.pi / 4)
            m.twist.twist.linear.x = 0.15
            pub_state.publish(m)
    probe.create_timer(0.01, tick)
    ros_graph.wait_for(lambda: cmds and cmds[-1][1] > 0.05, 20.0, 'driving on sim time')
    sim['t_ns'] = 10_000_000_000                       # back by 90 s
    t_jump = time.time()
    ros_graph.wait_for(lambda: sum(1 for s, v in cmds if s > t_jump + 0.3 and v > 0.05) > 10,
                       10.0, 'commands go on after the jump')
    sim['state'] = False
    t_silent = time.time()
    ros_graph.wait_for(lambda: any(s > t_silent and v == 0.0 for s, v in cmds), 10.0, 'zero')
    zero_at = next(s for s, v in cmds if s > t_silent and v == 0.0)
    assert zero_at - t_silent <= 0.2 + 0.05 + MARGIN_S + 0.2
