"""The controller's e-stop settle hold (`estop_settle_s`): how long a wall-clock controller holds
its first motion command so a latched e-stop published before it started stops it first.

The default is EstopInput.SETTLE_S (4.5 s, longer than Fast DDS's 3 s announcement period; the
late joiner of tests/test_estop_any_publisher.py runs with it); tests that have no standing
e-stop set it to 0 (controller_probe.NO_SETTLE). Here: the parameter sets the hold, read-only,
and a sim clock has none.
"""
from __future__ import annotations

import time

from closed_loop_support import write_spacetime
from controller_probe import StateProbe
from gr_common.ros.qos_guard import EstopInput
from gr_robot_control.core.controller import ControllerConfig
from gr_robot_control.nodes.controller import ControllerNode
from rclpy.parameter import Parameter

HOLD_S = 1.0


def test_default_settle_is_the_estop_inputs_and_outlasts_the_dds_announcement_period():
    assert ControllerConfig().estop_settle_s == EstopInput.SETTLE_S > 3.0
    assert EstopInput.MAX_HOLD_S - EstopInput.SETTLE_S == 1.5


def test_estop_settle_s_holds_the_first_command_that_long_and_is_read_only(ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    t_before = time.time()
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('estop_settle_s', value=HOLD_S)])
    ros_graph.add_node(node)
    assert (node.estop_input.settle_s, node.estop_input.max_hold_s) == (HOLD_S, HOLD_S + 1.5)
    probe = StateProbe(ros_graph)          # state at once, and a latched standing `false`
    ros_graph.wait_for(probe.moving, 20.0, 'the controller driving')
    # the command stamps are the controller's wall clock: its first one comes after the hold
    assert probe.cmds[0][0] - t_before >= HOLD_S, probe.cmds[0][0] - t_before
    assert node.first_command_s - t_before >= HOLD_S
    result = node.set_parameters([Parameter('estop_settle_s', value=0.0)])[0]
    assert not result.successful
    assert node.get_parameter('estop_settle_s').value == HOLD_S


def test_a_sim_clock_controller_has_no_settle_hold(ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    node = ControllerNode(context=ros_graph.context, namespace='/gr', parameter_overrides=[
        Parameter('spacetime', value=str(st)), Parameter('use_sim_time', value=True)])
    ros_graph.add_node(node)
    assert node.estop_input.settle_s == 0.0
    assert node.estop_input.max_hold_s == EstopInput.MAX_HOLD_S
