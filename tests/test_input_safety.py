"""Input safety (issue 7, "Fuzzing and input safety"): what a lab user or a stray file can feed in.

* malformed parameter files for every loader (spacetime, membrane, robot) → the loader's named
  error naming the field and value; YAML python tags are never executed; an alias "bomb" is
  refused quickly;
* every node's parameter schema (`from_mapping`) → ValueError naming the field for wrong types
  and values;
* `gr-spacetime check BAD.yaml` → non-zero exit, one line, no traceback; each node started with a
  bad params file → exit code 1 and one FATAL line, no traceback;
* the spacetime expression parser cannot execute code, read files, or be made to hang;
* bag and split names cannot leave the output directory (writer, recorder schema, reader).
Side effects are checked with sentinel files that must not appear.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import subprocess
import sys
import time

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.expression import compile_expression, ExpressionError
from gr_membrane_model.core.membrane_profile import load_membrane, MembraneFileError
from gr_membrane_model.core.plant import PlantConfig
from gr_membrane_model.core.spacetime_file import load_spacetime, SpacetimeFileError
from gr_recording.core.bag.config import RecorderConfig
from gr_recording.core.bag.errors import BagError
from gr_recording.core.bag.reader import BagReader
from gr_recording.core.bag.writer import bag_path, BagWriter, check_name, split_file_name
from gr_robot_control.core.controller import ControllerConfig
from gr_robot_control.core.robot import load_robot, RobotFileError, RobotParams
from gr_tracking_bridge.core.natnet.bridge_config import BridgeConfig, EmulatorConfig
from gr_tracking_bridge.core.state_estimator import StateConfig
from gr_tracking_bridge.core.tilt.params import TiltFilterParams
import pytest
from ros_harness import DomainLease, ros_env
import yaml

ENV = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}


def _doc(kind: str, name: str) -> dict:
    return yaml.safe_load(Path(resolve_config(kind, name)).read_text())


def _write(tmp_path: Path, doc_or_text, name: str = 'bad.yaml') -> Path:
    p = tmp_path / name
    p.write_text(doc_or_text if isinstance(doc_or_text, str) else yaml.safe_dump(doc_or_text))
    return p


def _set(doc: dict, section: str, key: str, value) -> dict:
    params = doc['/**']['ros__parameters']
    (params[section] if section else params)[key] = value
    return doc


def _bomb(key: str, levels: int = 9) -> str:
    """YAML whose `key` expands through aliases to 10**levels numbers (a 1 kB file)."""
    lines = ['      l0: &l0 [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]']
    for i in range(1, levels - 1):
        lines.append(f'      l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 10) + ']')
    lines.append(f'      {key}: [' + ', '.join([f'*l{levels - 2}'] * 10) + ']')
    return '\n'.join(lines)


def _python_tag(sentinel: Path) -> str:
    return f'!!python/object/apply:os.system ["touch {sentinel}"]'


# ------------------------------------------------------------------ spacetime files
SPACETIME_CASES = [
    ('r_table_m', 'abc', r'spacetime\.r_table_m must be a list of numbers'),
    ('r_table_m', [0.0, 0.1, float('nan'), 0.3, 0.4], r'spacetime\.r_table_m\[2\] is nan'),
    ('r_table_m', [0.0, 0.2, 0.1, 0.3], r'r_table_m'),
    ('r_table_m', [[0.0, 0.1], [0.2, 0.3]], r'spacetime\.r_table_m must be a flat list'),
    ('v_table_mps', None, r'v_table_mps'),
    ('name', 5, r'spacetime\.name must be a non-empty string, got 5'),
    ('r0_m', 'lots', r"spacetime\.r0_m must be a finite number, got 'lots'"),
]


@pytest.mark.parametrize('key,value,match', SPACETIME_CASES)
def test_bad_spacetime_field_is_named_by_the_loader(tmp_path, key, value, match):
    doc = _set(_doc('spacetimes', 'flat'), 'spacetime', key, value)
    with pytest.raises(SpacetimeFileError, match=match):
        load_spacetime(_write(tmp_path, doc))


@pytest.mark.parametrize('text,match', [
    ('/**:\n  ros__parameters: {spacetime: [1, 2\n', 'not valid YAML'),
    ('', r'bad\.yaml'),
    ('- 1\n- 2\n', r'bad\.yaml'),
    ('/**:\n  parameters: {}\n', 'ros__parameters'),
    ('/**:\n  ros__parameters: 7\n', 'ros__parameters must be a mapping'),
])
def test_malformed_spacetime_document_is_named(tmp_path, text, match):
    with pytest.raises(SpacetimeFileError, match=match):
        load_spacetime(_write(tmp_path, text))


def test_spacetime_alias_bomb_is_refused_quickly(tmp_path):
    text = ('/**:\n  ros__parameters:\n    spacetime:\n      name: bomb\n'
            '      metric: {kind: flat}\n' + _bomb('r_table_m') + '\n')
    t0 = time.monotonic()
    with pytest.raises(SpacetimeFileError, match=r'r_table_m must be a flat list'):
        load_spacetime(_write(tmp_path, text))
    assert time.monotonic() - t0 < 20.0


# ------------------------------------------------------------------ membrane and robot files
@pytest.mark.parametrize('key,value,match', [
    ('z_table_m', 'deep', r'membrane\.z_table_m must be a list of numbers'),
    ('z_table_m', [0.0, float('inf'), 0.0, 0.0], r'membrane\.z_table_m\[1\] is inf'),
    ('r_table_m', [[0.0], [1.0]], r'membrane\.r_table_m must be a flat list'),
    ('radius_m', -1.0, r'radius_m'),
])
def test_bad_membrane_field_is_named_by_the_loader(tmp_path, key, value, match):
    doc = _set(_doc('membranes', 'lab_spandex'), 'membrane', key, value)
    with pytest.raises(MembraneFileError, match=match):
        load_membrane(_write(tmp_path, doc))


@pytest.mark.parametrize('key,value,match', [
    ('max_accel_mps2', -1.0, r'robot\.max_accel_mps2 must be > 0.*-1'),
    ('wheel_radius_m', 'big', r'robot\.wheel_radius_m.*big'),
    ('wheel_separation_m', float('nan'), r'robot\.wheel_separation_m'),
    ('turbo', True, r'robot\.turbo'),
])
def test_bad_robot_field_is_named_by_the_loader(tmp_path, key, value, match):
    doc = _set(_doc('robots', 'lab_vehicle'), 'robot', key, value)
    with pytest.raises(RobotFileError, match=match):
        load_robot(_write(tmp_path, doc))


@pytest.mark.parametrize('loader,error', [(load_spacetime, SpacetimeFileError),
                                          (load_membrane, MembraneFileError),
                                          (load_robot, RobotFileError)])
def test_yaml_python_tags_are_never_executed(tmp_path, loader, error):
    sentinel = tmp_path / 'pwned'
    text = f'/**:\n  ros__parameters:\n    name: {_python_tag(sentinel)}\n'
    with pytest.raises(error, match='not valid YAML'):
        loader(_write(tmp_path, text))
    assert not sentinel.exists()


def test_missing_file_is_one_clear_error(tmp_path):
    for loader, error in ((load_spacetime, SpacetimeFileError),
                          (load_membrane, MembraneFileError), (load_robot, RobotFileError)):
        with pytest.raises(error, match='cannot read'):
            loader(tmp_path / 'nope.yaml')


# ------------------------------------------------------------------ node parameter schemas
SCHEMAS = (BridgeConfig, EmulatorConfig, StateConfig, TiltFilterParams, ControllerConfig,
           RecorderConfig, RobotParams, PlantConfig)


def _default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _bad_values(default):
    if isinstance(default, bool):
        return ['yes', 2]
    if isinstance(default, (int, float)):
        return ['abc', float('nan'), True, [1.0]]
    if isinstance(default, str):
        return [5, ['x']]
    return []


def _schema_cases():
    for cls in SCHEMAS:
        for f in dataclasses.fields(cls):
            for value in _bad_values(_default(f)):
                if cls is BridgeConfig and f.name == 'version_override' and value == 5:
                    continue        # YAML `5` is the version "5.0" by design
                yield pytest.param(cls, f.name, value, id=f'{cls.__name__}.{f.name}={value!r}')


@pytest.mark.parametrize('cls,name,value', list(_schema_cases()))
def test_schema_rejects_wrong_type_or_value_naming_the_field(cls, name, value):
    with pytest.raises(ValueError, match=name):
        cls.from_mapping({name: value})


@pytest.mark.parametrize('cls', [c for c in SCHEMAS if c is not RecorderConfig])
def test_schema_rejects_unknown_parameter(cls):
    # (RecorderConfig ignores unknown keys by design: the node declares its own parameters)
    with pytest.raises(ValueError, match='no_such_parameter'):
        cls.from_mapping({'no_such_parameter': 1.0})


# ------------------------------------------------------------------ the expression parser
ATTACKS = [
    "__import__('os').system('touch {s}')",
    "open('{s}', 'w')",
    'r.__class__.__base__.__subclasses__()',
    '__builtins__',
    '(lambda: 1)()',
    '[x for x in (1, 2)]',
    '{{x: 1 for x in (1,)}}',
    "exp.__globals__['os']",
    "f'{{r}}'",
    "'{s}'",
    'r[0]',
    'r if r else 1',
    '(r := 1)',
    'r; 1',
    'sqrt(r, r)',
    'sqrt(x=r)',
    'eval("1")',
    'exec',
    '__import__',
    'globals()',
    'r @ r',
    '1 < 2',
    '9' * 400,                                  # an int float() cannot hold
    'r' + '+r' * 300,                           # past the length limit
    '-' * 450 + 'r',                            # past the node limit
    '(' * 250 + 'r' + ')' * 250,                # deep nesting: the tokenizer's own limit
    'sqrt(' * 150 + 'r' + ')' * 150,
    '1j',
    'True',
    'None',
    '...',
    '',
    '   ',
]


@pytest.mark.parametrize('text', ATTACKS)
def test_expression_parser_refuses_anything_but_arithmetic(tmp_path, text):
    sentinel = tmp_path / 'pwned'
    src = text.format(s=sentinel)
    t0 = time.monotonic()
    with pytest.raises(ExpressionError):
        compile_expression(src, ('r',), {'r_s': 0.1})(0.5)
    assert time.monotonic() - t0 < 5.0
    assert not sentinel.exists()


@pytest.mark.parametrize('text', ['9**9**9**9', 'r**r**r**r**r', '10**400', '1e308*1e308',
                                  'exp(exp(exp(exp(r))))', '(r - r) / (r - r)'])
def test_huge_or_undefined_arithmetic_ends_quickly_as_a_float(text):
    t0 = time.monotonic()
    value = compile_expression(text, ('r',))(3.0)
    assert time.monotonic() - t0 < 2.0
    assert isinstance(float(value), float)       # inf or nan, never a hang or an exception


def test_non_string_expression_is_refused():
    for value in (None, 1.5, ['r'], b'r'):
        with pytest.raises(ExpressionError):
            compile_expression(value, ('r',))


# ------------------------------------------------------------------ bag and split names
BAD_NAMES = ['..', '.', '../escape', 'a/../../escape', '/tmp/escape', 'sub/dir', 'nul\0byte',
             'a\\b', '', ' ', 'bag\n', '~root', '$HOME']


@pytest.mark.parametrize('name', BAD_NAMES)
def test_bag_name_cannot_leave_the_output_directory(tmp_path, name):
    out = tmp_path / 'runs'
    out.mkdir()
    with pytest.raises(ValueError):
        bag_path(out, name)
    with pytest.raises(ValueError):
        RecorderConfig.from_mapping({'bag_name': name, 'output_dir': str(out)}) \
            if name else check_name(name)
    with pytest.raises(ValueError):
        split_file_name(name, 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['runs']
    assert list(out.iterdir()) == []


def test_bag_name_that_is_a_symlink_out_is_refused(tmp_path):
    out, elsewhere = tmp_path / 'runs', tmp_path / 'elsewhere'
    out.mkdir()
    elsewhere.mkdir()
    (out / 'innocent').symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(ValueError, match='escapes the output directory'):
        bag_path(out, 'innocent')


def test_bag_writer_refuses_a_dot_dot_directory(tmp_path):
    with pytest.raises(ValueError):
        BagWriter(tmp_path / 'runs' / '..')
    assert not (tmp_path / 'runs').exists()


@pytest.mark.parametrize('entry', ['../../etc/passwd', '/etc/passwd', 'sub/x.mcap', '..', ''])
def test_bag_reader_refuses_split_paths_outside_the_bag(tmp_path, entry):
    # a good bag first, then its metadata.yaml pointed outside the bag directory
    bag = tmp_path / 'good'
    w = BagWriter(bag)
    w.add_topic('/x', 'std_msgs/msg/String')
    w.write('/x', b'\x00\x01\x00\x00\x02\x00\x00\x00a\x00', 1, 1)
    w.close()
    meta_path = bag / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    meta['rosbag2_bagfile_information']['relative_file_paths'] = [entry]
    meta_path.write_text(yaml.safe_dump(meta))
    with pytest.raises(BagError, match='relative_file_paths'):
        BagReader(bag)


# ------------------------------------------------------------------ CLIs and nodes: one line
def _bad_spacetime_file(tmp_path: Path, sentinel: Path) -> list[Path]:
    files = [_write(tmp_path, _set(_doc('spacetimes', 'flat'), 'spacetime', 'r_table_m', 'x'),
                    'bad_table.yaml'),
             _write(tmp_path, 'a: [1, 2\n', 'not_yaml.yaml'),
             _write(tmp_path, '/**:\n  ros__parameters:\n    spacetime: '
                    f'{_python_tag(sentinel)}\n', 'tag.yaml')]
    doc = _doc('spacetimes', 'flat')
    _set(doc, 'spacetime', 'metric', {'kind': 'expression',
                                      'alpha2': f"__import__('os').system('touch {sentinel}')",
                                      'phi2': '1'})
    files.append(_write(tmp_path, doc, 'evil_metric.yaml'))
    return files


def test_gr_spacetime_check_of_bad_files_prints_one_line_each(tmp_path):
    sentinel = tmp_path / 'pwned'
    files = _bad_spacetime_file(tmp_path, sentinel)
    # (with the density check, which compiles the metric's expressions)
    r = subprocess.run([sys.executable, '-m', 'gr_membrane_model.cli.spacetime', 'check',
                        *map(str, files)], capture_output=True, text=True,
                       timeout=120, env=ENV)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == len(files), r.stderr
    for f, line in zip(files, lines):
        assert line.startswith('error: ') and f.name in line, line
    assert 'Traceback' not in r.stderr + r.stdout
    assert not sentinel.exists()


def test_gr_spacetime_generate_with_code_in_the_expression_is_one_line(tmp_path):
    sentinel = tmp_path / 'pwned'
    out = tmp_path / 'x.yaml'
    procs = [subprocess.Popen(
        [sys.executable, '-m', 'gr_membrane_model.cli.spacetime', 'generate', 'expression',
         alpha2, 'phi2=1', '--r0', '0.3', '--v0', '0.2', '-o', str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        for alpha2 in (f"alpha2=__import__('os').system('touch {sentinel}')",
                       'alpha2=' + '9' * 400)]
    for proc in procs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode != 0
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('error: '), err
        assert 'Traceback' not in err
    assert not sentinel.exists() and not out.exists()


NODE_BAD_PARAMS = [
    ('gr_tracking_bridge.nodes.natnet_bridge', {'transport': 'carrier_pigeon'}, 'transport'),
    ('gr_tracking_bridge.nodes.natnet_bridge', {'server_address': '192.168.1.999'},
     'server_address'),
    ('gr_tracking_bridge.nodes.tilt_filter', {'cmd_timeout_s': -1.0}, 'cmd_timeout_s'),
    ('gr_tracking_bridge.nodes.tilt_filter', {'membrane_file': '../../../etc/passwd'},
     'passwd'),
    ('gr_tracking_bridge.nodes.state', {'max_speed_mps': -3.0}, 'max_speed_mps'),
    ('gr_tracking_bridge.nodes.state', {'frame_id': 7}, 'frame_id'),
    ('gr_robot_control.nodes.controller', {'control_rate_hz': 0.0}, 'control_rate_hz'),
    ('gr_robot_control.nodes.controller', {'spacetime': 'no_such_spacetime'},
     'no_such_spacetime'),
    ('gr_membrane_model.nodes.plant', {'robot': 'no_such_robot'}, 'no_such_robot'),
    ('gr_recording.nodes.recorder', {'bag_name': '../escape'}, 'bag name'),
]


def test_nodes_with_a_bad_params_file_exit_1_with_one_fatal_line(tmp_path, request):
    """All started at once (each is a separate process); each must exit by itself with 1."""
    procs = []
    # a domain each (the test's own plus leased ones: pytest -n runs other tests meanwhile)
    leases = []
    for _ in NODE_BAD_PARAMS:
        leases.append(DomainLease())
        request.addfinalizer(leases[-1].release)
    for i, (module, params, what) in enumerate(NODE_BAD_PARAMS):
        pf = tmp_path / f'bad_{i}.yaml'
        pf.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        env = {**ros_env(leases[i].domain_id), 'PYTHONUNBUFFERED': '1'}
        env['RECORD_DIR'] = str(tmp_path)
        procs.append((module, what, subprocess.Popen(
            [sys.executable, '-m', module, '--ros-args', '--params-file', str(pf),
             '-p', f'output_dir:={tmp_path / "runs"}' if module.endswith('recorder')
             else 'use_sim_time:=false'],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
            cwd=tmp_path)))
    problems = []
    for module, what, proc in procs:
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            problems.append(f'{module}: still running after 120 s with a bad {what}')
            continue
        text = out + err
        fatal = [ln for ln in text.splitlines() if 'FATAL' in ln]
        if proc.returncode != 1 or len(fatal) != 1 or what not in fatal[0] or \
                'Traceback' in text:
            problems.append(f'{module} ({what}): exit {proc.returncode}, output:\n{text}')
    assert not problems, '\n\n'.join(problems)
    assert not (tmp_path / 'escape').exists()
