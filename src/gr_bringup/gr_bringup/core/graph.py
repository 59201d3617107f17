"""The one description of the control graph, for both start paths.

`describe(GraphOptions(...))` lists the nodes (package, executable, module, class, parameters,
parameter files, remaps) of the sim or the hardware graph. The launch files
(`gr_bringup/launch/{sim,hardware}.launch.py`) turn it into launch_ros `Node` actions; the
in-process bringup (`gr-bringup`, `gr_bringup.cli.bringup`) imports each class lazily by
module path and runs them on one executor. Hardware mode replaces the plant by the NatNet bridge
(the IMU driver and the motor driver are the robot's own, on `imu/data` and `cmd_vel`); nothing
else changes.

    sim:       plant → mocap/pose → state → state/odom → controller → cmd_vel → plant
               (the plant simulates robot × truth on membrane × truth; the graph believes
               believed_robot / believed_membrane where given, else the same files)
    hardware:  natnet_bridge → mocap/pose → state → state/odom → controller → cmd_vel → robot
    either:    imu/data → tilt_filter → tilt/odom → controller (state_source: tilt)
               recorder (record: true)
    calibration_run: true  the calibration routine's player (gr_robot_control calibration_run)
               drives instead of the controller: state/odom → calibration_run → cmd_vel
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any

MODES = ('sim', 'hardware')
STATE_SOURCES = ('mocap', 'tilt')


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph, as both start paths need it."""

    name: str
    package: str
    executable: str
    module: str
    class_name: str
    parameters: dict = field(default_factory=dict)
    parameter_files: tuple = ()
    remappings: tuple = ()


@dataclass(frozen=True)
class GraphOptions:
    """The launch arguments (`spacetime`, `robot`, `membrane`, `namespace`, `state_source`,
    `record`) plus the sim-only knobs.

    Truth and belief (sim, docs/truth.md): the plant simulates `robot` and `membrane` as
    `truth` (a truth file, '' = the perfect twin) makes them differ; the controller, the tilt
    filter, the markers and the plant's motor driver (`driver_robot`) read `believed_robot` /
    `believed_membrane` ('' = `robot` / `membrane`), e.g. files calibrated on that world. On
    hardware the world is the lab: `robot`, `membrane` (or the believed_* ones) are what the
    graph reads, and a truth file is an error."""

    mode: str = 'sim'
    spacetime: str = 'schwarzschild_isotropic'
    robot: str = 'lab_vehicle'
    membrane: str = 'flat_floor'
    namespace: str = 'gr'
    state_source: str = 'mocap'
    record: bool = False
    record_dir: str = 'runs/record'
    use_sim_time: bool | None = None           # default: true in sim, false on hardware
    real_time_factor: float = 1.0
    plant: dict = field(default_factory=dict)   # extra plant parameters (initial state, noise)
    controller: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)
    natnet: dict = field(default_factory=dict)  # extra natnet_bridge parameters (hardware)
    tilt_filter: bool | None = None             # default: iff tilt is state or fallback source
    markers: bool = False                       # prediction_markers (viz/markers, Foxglove)
    tilt: dict = field(default_factory=dict)    # extra tilt_filter parameters (start, gate)
    vehicle_link: bool = False                  # hardware: also run vehicle_link (the motors, IMU)
    vehicle: dict = field(default_factory=dict)  # extra vehicle_link parameters
    truth: str = ''                  # sim: the plant's truth file (path or bare name), '' = none
    believed_robot: str = ''         # the robot file the graph reads; '' = robot
    believed_membrane: str = ''      # the membrane file the graph reads; '' = membrane
    calibration_run: bool = False    # the routine player drives instead of the controller
    calibration: dict = field(default_factory=dict)  # extra calibration_run parameters

    def __post_init__(self):
        if not isinstance(self.calibration_run, bool):
            raise ValueError(f'calibration_run must be true or false, got '
                             f'{self.calibration_run!r}')
        if self.mode not in MODES:
            raise ValueError(f'mode must be one of {"|".join(MODES)}, got {self.mode!r}')
        if self.state_source not in STATE_SOURCES:
            raise ValueError(f'state_source must be one of {"|".join(STATE_SOURCES)}, '
                             f'got {self.state_source!r}')
        for name in ('spacetime', 'robot', 'membrane'):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f'{name} must be a non-empty string, got '
                                 f'{getattr(self, name)!r}')
        if not self.real_time_factor > 0:
            raise ValueError(f'real_time_factor must be > 0, got {self.real_time_factor!r}')
        for name in ('truth', 'believed_robot', 'believed_membrane'):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f'{name} must be a string (a path or bare name, or empty for '
                                 f'none), got {getattr(self, name)!r}')
        if self.truth and self.mode != 'sim':
            raise ValueError(f'truth describes the simulated world (mode sim); the {self.mode} '
                             f'graph runs on the real one, got truth={self.truth!r}')

    @property
    def graph_robot(self) -> str:
        """The robot file the graph (controller, markers, vehicle_link) reads."""
        return self.believed_robot or self.robot

    @property
    def graph_membrane(self) -> str:
        """The membrane file the graph (controller, tilt filter) reads."""
        return self.believed_membrane or self.membrane

    @property
    def control_rate_hz(self) -> float:
        """The rate of the graph's driver (controller or calibration_run): the plant's
        lockstep rate in the accelerated sim."""
        if self.calibration_run:
            return float(self.calibration.get('control_rate_hz', 100.0))
        return float(self.controller.get('control_rate_hz', 100.0))

    @property
    def sim_time(self) -> bool:
        return (self.mode == 'sim') if self.use_sim_time is None else bool(self.use_sim_time)


def package_config(package: str, filename: str) -> str | None:
    """A package's config file: installed share/<pkg>/config, else the source tree."""
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        p = Path(prefix) / 'share' / package / 'config' / filename
        if p.is_file():
            return str(p)
    here = Path(__file__).resolve()
    for parent in here.parents:
        p = parent / 'src' / package / 'config' / filename
        if p.is_file():
            return str(p)
    return None


def _controller(opts: GraphOptions, common: dict) -> NodeSpec:
    """The controller's NodeSpec."""
    return NodeSpec(
        'controller', 'gr_robot_control', 'controller', 'gr_robot_control.nodes.controller',
        'ControllerNode',
        {**common, 'spacetime': opts.spacetime, 'robot': opts.graph_robot,
         'membrane': opts.graph_membrane, 'state_source': opts.state_source,
         # no QoS deadline: any state/odom publisher must match (the age check stops a stale
         # robot within state_timeout_s); on a sim clock a wall-time deadline would not fit
         'use_qos_deadline': False,
         # lockstep sim: command at the control instants the state stamps reach; hardware:
         # command on every fresh estimate (no timer phase), lead_s the measured loop delay
         'trigger': 'state' if opts.mode == 'sim' and opts.sim_time else
         ('event' if opts.mode == 'hardware' else 'timer'),
         **({'lead_s': -1.0} if opts.mode == 'hardware' else {}),
         **opts.controller})


def describe(opts: GraphOptions) -> list[NodeSpec]:
    """Every node of the graph for these options, in start order."""
    common: dict[str, Any] = {'use_sim_time': opts.sim_time}
    nodes = []
    if opts.mode == 'sim':
        nodes.append(NodeSpec(
            'plant', 'gr_membrane_model', 'plant', 'gr_membrane_model.nodes.plant', 'Plant',
            {**common, 'robot': opts.robot, 'membrane': opts.membrane,
             # the world differs from the files by `truth`; its motor driver believes the
             # graph's robot file
             'truth': opts.truth, 'driver_robot': opts.believed_robot,
             'real_time_factor': float(opts.real_time_factor),
             # accelerated sim: the plant waits for each control period's command
             'lockstep_rate_hz': opts.control_rate_hz if opts.sim_time else 0.0,
             **opts.plant}))
    else:
        files = tuple(f for f in [package_config('gr_tracking_bridge', 'natnet_bridge.yaml')] if f)
        nodes.append(NodeSpec(
            'natnet_bridge', 'gr_tracking_bridge', 'natnet_bridge',
            'gr_tracking_bridge.nodes.natnet_bridge', 'NatNetBridge', {**common, **opts.natnet},
            files))
    nodes.append(NodeSpec('state', 'gr_tracking_bridge', 'state', 'gr_tracking_bridge.nodes.state',
                          'StateNode', {**common, **opts.state}))
    # the tilt filter feeds the controller as its source or as its fallback_source
    wants_tilt = 'tilt' in (opts.state_source, opts.controller.get('fallback_source'))
    run_tilt = wants_tilt if opts.tilt_filter is None else opts.tilt_filter
    if run_tilt:
        nodes.append(NodeSpec('tilt_filter', 'gr_tracking_bridge', 'tilt_filter',
                              'gr_tracking_bridge.nodes.tilt_filter', 'TiltFilter',
                              {**common, 'membrane': opts.graph_membrane, **opts.tilt}))
    if opts.calibration_run:
        # the routine's player drives; it feeds the believed membrane's turning forward
        nodes.append(NodeSpec(
            'calibration_run', 'gr_robot_control', 'calibration_run',
            'gr_robot_control.nodes.calibration_run', 'CalibrationRunNode',
            {**common, 'robot': opts.graph_robot, 'membrane': opts.graph_membrane,
             'trigger': 'state' if opts.mode == 'sim' and opts.sim_time else 'timer',
             **opts.calibration}))
    else:
        nodes.append(_controller(opts, common))
    if opts.markers:
        nodes.append(NodeSpec('prediction_markers', 'gr_live_view', 'prediction_markers',
                              'gr_live_view.nodes.prediction_markers', 'PredictionMarkers',
                              {**common, 'robot': opts.graph_robot}))
    if opts.mode == 'hardware' and opts.vehicle_link:
        # the robot's motors and IMU over the vehicle link protocol (docs/vehicle_link.md)
        files = tuple(f for f in [package_config('gr_robot_control', 'vehicle_link.yaml')] if f)
        nodes.append(NodeSpec('vehicle_link', 'gr_robot_control', 'vehicle_link',
                              'gr_robot_control.nodes.vehicle_link', 'VehicleLink',
                              {**common, 'robot': opts.graph_robot, **opts.vehicle}, files))
    if opts.record:
        nodes.append(NodeSpec('recorder', 'gr_recording', 'recorder',
                              'gr_recording.nodes.recorder', 'Recorder',
                              {**common, 'output_dir': opts.record_dir}))
    return nodes


TOPICS = (
    # (topic, type, from, to) — the topic contract; relative names under the namespace
    ('mocap/pose', 'geometry_msgs/PoseStamped (frame membrane)', 'natnet_bridge | plant',
     'state'),
    ('imu/data', 'sensor_msgs/Imu (REP 145)', 'IMU driver | plant', 'tilt_filter'),
    ('state/odom', 'nav_msgs/Odometry (membrane → base_link)', 'state', 'controller, recorder'),
    ('tilt/odom', 'nav_msgs/Odometry (r = position.x, θ = yaw)', 'tilt_filter', 'controller'),
    ('cmd_vel', 'geometry_msgs/TwistStamped (stamped now())', 'controller | calibration_run',
     'plant | motor driver'),
    ('wheel_speeds', 'std_msgs/Float64MultiArray [left, right] rad/s', 'controller',
     'microcontroller'),
    ('estop', 'std_msgs/Bool (any QoS: reliable or best effort, volatile or latched)',
     'operator', 'controller'),
    ('estop/latched', 'std_msgs/Bool (transient local): true while latched, zero until reset',
     'controller', 'gr-estop, operator'),
    ('spacetime', 'std_msgs/String JSON (transient local)', 'controller', 'recorder, analysis'),
    ('calibration/status', 'std_msgs/String JSON (transient local): phase, progress, start '
     'pose', 'calibration_run', 'gr-demo --calibrate, operator, recorder'),
    ('sim/ground_truth', 'nav_msgs/Odometry', 'plant', 'tests, recorder'),
    ('/clock', 'rosgraph_msgs/Clock (use_sim_time)', 'plant', 'every node'),
    ('/diagnostics', 'diagnostic_msgs/DiagnosticArray', 'every node', 'operator'),
    ('viz/markers', 'visualization_msgs/MarkerArray (latched; markers: true)',
     'prediction_markers', 'Foxglove 3D panel'),
    ('joint_states', 'sensor_msgs/JointState (wheels)', 'vehicle_link', 'operator, recorder'),
    ('wheel/odom', 'nav_msgs/Odometry (encoders, odom → base_link)', 'vehicle_link',
     'operator, recorder'),
    ('battery', 'sensor_msgs/BatteryState', 'vehicle_link', 'operator, recorder'),
)


def launch_arguments() -> dict:
    """Launch argument names → (default, description); shared by both launch files."""
    d = GraphOptions()
    return {
        'spacetime': (d.spacetime, 'spacetime file (bare name or path)'),
        'robot': (d.robot, 'robot file (bare name or path)'),
        'membrane': (d.membrane, 'membrane file (bare name or path)'),
        'namespace': (d.namespace, 'namespace of every node'),
        'state_source': (d.state_source, 'mocap | tilt'),
        'record': ('false', 'true: also run the recorder'),
        'markers': ('false', 'true: also draw the prediction on viz/markers (Foxglove)'),
        'calibration_run': ('false', 'true: the calibration routine player drives instead of '
                            'the controller (docs/tilt.md, "The calibration run")'),
    }


# sim-only launch arguments (sim.launch.py)
SIM_ARGUMENTS = {
    'truth': ('', 'truth file of the simulated world (path or bare name in config/truth/, '
                  "docs/truth.md): how the plant's robot and membrane differ from the files "
                  "the graph reads; '' = the perfect twin"),
}


# hardware launch arguments → natnet_bridge parameters; '' (the default) keeps the value of
# natnet_bridge.yaml, the lab's, so `server_address:=127.0.0.1 local_interface:=127.0.0.1
# transport:=unicast command_port:=...` rehearses the hardware graph on loopback, no file edited
NATNET_ARGUMENTS = {
    'server_address': (str, "NatNet server (the Motive PC); '' = natnet_bridge.yaml "
                            '(lab: 192.168.1.10)'),
    'local_interface': (str, "this host's NIC on the mocap network; '' = natnet_bridge.yaml "
                             '(lab: 192.168.1.20)'),
    'transport': (str, "multicast | unicast, as Motive streams; '' = natnet_bridge.yaml "
                       '(lab: multicast)'),
    'multicast_group': (str, "Motive's multicast group; '' = natnet_bridge.yaml "
                             '(lab: 239.255.42.99)'),
    'command_port': (int, "Motive's command port; '' = natnet_bridge.yaml (lab: 1510)"),
    'data_port': (int, "Motive's data port; '' = natnet_bridge.yaml (lab: 1511)"),
}


def natnet_overrides(values: dict) -> dict:
    """natnet_bridge parameters from launch-argument strings (empty ones are left out)."""
    out: dict[str, Any] = {}
    for name, (kind, _) in NATNET_ARGUMENTS.items():
        value = values.get(name)
        text = '' if value is None else str(value).strip()
        if not text:
            continue
        if kind is int:
            try:
                port = int(text)
            except ValueError:
                raise ValueError(f'{name} must be a port number, got {text!r}') from None
            if not 0 <= port <= 65535:
                raise ValueError(f'{name} must be in [0, 65535], got {port}')
            out[name] = port
        else:
            out[name] = text
    return out


def _bool(text: str, name: str = 'record') -> bool:
    t = str(text).strip().lower()
    if t in ('true', '1', 'yes', 'on'):
        return True
    if t in ('false', '0', 'no', 'off', ''):
        return False
    raise ValueError(f'{name} must be true or false, got {text!r}')


def options_from_launch(mode: str, values: dict) -> GraphOptions:
    """GraphOptions from resolved launch-argument strings."""
    return GraphOptions(mode=mode, spacetime=values['spacetime'], robot=values['robot'],
                        truth=str(values.get('truth') or '').strip() if mode == 'sim' else '',
                        membrane=values['membrane'], namespace=values['namespace'],
                        state_source=values['state_source'], record=_bool(values['record']),
                        markers=_bool(values.get('markers', 'false'), 'markers'),
                        natnet=natnet_overrides(values) if mode == 'hardware' else {},
                        calibration_run=_bool(values.get('calibration_run', 'false'),
                                              'calibration_run'),
                        vehicle_link=_bool(values.get('vehicle_link', 'false')))


def launch_nodes(mode: str, values: dict) -> list:
    """launch_ros Node actions of the graph (imports launch_ros here, never at module level)."""
    from launch_ros.actions import Node
    opts = options_from_launch(mode, values)
    actions = []
    for spec in describe(opts):
        actions.append(Node(package=spec.package, executable=spec.executable, name=spec.name,
                            namespace=opts.namespace, output='screen',
                            parameters=[*spec.parameter_files, spec.parameters],
                            remappings=list(spec.remappings)))
    return actions


def launch_description(mode: str):
    """The LaunchDescription of sim.launch.py / hardware.launch.py (real Jazzy installs)."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration

    args = launch_arguments()
    if mode == 'sim':
        args.update(SIM_ARGUMENTS)
    if mode == 'hardware':
        args = {**args, 'membrane': ('lab_spandex', args['membrane'][1])}
        args.update({name: ('', desc) for name, (_, desc) in NATNET_ARGUMENTS.items()})
        args['vehicle_link'] = ('false', 'true: also run vehicle_link, the link to the motors '
                                'and IMU of the robot (docs/vehicle_link.md)')

    def _nodes(context):
        values = {name: LaunchConfiguration(name).perform(context) for name in args}
        return launch_nodes(mode, values)

    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=desc)
         for name, (default, desc) in args.items()] + [OpaqueFunction(function=_nodes)])


def topic_table() -> str:
    from gr_common.core.param_schema import md_cell
    lines = ['| topic | type | from | to |', '|---|---|---|---|']
    lines += [f'| `{t}` | {md_cell(ty)} | {md_cell(a)} | {md_cell(b)} |'
              for t, ty, a, b in TOPICS]
    return '\n'.join(lines)


def parameter_tables() -> str:
    """Markdown tables of every parameter of the nodes C owns, generated from their schemas."""
    from gr_common.core.param_schema import markdown_table
    from gr_membrane_model.core.plant import PlantConfig
    from gr_robot_control.core.calibration_run import CalibrationRunConfig
    from gr_robot_control.core.controller import ControllerConfig
    from gr_robot_control.core.robot import RobotParams
    from gr_robot_control.core.vehicle_session import VehicleLinkConfig
    from gr_tracking_bridge.core.state_estimator import StateConfig
    parts = []
    for title, schema in (('controller (`ros2 run gr_robot_control controller`)',
                           ControllerConfig),
                          ('state (`ros2 run gr_tracking_bridge state`)', StateConfig),
                          ('plant (`ros2 run gr_membrane_model plant`)', PlantConfig),
                          ('robot file (`config/robots/*.yaml`, under `robot:`)', RobotParams),
                          ('vehicle_link (`ros2 run gr_robot_control vehicle_link`)',
                           VehicleLinkConfig),
                          ('calibration_run (`ros2 run gr_robot_control calibration_run`)',
                           CalibrationRunConfig)):
        parts.append(f'### {title}\n\n{markdown_table(schema)}\n')
    return '\n'.join(parts)


GENERATED_BEGIN = '<!-- generated: gr_bringup.core.graph (do not edit by hand) -->'
GENERATED_END = '<!-- end generated -->'


def render_docs(text: str) -> str:
    """`text` with the generated block (topic table + parameter tables) refreshed."""
    block = (f'{GENERATED_BEGIN}\n## Topics\n\n{topic_table()}\n\n## Parameters\n\n'
             f'{parameter_tables()}\n{GENERATED_END}')
    if GENERATED_BEGIN in text and GENERATED_END in text:
        head, rest = text.split(GENERATED_BEGIN, 1)
        return head + block + rest.split(GENERATED_END, 1)[1]
    return text.rstrip('\n') + '\n\n' + block + '\n'


if __name__ == '__main__':   # python -m gr_bringup.core.graph docs/closed_loop.md
    import sys
    target = Path(sys.argv[1])
    target.write_text(render_docs(target.read_text() if target.exists() else ''))
