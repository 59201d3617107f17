"""The package layout holds: no import cycles, no upward imports, dependencies declared with
rosdep keys that exist, generated files current (tools/layout.py)."""
from pathlib import Path
import re
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))
import layout  # noqa: E402, I100


def test_no_module_is_part_of_an_import_cycle():
    assert layout.cycles() == []


def test_no_module_imports_a_higher_layer_or_kind():
    assert layout.layer_violations() == []


def test_the_checks_catch_a_cycle_and_an_upward_import(monkeypatch):
    # the same functions on a graph with a planted cycle and a planted upward import
    real = layout.imports()
    planted = [layout.Import('gr_common.core.paths', 'gr_membrane_model.core.membrane', 1),
               layout.Import('gr_membrane_model.core.membrane', 'gr_common.core.paths', 1),
               layout.Import('gr_robot_control.core.controller',
                             'gr_robot_control.nodes.controller', 1),
               layout.Import('gr_robot_control.core.robot', 'gr_membrane_model.nodes.plant', 1),
               layout.Import('gr_live_view', 'gr_live_view.cli.nothing', 1)]
    monkeypatch.setattr(layout, 'imports', lambda include_tests=False: real + planted)
    assert any({'gr_common.core.paths', 'gr_membrane_model.core.membrane'} <= set(c)
               for c in layout.cycles())
    bad = layout.layer_violations()
    assert any('gr_common.core.paths imports gr_membrane_model.core.membrane' in b for b in bad)
    assert any('a higher kind' in b and 'gr_robot_control.core.controller' in b for b in bad)
    # core → another package's nodes, and a package root (counted as core) → cli
    assert any('gr_robot_control.core.robot imports gr_membrane_model.nodes.plant' in b
               for b in bad)
    assert any('gr_live_view imports gr_live_view.cli.nothing' in b for b in bad)


def test_every_import_names_a_module_that_exists_and_tests_import_no_higher_package():
    assert layout.unknown_imports() == []
    assert layout.test_layer_violations() == []
    assert layout.layers_are_ordered() == []


def test_every_package_is_in_the_layers_and_none_holds_most_of_the_stack():
    on_disk = {p.parent.name for p in (ROOT / 'src').glob('*/package.xml')}
    assert on_disk == set(layout.LAYERS)
    lines = layout.source_lines()
    total = sum(lines.values())
    assert max(lines.values()) <= 0.40 * total, lines


@pytest.mark.parametrize('pkg', list(layout.LAYERS))
def test_package_xml_declares_exactly_what_the_package_imports(pkg):
    run, test = layout.declared_depends(pkg)
    want_run, want_test, _pip = layout.expected_depends(pkg)
    assert run == set(want_run)
    assert test - {'ament_flake8'} == set(want_test)
    # and the generated block is what tools/layout.py writes
    assert (ROOT / 'src' / pkg / 'package.xml').read_text() == layout.package_xml_text(pkg)


def test_every_third_party_import_has_a_rosdep_key_or_a_pip_requirement():
    pins = layout.read_system_requirements()
    for pkg in layout.LAYERS:
        for tests in (False, True):
            for mod in layout.third_party(pkg, tests):
                if mod in layout.LAYERS or mod in layout.ROS_PACKAGES:
                    continue
                assert mod in layout.ROSDEP_KEYS, f'{pkg} imports {mod}: no rosdep key decided'
                if layout.ROSDEP_KEYS[mod] is None:
                    assert layout.PIP_NAMES[mod] in pins, f'{mod} not in system-jazzy.txt'
    # each pin of system-jazzy.txt is also in the PyPI set-up's constraints (same version)
    constraints = (ROOT / 'constraints.txt').read_text().lower()
    for line in (ROOT / 'requirements' / 'system-jazzy.txt').read_text().splitlines():
        pin = line.split('#')[0].strip().lower()
        if pin:
            assert re.search(rf'^{re.escape(pin)}\b', constraints, re.M), pin


def test_the_keys_are_rosdistro_keys_of_the_kind_the_table_says():
    # the keys as ros/rosdistro spells them (rosdep/python.yaml, checked at the commit in
    # tools/layout.py): python3-* for apt, *-pip or a pip-only entry for pip
    for mod, key in layout.ROSDEP_KEYS.items():
        if key is not None:
            assert re.fullmatch(r'python3-[a-z0-9-]+|[a-z0-9-]+-support', key), (mod, key)


def test_the_import_scan_sees_lazy_imports():
    # a function-level import counts: that is how the demo ↔ rehearsal cycle hid
    edges = {(i.source, i.target) for i in layout.imports()}
    assert ('gr_bringup.cli.demo', 'gr_bringup.cli.vehicle_rehearsal') in edges
    assert ('gr_bringup.cli.vehicle_rehearsal', 'gr_bringup.cli.demo') not in edges


def test_architecture_md_shows_the_imports_as_they_are():
    assert (ROOT / 'docs' / 'architecture.md').read_text() == layout.architecture_text()
    block = layout.architecture_block()
    for pkg in layout.LAYERS:
        assert f'`{pkg}`' in block
    assert 'gr_bringup --> gr_recording' in block
    assert 'gr_common -->' not in block          # the bottom imports nothing of ours
