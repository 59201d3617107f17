"""Event-driven control (issue 14): `trigger: event` commands on every fresh state estimate, the
timer only a watchdog for a silent input; the hardware graph uses it with lead_s auto; the
in-process sim on the EventsExecutor keeps lockstep determinism and records with the recorder
on its own executor thread."""
import math
import statistics
import time

from closed_loop_support import write_spacetime
from controller_probe import NO_SETTLE, StateProbe
from gr_bringup.cli.bringup import Bringup, make_executor
from gr_bringup.core.graph import describe, GraphOptions
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.controller import ControlLaw, Controller, ControllerConfig
from gr_robot_control.core.robot import load_robot
from gr_robot_control.nodes.controller import ControllerNode
import pytest
from rclpy.parameter import Parameter

WATCHDOG_RATE_HZ = 20.0     # well below the probe's 100 Hz state stream


class StampedProbe(StateProbe):
    """StateProbe that also keeps the stamp of every state it published."""

    def __init__(self, ros_graph):
        super().__init__(ros_graph)
        self.sent: list[float] = []

    def _tick(self) -> None:
        super()._tick()
        if self.publishing:
            self.sent.append(self.node.get_clock().now().nanoseconds * 1e-9)


@pytest.fixture
def event_controller(ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('trigger', value='event'),
        Parameter('control_rate_hz', value=WATCHDOG_RATE_HZ),
        Parameter('state_timeout_s', value=0.2), Parameter('stop_ramp_s', value=0.0),
        Parameter(**NO_SETTLE)])
    ros_graph.add_node(node)
    probe = StampedProbe(ros_graph)
    # driving steadily (0.3 s of commands): with no e-stop settle hold (NO_SETTLE) the first
    # commands come while the graph is still starting up
    ros_graph.wait_for(lambda: probe.moving() and len(probe.cmds) > 30, 20.0,
                       'the controller driving')
    return node, probe


def test_event_trigger_commands_every_estimate_and_the_timer_only_watches(event_controller,
                                                                          ros_graph):
    node, probe = event_controller
    t0 = time.time()
    time.sleep(1.5)
    t1 = time.time()
    sent = [t for t in probe.sent if t0 <= t < t1]
    cmds = [s for s, v, _w in probe.cmds if t0 <= s < t1]
    assert len(sent) > 30
    # every estimate steps the loop: far more commands than the 20 Hz timer would give
    assert len(cmds) >= 0.9 * len(sent) > 1.5 * WATCHDOG_RATE_HZ * (t1 - t0)
    # a silent input: the watchdog takes over, ramps to zero and keeps publishing at its rate
    probe.publishing = False
    t_last = max(probe.sent)
    ros_graph.wait_for(lambda: probe.first_zero_after(t_last) is not None, 10.0, 'zero cmd')
    assert probe.first_zero_after(t_last) - t_last <= 0.2 + 1 / WATCHDOG_RATE_HZ + 0.15
    time.sleep(0.5)
    zeros = [s for s, v, w in probe.cmds if s > probe.first_zero_after(t_last)]
    assert all(v == 0.0 for s, v, _w in probe.cmds if s > probe.first_zero_after(t_last))
    gap = statistics.median(b - a for a, b in zip(zeros, zeros[1:]))
    assert 0.7 / WATCHDOG_RATE_HZ <= gap <= 1.6 / WATCHDOG_RATE_HZ
    probe.publishing = True
    ros_graph.wait_for(probe.moving, 10.0, 'recovers on fresh state')


def test_hardware_graph_commands_on_events_with_the_measured_loop_delay():
    spec = {s.name: s for s in describe(GraphOptions(mode='hardware'))}['controller']
    assert spec.parameters['trigger'] == 'event' and spec.parameters['lead_s'] == -1.0
    sim = {s.name: s for s in describe(GraphOptions(mode='sim'))}['controller']
    assert sim.parameters['trigger'] == 'state' and 'lead_s' not in sim.parameters
    # an explicit lead_s wins over the hardware default
    spec = {s.name: s for s in describe(GraphOptions(mode='hardware', controller={
        'lead_s': 0.02}))}['controller']
    assert spec.parameters['lead_s'] == 0.02


def test_auto_lead_is_motor_lag_plus_half_the_measured_command_interval(tmp_path):
    robot = load_robot(resolve_config('robots', 'lab_vehicle'))
    law = ControlLaw(load_spacetime(write_spacetime(tmp_path / 'st.yaml')), flat_floor())
    c = Controller(ControllerConfig(lead_s=-1.0, trigger='event'), law, robot)
    assert c.auto_lead_s() == pytest.approx(robot.motor_time_constant_s + 0.5 / 100.0)
    for i in range(200):                      # commands every 1/240 s
        c.update_state(i / 240.0, 0.3, math.pi / 2, 0.2, 0.0, stamp_s=i / 240.0)
        c.step(i / 240.0)
    assert c.command_interval_s == pytest.approx(1 / 240.0, rel=1e-6)
    assert c.auto_lead_s() == pytest.approx(robot.motor_time_constant_s + 0.5 / 240.0)
    with pytest.raises(ValueError, match='lead_s must be -1 .auto. or in'):
        ControllerConfig(lead_s=-0.5)


def test_unknown_executor_is_rejected_naming_it():
    with pytest.raises(ValueError, match="executor must be one of single|multi|events, got 'x'"):
        make_executor('x', None)


def _sim_run(domain_id, st, record_dir=None, sim_s=6.0):
    opts = GraphOptions(spacetime=str(st), real_time_factor=20.0, namespace='evsim',
                        record=record_dir is not None, record_dir=str(record_dir or ''),
                        plant={'initial_x_m': 0.3, 'initial_yaw_rad': 1.2,
                               'initial_v_mps': 0.16, 'imu_rate_hz': 0.0})
    b = Bringup(opts, domain_id=domain_id, parameter_services=False, executor='events')
    truth = {}
    try:
        nodes = b.start()
        sim, tick = nodes['plant'].sim, nodes['plant'].sim.tick

        def recording_tick():
            tick()
            if sim.t_ns % (24 * sim.dt_ns) == 0:       # every 0.1 sim s
                truth[sim.t_ns] = (float(sim.y[0]), float(sim.y[1]))
        sim.tick = recording_tick
        assert b.spin_until(lambda: sim.t_s >= sim_s, 120.0)
        rec = nodes.get('recorder')
        counts = None if rec is None else (rec.received, rec.dropped)
        return truth, nodes['controller'].commands, counts, b
    finally:
        b.shutdown()


def test_events_executor_sim_repeats_to_1e_3_and_records_beside_it(ros_domain_id, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    a, cmds_a, _, _ = _sim_run(ros_domain_id, st)
    b, cmds_b, counts, bringup = _sim_run(ros_domain_id, st, record_dir=tmp_path / 'rec')
    common = sorted(set(a) & set(b))
    assert len(common) > 30 and cmds_a > 300 and cmds_b > 300
    worst = max(math.hypot(a[t][0] - b[t][0], a[t][1] - b[t][1]) / math.hypot(*a[t])
                for t in common)
    assert worst <= 1e-3, worst
    assert bringup.recorder_thread          # the recorder spun on a thread of its own
    received, dropped = counts
    assert received > 1000 and dropped == 0
    bags = list((tmp_path / 'rec').glob('*/metadata.yaml'))
    assert len(bags) == 1, bags             # closed: the bag's metadata was written
