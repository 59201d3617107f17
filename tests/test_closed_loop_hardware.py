"""Hardware mode rehearsed on loopback: the plant plays the robot and, through the NatNet
emulator, the OptiTrack; the hardware graph (natnet_bridge → state → controller) closes the loop
over real UDP and DDS, with nothing but the pose source changed."""
import math

from closed_loop_support import write_spacetime
from geometry_msgs.msg import TwistStamped
from gr_bringup.cli.bringup import Bringup
from gr_bringup.core.graph import GraphOptions
from gr_membrane_model.nodes.plant import Plant
from gr_tracking_bridge.nodes.natnet_emulator import NatNetEmulatorNode
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy


def test_hardware_graph_drives_the_robot_through_natnet_on_loopback(ros_graph, tmp_path):
    st = write_spacetime(tmp_path / 'st.yaml')
    # the "robot": the plant, its own mocap/pose diverted so only the bridge provides it
    plant = ros_graph.add_node(Plant(
        context=ros_graph.context, namespace='/gr',
        cli_args=['--ros-args', '-r', 'mocap/pose:=sim/mocap_direct'],
        parameter_overrides=[Parameter('initial_x_m', value=0.3),
                             Parameter('initial_yaw_rad', value=1.2),
                             Parameter('imu_rate_hz', value=0.0)]))
    # the "OptiTrack": serves sim/ground_truth as NatNet on 127.0.0.1, any free port
    emu = ros_graph.add_node(NatNetEmulatorNode(
        context=ros_graph.context, namespace='/gr',
        parameter_overrides=[Parameter('command_port', value=0),
                             Parameter('bind_address', value='127.0.0.1'),
                             Parameter('rate_hz', value=120.0)]))
    # (no e-stop settle hold: no e-stop publisher in this test; the launched graph keeps it)
    opts = GraphOptions(mode='hardware', spacetime=str(st), controller={'estop_settle_s': 0.0},
                        natnet={'server_address': '127.0.0.1', 'local_interface': '127.0.0.1',
                                'transport': 'unicast',
                                'command_port': emu.emulator.command_port, 'keepalive_s': 0.2})
    b = Bringup(opts, context=ros_graph.context)
    nodes = b.start()
    assert list(nodes) == ['natnet_bridge', 'state', 'controller']
    for node in nodes.values():
        b.executor.remove_node(node)
        ros_graph.add_node(node)
    probe = ros_graph.create_node('hw_probe', namespace='/gr')
    cmds, truth = [], []
    probe.create_subscription(TwistStamped, 'cmd_vel', cmds.append,
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    probe.create_subscription(Odometry, 'sim/ground_truth', truth.append, 10)
    ros_graph.wait_for(lambda: len(cmds) > 50 and cmds[-1].twist.linear.x > 0.05, 60.0,
                       'the hardware graph driving the robot')
    ctrl = nodes['controller']
    r_true = math.hypot(*plant.sim.y[:2])
    assert abs(ctrl.core.r_m - r_true) < 0.01       # the state came through NatNet
    assert r_true != 0.3                              # and the robot moved
    assert not ctrl.params.config.use_qos_deadline    # no deadline: any state publisher fits
