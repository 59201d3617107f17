"""The one graph description: both start paths, the launch files, the generated docs."""
import ast
from pathlib import Path

from gr_bringup.core import graph
from gr_bringup.core.graph import describe, GraphOptions
from launch_stand_in import stand_in_launch_modules
import pytest

ROOT = Path(__file__).resolve().parents[3]
LAUNCH = ROOT / 'src' / 'gr_bringup' / 'launch'


def test_sim_and_hardware_differ_only_by_the_pose_source():
    sim = describe(GraphOptions(mode='sim'))
    hw = describe(GraphOptions(mode='hardware'))
    assert [n.name for n in sim] == ['plant', 'state', 'controller']
    assert [n.name for n in hw] == ['natnet_bridge', 'state', 'controller']
    assert sim[1].module == hw[1].module and sim[2].module == hw[2].module
    assert sim[2].parameters['use_sim_time'] is True
    assert hw[2].parameters['use_sim_time'] is False


def test_options_add_tilt_filter_and_recorder():
    names = [n.name for n in describe(GraphOptions(state_source='tilt', record=True,
                                                   record_dir='/tmp/x'))]
    assert names == ['plant', 'state', 'tilt_filter', 'controller', 'recorder']
    ctrl = [n for n in describe(GraphOptions(state_source='tilt'))
            if n.name == 'controller'][0]
    assert ctrl.parameters['state_source'] == 'tilt'


@pytest.mark.parametrize('kwargs, match', [({'mode': 'real'}, 'mode must be one of sim'),
                                           ({'state_source': 'gps'}, 'state_source must be'),
                                           ({'spacetime': ''}, 'spacetime must be')])
def test_invalid_options_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GraphOptions(**kwargs)


def test_every_module_and_class_of_the_graph_exists():
    import importlib
    for opts in (GraphOptions(mode='sim', record=True), GraphOptions(mode='hardware')):
        for spec in describe(opts):
            mod = importlib.import_module(spec.module)
            assert hasattr(mod, spec.class_name), spec


@pytest.mark.parametrize('mode', ['sim', 'hardware'])
def test_launch_file_builds_the_nodes_of_the_description(monkeypatch, mode):
    path = LAUNCH / f'{mode}.launch.py'
    tree = ast.parse(path.read_text())
    top_imports = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not top_imports          # launch is imported inside generate_launch_description
    built, opaque = stand_in_launch_modules(monkeypatch)
    ns = {}
    exec(compile(path.read_text(), str(path), 'exec'), ns)
    ld = ns['generate_launch_description']()
    hardware_only = {'vehicle_link', *graph.NATNET_ARGUMENTS}
    sim_only = set(graph.SIM_ARGUMENTS)
    assert set(built['args']) - hardware_only - sim_only == {
        'spacetime', 'robot', 'membrane', 'namespace', 'state_source', 'record', 'markers',
        'calibration_run'}
    assert hardware_only <= set(built['args']) or mode != 'hardware'
    assert ('vehicle_link' in built['args']) == (mode == 'hardware')
    assert ('truth' in built['args']) == (mode == 'sim')
    ctx = dict(built['args'], record='true', state_source='tilt', markers='true')
    fn = [a for a in ld if isinstance(a, opaque)][0].function
    fn(ctx)
    names = [n['name'] for n in built['nodes']]
    want = [s.name for s in describe(graph.options_from_launch(mode, ctx))]
    assert names == want and 'recorder' in names and 'tilt_filter' in names
    assert 'prediction_markers' in names
    assert all(n['namespace'] == 'gr' for n in built['nodes'])
    built['nodes'].clear()
    fn(dict(ctx, calibration_run='true'))                  # the routine player drives instead
    names = [n['name'] for n in built['nodes']]
    assert 'calibration_run' in names and 'controller' not in names


@pytest.mark.parametrize('doc', ['docs/closed_loop.md'])
def test_docs_tables_are_generated_from_the_schemas(doc):
    text = (ROOT / doc).read_text()
    assert graph.render_docs(text) == text, f'run: python -m gr_bringup.core.graph {doc}'
    for name in ('control_rate_hz', 'state_timeout_s', 'mocap_rate_hz', 'velocity_cutoff_hz',
                 'wheel_separation_m', 'sim/ground_truth'):
        assert name in text


def test_foxglove_layout_is_json_naming_our_topics():
    import json
    layout = json.loads((ROOT / 'config' / 'foxglove' / 'gr_robot.json').read_text())
    text = json.dumps(layout)
    for topic in ('/gr/state/odom', '/gr/cmd_vel', '/gr/spacetime', '/gr/estop'):
        assert topic in text


def test_the_shipped_vehicle_link_file_loads_into_the_schema():
    from gr_membrane_model.core.spacetime_file import read_ros_parameters
    from gr_robot_control.core.vehicle_session import VehicleLinkConfig
    from gr_bringup.core.graph import describe, GraphOptions, package_config
    path = package_config('gr_robot_control', 'vehicle_link.yaml')
    cfg = VehicleLinkConfig.from_mapping(read_ros_parameters(path, ValueError))
    assert cfg.vehicle_port == 8870 and cfg.watchdog_ms == 200
    nodes = describe(GraphOptions(mode='hardware', vehicle_link=True,
                                  vehicle={'vehicle_address': '127.0.0.1'}))
    spec = nodes[[n.name for n in nodes].index('vehicle_link')]
    assert spec.parameter_files == (path,) and spec.parameters['vehicle_address'] == '127.0.0.1'
    assert 'vehicle_link' not in [n.name for n in describe(GraphOptions(mode='hardware'))]


def test_truth_reaches_only_the_plant_and_the_believed_files_only_the_graph():
    opts = GraphOptions(robot='lab_vehicle', membrane='lab_spandex', state_source='tilt',
                        truth='lab_tolerances', believed_robot='/cal/robot.yaml',
                        believed_membrane='/cal/membrane.yaml', markers=True)
    nodes = {n.name: n.parameters for n in describe(opts)}
    plant = nodes.pop('plant')
    assert (plant['robot'], plant['membrane']) == ('lab_vehicle', 'lab_spandex')
    assert (plant['truth'], plant['driver_robot']) == ('lab_tolerances', '/cal/robot.yaml')
    assert nodes['controller']['robot'] == '/cal/robot.yaml'
    assert nodes['controller']['membrane'] == '/cal/membrane.yaml'
    assert nodes['tilt_filter']['membrane'] == '/cal/membrane.yaml'
    assert nodes['prediction_markers']['robot'] == '/cal/robot.yaml'
    assert not any('truth' in p for p in nodes.values())
    # without believed files the graph reads the world's own files (the perfect twin's setup)
    plain = {n.name: n.parameters for n in describe(GraphOptions(membrane='lab_spandex'))}
    assert plain['controller']['membrane'] == 'lab_spandex'
    assert (plain['plant']['truth'], plain['plant']['driver_robot']) == ('', '')


def test_a_truth_file_on_the_hardware_graph_is_refused():
    with pytest.raises(ValueError, match="mode sim.*got truth='lab_tolerances'"):
        GraphOptions(mode='hardware', truth='lab_tolerances')


def test_sim_launch_truth_argument_reaches_the_plant(monkeypatch):
    path = LAUNCH / 'sim.launch.py'
    built, opaque = stand_in_launch_modules(monkeypatch)
    ns = {}
    exec(compile(path.read_text(), str(path), 'exec'), ns)
    ld = ns['generate_launch_description']()
    assert built['args']['truth'] == ''
    fn = [a for a in ld if isinstance(a, opaque)][0].function
    fn(dict(built['args'], truth='lab_tolerances'))
    plant = [n for n in built['nodes'] if n['name'] == 'plant'][0]
    assert plant['parameters'][-1]['truth'] == 'lab_tolerances'
