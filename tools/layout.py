"""The package layout as the code's imports make it: layers, cycles, rosdep keys, the diagram.

    python tools/layout.py check          # exit 1 on a cycle, an upward import or a stale file
    python tools/layout.py write          # regenerate package.xml dependencies and the diagram

Every import is counted, also one inside a function: a lazy import hides a cycle from Python,
not from a reader. tests/test_layout.py runs `check`'s parts one by one.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
import functools
from pathlib import Path
import re
import sys

ROOT = Path(__file__).resolve().parents[1]

# Bottom to top. A package may import itself and those listed (its package.xml says so too).
LAYERS: dict[str, tuple[str, ...]] = {
    'gr_common': (),
    'gr_membrane_model': ('gr_common',),
    'gr_tracking_bridge': ('gr_common', 'gr_membrane_model'),
    'gr_robot_control': ('gr_common', 'gr_membrane_model', 'gr_tracking_bridge'),
    'gr_live_view': ('gr_common', 'gr_membrane_model', 'gr_tracking_bridge',
                     'gr_robot_control'),
    'gr_recording': ('gr_common', 'gr_membrane_model', 'gr_live_view'),
    'gr_bringup': ('gr_common', 'gr_membrane_model', 'gr_tracking_bridge', 'gr_robot_control',
                   'gr_live_view', 'gr_recording'),
}
PURPOSE = {
    'gr_common': 'the node kit: parameter schemas, config lookup, message types and QoS, '
                 'shutdown on signals, QoS watches, the e-stop input',
    'gr_membrane_model': 'the physics (metrics, membranes, geodesics, orbits, reach) and the '
                         'simulated plant',
    'gr_tracking_bridge': 'motion capture (NatNet), the state estimate and the tilt-IMU radius',
    'gr_robot_control': 'the controller and the vehicle it drives: link, driver, firmware '
                        'emulator',
    'gr_live_view': 'the live view: Foxglove server, its link to gr-bringup, taps, markers',
    'gr_recording': 'rosbag2 MCAP recording, replay, recovery and the analysis of recorded runs',
    'gr_bringup': 'the graph description, launch files, gr-bringup, gr-demo, the rehearsal',
}
# Inside a package: core (ROS-free) < ros (the node kit) < nodes < cli. launch files are top.
KINDS = ('core', 'ros', 'nodes', 'cli')

# A third-party import → its rosdep key, checked against ros/rosdistro (rosdep/base.yaml and
# rosdep/python.yaml, commit 8468e88ccd, 2026-12-24) for Ubuntu noble. None: rosdistro has no
# key, not even a *-pip one; the pip requirement is in requirements/system-jazzy.txt (and the
# README's apt section).
ROSDEP_KEYS: dict[str, str | None] = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'tqdm': 'python3-tqdm',
    'serial': 'python3-serial',
    'pytest': 'python3-pytest',
    'hypothesis': 'python3-hypothesis',
    'mcap_ros2': 'mcap-ros2-support',     # rosdistro's key is pip-installed on noble
    'filterpy': 'python3-filterpy-pip',
    'mcap': None,
    'imufusion': None,
    'foxglove': None,
    'cobs': None,
    'natnet': None,
}
# pip names of the imports without a rosdep key (requirements/system-jazzy.txt)
PIP_NAMES = {'mcap': 'mcap', 'imufusion': 'imufusion', 'foxglove': 'foxglove-sdk',
             'cobs': 'cobs', 'natnet': 'natnet'}
# run-time needs that are no import: mcap's zstd and lz4 chunk compression
PIP_EXTRA = {'gr_recording': ('zstandard', 'lz4'), 'gr_tracking_bridge': ('zstandard', 'lz4')}
ROS_PACKAGES = {'rclpy', 'launch', 'launch_ros', 'builtin_interfaces', 'diagnostic_msgs',
                'geometry_msgs', 'nav_msgs', 'rcl_interfaces', 'rosgraph_msgs', 'sensor_msgs',
                'std_msgs', 'std_srvs', 'visualization_msgs'}
LOCAL = {'grfw', 'float_compare', 'ros_harness', 'launch_stand_in'}   # firmware; tests/ helpers


@dataclass(frozen=True)
class Import:
    source: str        # importing module (dotted)
    target: str        # imported module (dotted, a gr_* module) or a top-level third-party name
    line: int


def package_dirs() -> list[Path]:
    return [ROOT / 'src' / p for p in LAYERS]


def _module_name(path: Path) -> str:
    pkg_dir = next(p for p in package_dirs() if p in path.parents)
    parts = list(path.relative_to(pkg_dir).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts = parts[:-1]
    return '.'.join(parts)


@functools.lru_cache(maxsize=None)
def _modules() -> tuple[tuple[str, Path], ...]:
    out = []
    for pkg_dir in package_dirs():
        for path in sorted((pkg_dir / pkg_dir.name).rglob('*.py')):
            out.append((_module_name(path), path))
    return tuple(out)


def modules() -> dict[str, Path]:
    """Every module of every package (no tests, no setup.py): dotted name → file."""
    return dict(_modules())


def _imports_of(path: Path, name: str, known) -> list[tuple[str, int]]:
    """(target, line) per import: the module imported (`from pkg import module` imports the
    module; `from mod import Name` the module `mod`)."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - node.level + 1]
                mod = '.'.join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ''
            for a in node.names:
                sub = f'{mod}.{a.name}'
                found.append((sub if sub in known else mod, node.lineno))
    return found


def imports(include_tests: bool = False) -> list[Import]:
    """Every import of every module: gr_* targets as modules, others as top-level names."""
    known = modules()
    files = dict(known)
    if include_tests:
        for pkg_dir in package_dirs():
            for path in sorted((pkg_dir / 'test').rglob('*.py')):
                files[f'{pkg_dir.name}.test.{path.stem}'] = path
    out = []
    for name, path in files.items():
        for target, line in _imports_of(path, name, known):
            if target.split('.')[0] not in LAYERS:
                target = target.split('.')[0]
            if target != name:
                out.append(Import(name, target, line))
    return out


def unknown_imports() -> list[str]:
    """Imports of gr_* modules that do not exist (a stale path after a move)."""
    known = modules()
    bad = []
    for name, path in known.items():
        for target, line in _imports_of(path, name, known):
            if target.split('.')[0] in LAYERS and target not in known:
                bad.append(f'{path.relative_to(ROOT)}:{line}: {name} imports {target}, '
                           'which is no module of the stack')
    return bad


def module_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in modules()}
    for imp in imports():
        if imp.target in graph:
            graph[imp.source].add(imp.target)
    return graph


def cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    graph = module_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _kind(module: str) -> int:
    """core 0 < ros 1 < nodes 2 < cli 3; a package's own __init__ (and anything outside the
    four) counts as core: everything below it may import it."""
    parts = module.split('.')
    return KINDS.index(parts[1]) if len(parts) > 1 and parts[1] in KINDS else 0


def layer_violations() -> list[str]:
    """Imports of a package above the importer's layer, or of a higher kind (core → nodes,
    nodes → cli, ...), in the same package or another."""
    bad = []
    files = modules()
    for imp in imports():
        src_pkg, dst_pkg = imp.source.split('.')[0], imp.target.split('.')[0]
        if dst_pkg not in LAYERS:
            continue
        where = f'{files[imp.source].relative_to(ROOT)}:{imp.line}'
        if dst_pkg != src_pkg and dst_pkg not in LAYERS[src_pkg]:
            bad.append(f'{where}: {imp.source} imports {imp.target} ({src_pkg} may import '
                       f'{", ".join(LAYERS[src_pkg]) or "no other package"})')
        elif _kind(imp.target) > _kind(imp.source):
            bad.append(f'{where}: {imp.source} imports {imp.target} (a higher kind: '
                       f'{" < ".join(KINDS)})')
    return bad


def test_layer_violations() -> list[str]:
    """Package tests that import a package above their own: a test_depend on it would make the
    packages depend on each other in a circle (colcon refuses)."""
    bad = []
    for pkg in LAYERS:
        for mod, where in third_party(pkg, True).items():
            if mod in LAYERS and mod != pkg and mod not in LAYERS[pkg]:
                bad.append(f'{", ".join(sorted(where))}: a test of {pkg} imports {mod}')
    return bad


def layers_are_ordered() -> list[str]:
    """Each package may import only packages listed before it in LAYERS."""
    order = list(LAYERS)
    return [f'LAYERS: {pkg} may import {dep}, which is not below it'
            for pkg, deps in LAYERS.items() for dep in deps
            if dep not in LAYERS or order.index(dep) >= order.index(pkg)]


def third_party(pkg: str, tests: bool) -> dict[str, set[str]]:
    """Top-level non-stdlib, non-gr imports of a package's code (tests=False) or its test/ dir."""
    std = set(sys.stdlib_module_names) | {'__future__'}
    out: dict[str, set[str]] = {}
    pkg_dir = ROOT / 'src' / pkg
    files = sorted((pkg_dir / 'test').rglob('*.py')) if tests else \
        sorted((pkg_dir / pkg).rglob('*.py')) + sorted((pkg_dir / 'launch').glob('*.py'))
    for path in files:
        name = f'{pkg}.test.{path.stem}' if tests or path.parent.name == 'launch' \
            else _module_name(path)
        for target, _line in _imports_of(path, name, {}):
            top = target.split('.')[0]
            if top and top not in std and top not in LOCAL:
                out.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return out


def expected_depends(pkg: str) -> tuple[list[str], list[str], list[str]]:
    """(exec_depend keys, test_depend keys, pip requirements without a key) of a package."""
    def keys(mods):
        ks, pip = set(), set()
        for m in mods:
            if m in LAYERS or m in ROS_PACKAGES:
                ks.add(m)
            elif m not in ROSDEP_KEYS:
                raise KeyError(f'{pkg} imports {m!r}: add it to tools/layout.py ROSDEP_KEYS')
            elif ROSDEP_KEYS[m] is None:
                pip.add(PIP_NAMES[m])
            else:
                ks.add(ROSDEP_KEYS[m])
        ks.discard(pkg)
        return ks, pip
    run, pip = keys(third_party(pkg, False))
    run |= set(LAYERS[pkg])     # what a package may import, it depends on
    pip |= set(PIP_EXTRA.get(pkg, ()))
    test, test_pip = keys(third_party(pkg, True))
    test = (test - run) | {'python3-pytest'}
    return sorted(run, key=_dep_order), sorted(test, key=_dep_order), sorted(pip | test_pip)


def _dep_order(key: str):
    return (0 if key in LAYERS else 1 if key in ROS_PACKAGES else 2,
            list(LAYERS).index(key) if key in LAYERS else 0, key)


DEPS_BEGIN = '  <!-- generated by tools/layout.py from the imports (do not edit by hand) -->'
DEPS_END = '  <!-- end generated -->'


def package_xml_text(pkg: str) -> str:
    path = ROOT / 'src' / pkg / 'package.xml'
    text = path.read_text()
    run, test, _pip = expected_depends(pkg)
    block = [DEPS_BEGIN] + [f'  <exec_depend>{k}</exec_depend>' for k in run] + [''] + \
        [f'  <test_depend>{k}</test_depend>' for k in test] + \
        ['  <test_depend>ament_flake8</test_depend>', DEPS_END]
    pattern = re.compile(re.escape(DEPS_BEGIN) + '.*?' + re.escape(DEPS_END), re.S)
    if not pattern.search(text):
        raise ValueError(f'{path}: no generated dependency block ({DEPS_BEGIN.strip()})')
    return pattern.sub(lambda _m: '\n'.join(block), text)


def declared_depends(pkg: str) -> tuple[set[str], set[str]]:
    text = (ROOT / 'src' / pkg / 'package.xml').read_text()
    run = set(re.findall(r'<(?:exec_)?depend>([^<]+)</', text))
    test = set(re.findall(r'<test_depend>([^<]+)</', text))
    return run, test


def system_requirements() -> list[str]:
    """requirements/system-jazzy.txt: what rosdep cannot install on a system Jazzy."""
    names = set()
    for pkg in LAYERS:
        names |= set(expected_depends(pkg)[2])
    return sorted(names)


def read_system_requirements() -> set[str]:
    path = ROOT / 'requirements' / 'system-jazzy.txt'
    names = set()
    for line in path.read_text().splitlines():
        line = line.split('#')[0].strip()
        if line:
            names.add(re.split(r'[<>=!~;\[ ]', line, 1)[0].lower())
    return names


def source_lines() -> dict[str, int]:
    return {pkg: sum(len(p.read_text().splitlines())
                     for p in (ROOT / 'src' / pkg / pkg).rglob('*.py')) for pkg in LAYERS}


ARCH_BEGIN = '<!-- generated: tools/layout.py (do not edit by hand) -->'
ARCH_END = '<!-- end generated -->'


def architecture_block() -> str:
    """The package table and a Mermaid diagram of the package imports that exist."""
    used: dict[str, set[str]] = {p: set() for p in LAYERS}
    for imp in imports():
        a, b = imp.source.split('.')[0], imp.target.split('.')[0]
        if b in LAYERS and a != b:
            used[a].add(b)
    lines = source_lines()
    total = sum(lines.values())
    out = [ARCH_BEGIN, '', '| package | holds | may import | source lines |',
           '|---|---|---|---|']
    for pkg in LAYERS:
        may = ', '.join(f'`{p}`' for p in LAYERS[pkg]) or '—'
        out.append(f'| `{pkg}` | {PURPOSE[pkg]} | {may} | {lines[pkg]} '
                   f'({100 * lines[pkg] / total:.0f} %) |')
    out += ['', 'Package imports as the code has them (an arrow points to the imported package):',
            '', '```mermaid', 'graph BT']
    for pkg in LAYERS:
        for dep in sorted(used[pkg], key=list(LAYERS).index):
            out.append(f'    {pkg} --> {dep}')
    out += ['```', '', ARCH_END]
    return '\n'.join(out)


def architecture_text() -> str:
    path = ROOT / 'docs' / 'architecture.md'
    text = path.read_text()
    pattern = re.compile(re.escape(ARCH_BEGIN) + '.*?' + re.escape(ARCH_END), re.S)
    if not pattern.search(text):
        raise ValueError(f'{path}: no generated block')
    return pattern.sub(lambda _m: architecture_block(), text)


def main(argv: list[str]) -> int:
    if argv[1:] == ['write']:
        for pkg in LAYERS:
            (ROOT / 'src' / pkg / 'package.xml').write_text(package_xml_text(pkg))
        (ROOT / 'docs' / 'architecture.md').write_text(architecture_text())
        return 0
    if argv[1:] != ['check']:
        print(__doc__, file=sys.stderr)
        return 2
    problems = [f'cycle: {" ↔ ".join(c)}' for c in cycles()] + layer_violations() + \
        unknown_imports() + test_layer_violations() + layers_are_ordered()
    for pkg in LAYERS:
        if (ROOT / 'src' / pkg / 'package.xml').read_text() != package_xml_text(pkg):
            problems.append(f'src/{pkg}/package.xml: dependencies differ from the imports '
                            '(python tools/layout.py write)')
    if (ROOT / 'docs' / 'architecture.md').read_text() != architecture_text():
        problems.append('docs/architecture.md: the diagram is stale (python tools/layout.py '
                        'write)')
    missing = set(system_requirements()) - read_system_requirements()
    if missing:
        problems.append(f'requirements/system-jazzy.txt lacks {sorted(missing)}')
    for p in problems:
        print(p)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
