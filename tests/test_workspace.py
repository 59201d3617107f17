"""The workspace foundation: DDS between processes, ROS-free cores, the colcon install."""
import ast
import configparser
import json
import os
from pathlib import Path
import subprocess
import sys
import time

import pytest
from ros_harness import wait_for

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('gr_common', 'gr_membrane_model', 'gr_tracking_bridge', 'gr_robot_control',
            'gr_live_view', 'gr_recording', 'gr_bringup')
TESTS_DIR = Path(__file__).resolve().parent


def _pythonpath_with_tests():
    return {'PYTHONPATH': os.pathsep.join([str(TESTS_DIR), os.environ.get('PYTHONPATH', '')])}


def test_two_processes_exchange_twist_stamped_over_loopback_dds(node_process):
    listener = node_process('nodes.twist_listener', env=_pythonpath_with_tests())
    talker = node_process('nodes.twist_talker', env=_pythonpath_with_tests(),
                          ros_args=['-p', 'linear_x_mps:=0.125', '-p', 'angular_z_radps:=-0.75'])
    wait_for(lambda: listener.stdout().count('\n') >= 3 or not talker.alive(), 30.0,
             what='three TwistStamped messages at the listener')
    lines = [json.loads(line) for line in listener.stdout().splitlines()]
    assert len(lines) >= 3
    first, last = lines[0], lines[-1]
    assert first['linear_x'] == 0.125
    assert first['angular_z'] == -0.75
    assert first['frame_id'] == 'base_link'
    stamps = [m['sec'] + 1e-9 * m['nanosec'] for m in lines]
    # Stamped with the talker's now(): wall time, a few ms before receipt, strictly increasing.
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[-1] - last['received_wall_s']) < 1.0
    assert abs(stamps[0] - time.time()) < 60.0


def _core_modules():
    for pkg in PACKAGES:
        core = ROOT / 'src' / pkg / pkg / 'core'
        for path in sorted(core.rglob('*.py')):
            rel = path.relative_to(ROOT / 'src' / pkg).with_suffix('')
            parts = list(rel.parts)
            if parts[-1] == '__init__':
                parts = parts[:-1]
            yield '.'.join(parts)


def test_importing_every_core_module_leaves_rclpy_out_of_sys_modules():
    modules = list(_core_modules())
    assert len(modules) >= 3
    code = (
        'import importlib, json, sys\n'
        f'mods = {modules!r}\n'
        'for m in mods:\n'
        '    importlib.import_module(m)\n'
        "bad = sorted(k for k in sys.modules if k == 'rclpy' or k.startswith('rclpy.')\n"
        "             or k.split('.')[0].endswith('_msgs'))\n"
        'print(json.dumps(bad))\n'
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def _console_scripts(pkg):
    tree = ast.parse((ROOT / 'src' / pkg / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return [ast.literal_eval(e).split('=')[0].strip() for e in value.elts]
    return []


LIBRARY_PACKAGES = ('gr_common',)     # the node kit: no executable of its own


@pytest.mark.parametrize('pkg', PACKAGES)
def test_colcon_install_has_every_console_script_in_lib_pkg(pkg):
    scripts = _console_scripts(pkg)
    if pkg in LIBRARY_PACKAGES:
        assert scripts == [], f'{pkg} is a library: {scripts}'
        return
    assert scripts, f'{pkg}/setup.py declares no console_scripts'
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / 'src' / pkg / 'setup.cfg')
    assert cfg['install']['install_scripts'] == f'$base/lib/{pkg}'
    lib = ROOT / 'ros_ws' / 'install' / pkg / 'lib' / pkg
    missing = [s for s in scripts if not (lib / s).is_file()]
    assert not missing, f'not installed under {lib}: {missing}'
    for s in scripts:
        assert os.access(lib / s, os.X_OK), f'{lib / s} is not executable'


@pytest.mark.parametrize('pkg', PACKAGES)
def test_every_console_script_entry_point_resolves(pkg):
    tree = ast.parse((ROOT / 'src' / pkg / 'setup.py').read_text())
    entries = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [ast.literal_eval(e) for e in value.elts]
    code = ('import importlib\n'
            f'for e in {entries!r}:\n'
            "    mod, func = e.split('=')[1].strip().split(':')\n"
            '    assert callable(getattr(importlib.import_module(mod), func)), e\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]


def test_second_setup_run_does_no_work():
    out = subprocess.run(['bash', str(ROOT / 'tools' / 'setup.sh')], capture_output=True,
                         text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert 'creating .venv' not in out.stdout
    assert 'colcon build' not in out.stdout, out.stdout


@pytest.mark.slow
def test_colcon_builds_every_package_from_a_clean_state(tmp_path):
    """A plain (copying) colcon build into empty build/install dirs, as a release build does."""
    out = subprocess.run(
        ['colcon', '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(ROOT / 'ros_ws' / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
         '--event-handlers', 'console_cohesion-', 'summary+'],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert f'{len(PACKAGES)} packages finished' in out.stdout
    for pkg in PACKAGES:
        lib = tmp_path / 'install' / pkg / 'lib' / pkg
        installed = sorted(p.name for p in lib.iterdir()) if lib.is_dir() else []
        assert installed == sorted(_console_scripts(pkg))
        assert (tmp_path / 'install' / pkg / 'share' / pkg / 'package.xml').is_file()
        index = tmp_path / 'install' / pkg / 'share' / 'ament_index' / 'resource_index'
        assert (index / 'packages' / pkg).is_file()
    shipped = ROOT / 'config'
    installed = tmp_path / 'install' / 'gr_common' / 'share' / 'gr_common' / 'config'
    for f in shipped.rglob('*'):
        if f.is_file():
            assert (installed / f.relative_to(shipped)).is_file(), f'{f} not installed'
