"""The hardware graph rehearsed on loopback with launch arguments only, no file edited.

`hardware.launch.py server_address:=127.0.0.1 local_interface:=127.0.0.1 transport:=unicast
command_port:=<port>` is evaluated (launch itself is not installable here: minimal stand-ins
record the launch_ros `Node` actions it builds) and each Node is then started the way launch_ros
starts it: the package's executable with `-r __node:=<name> -r __ns:=<ns>`, the parameter files
and a parameters file of the node's dict. The robot is the plant (its own mocap/pose diverted)
and the OptiTrack the NatNet emulator serving on 127.0.0.1. Then `gr-bringup hardware` with the
same options drives the same robot. Every process is real, over DDS and UDP on loopback.
"""
from __future__ import annotations

from pathlib import Path
import socket

from geometry_msgs.msg import TwistStamped
from gr_bringup.core import graph
from launch_stand_in import stand_in_launch_modules
from nav_msgs.msg import Odometry
from process_support import gr_command, Proc, ROOT, script
import pytest
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
import yaml

LAUNCH = ROOT / 'src' / 'gr_bringup' / 'launch' / 'hardware.launch.py'


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _launch_nodes(monkeypatch, arguments: dict) -> list[dict]:
    """The Node actions hardware.launch.py builds for `arguments` (launch's defaults else)."""
    built, OpaqueFunction = stand_in_launch_modules(monkeypatch)
    ns: dict = {}
    exec(compile(LAUNCH.read_text(), str(LAUNCH), 'exec'), ns)
    ld = ns['generate_launch_description']()
    unknown = set(arguments) - set(built['args'])
    assert not unknown, f'not launch arguments of hardware.launch.py: {unknown}'
    context = {**built['args'], **arguments}
    for action in ld:
        if isinstance(action, OpaqueFunction):
            action.function(context)
    return built['nodes']


def _as_launch_ros_runs_it(node: dict, params_dir: Path) -> list[str]:
    """The command line launch_ros gives a Node: executable, remaps, parameter files."""
    cmd = script(node['package'], node['executable']) + [
        '--ros-args', '-r', f'__node:={node["name"]}', '-r', f'__ns:=/{node["namespace"]}']
    for i, p in enumerate(node['parameters']):
        if isinstance(p, dict):
            path = params_dir / f'{node["name"]}_{i}.yaml'
            path.write_text(yaml.safe_dump({'/**': {'ros__parameters': p}}))
            p = path
        cmd += ['--params-file', str(p)]
    for a, b in node['remappings']:
        cmd += ['-r', f'{a}:={b}']
    return cmd


def test_hardware_launch_arguments_default_to_the_lab_and_reject_a_bad_port():
    values = {**{k: v for k, (v, _) in graph.launch_arguments().items()},
              **dict.fromkeys(graph.NATNET_ARGUMENTS, '')}
    opts = graph.options_from_launch('hardware', values)
    assert opts.natnet == {}               # '' everywhere: natnet_bridge.yaml, the lab's
    bridge = graph.describe(opts)[0]
    lab = yaml.safe_load(Path(bridge.parameter_files[0]).read_text())['/**']['ros__parameters']
    assert lab['server_address'] == '192.168.1.10' and lab['transport'] == 'multicast'
    opts = graph.options_from_launch('hardware', {**values, 'server_address': '127.0.0.1',
                                                  'command_port': '4510'})
    assert opts.natnet == {'server_address': '127.0.0.1', 'command_port': 4510}
    assert graph.describe(opts)[0].parameters['server_address'] == '127.0.0.1'
    with pytest.raises(ValueError, match="command_port must be a port number, got 'x'"):
        graph.options_from_launch('hardware', {**values, 'command_port': 'x'})
    from gr_bringup.cli.bringup import build_parser, options_from_args
    a = build_parser().parse_args(['hardware', '--server-address', '127.0.0.1',
                                   '--multicast-group', '239.255.42.98', '--data-port', '4511'])
    assert options_from_args(a).natnet == {'server_address': '127.0.0.1',
                                           'multicast_group': '239.255.42.98', 'data_port': 4511}


@pytest.mark.slow
def test_hardware_graph_runs_from_launch_arguments_and_gr_bringup_on_loopback(
        monkeypatch, ros_graph, ros_domain_id, tmp_path):
    port = _free_udp_port()
    loopback = {'server_address': '127.0.0.1', 'local_interface': '127.0.0.1',
                'transport': 'unicast', 'command_port': str(port),
                'spacetime': 'flat', 'membrane': 'flat_floor'}
    nodes = _launch_nodes(monkeypatch, loopback)
    assert [n['name'] for n in nodes] == ['natnet_bridge', 'state', 'controller']
    assert nodes[0]['parameters'][-1]['server_address'] == '127.0.0.1'
    logs = tmp_path / 'logs'
    robot = [
        Proc(script('gr_membrane_model', 'plant') + [
            '--ros-args', '-r', '__ns:=/gr', '-r', 'mocap/pose:=sim/mocap_direct',
            '-p', 'initial_x_m:=0.3', '-p', 'initial_yaw_rad:=1.2', '-p', 'imu_rate_hz:=0.0',
            '-p', 'mocap_rate_hz:=100.0'], ros_domain_id, logs, 'plant'),
        Proc(script('gr_tracking_bridge', 'natnet_emulator') + [
            '--ros-args', '-r', '__ns:=/gr', '-p', 'bind_address:=127.0.0.1',
            '-p', f'command_port:={port}', '-p', 'transport:=unicast', '-p', 'rate_hz:=120.0'],
            ros_domain_id, logs, 'natnet_emulator')]
    launched = [Proc(_as_launch_ros_runs_it(n, tmp_path), ros_domain_id, logs, n['name'])
                for n in nodes]
    probe = ros_graph.create_node('hw_probe', namespace='/gr')
    cmds, odom, truth = [], [], []
    probe.create_subscription(TwistStamped, 'cmd_vel', cmds.append,
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    probe.create_subscription(Odometry, 'state/odom', odom.append, qos_profile_sensor_data)
    probe.create_subscription(Odometry, 'sim/ground_truth', truth.append, 10)
    procs = robot + launched
    try:
        def driving() -> bool:
            return len(cmds) > 50 and cmds[-1].twist.linear.x > 0.05
        ros_graph.wait_for(driving, 90.0, 'the launched hardware graph driving the robot')
        # the state came through NatNet on 127.0.0.1: it is where the robot is
        p, t = odom[-1].pose.pose.position, truth[-1].pose.pose.position
        assert abs(p.x - t.x) < 0.02 and abs(p.y - t.y) < 0.02
        for proc in launched:
            assert proc.stop() == 0 and 'Traceback' not in proc.stderr(), proc.describe()
        # the same rehearsal in one process: gr-bringup hardware with the same options
        cmds.clear()
        bringup = Proc(gr_command('gr-bringup') + [
            'hardware', '--spacetime', 'flat', '--membrane', 'flat_floor',
            '--server-address', '127.0.0.1', '--local-interface', '127.0.0.1',
            '--transport', 'unicast', '--command-port', str(port)],
            ros_domain_id, logs, 'gr-bringup')
        procs.append(bringup)
        ros_graph.wait_for(driving, 90.0, 'gr-bringup hardware driving the robot')
        assert 'natnet_bridge, state, controller in /gr' in bringup.stdout()
        assert bringup.stop() == 0 and 'Traceback' not in bringup.stderr(), bringup.describe()
    finally:
        for proc in procs:
            proc.stop()
