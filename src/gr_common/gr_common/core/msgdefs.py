"""Message definitions as rosbag2 stores them: `ros2msg` schema text and RIHS01 type hashes.

Source of the rules: ros2/rosbag2 jazzy, rosbag2_cpp/.../local_message_definition_source.cpp.
The schema data of a type is its root `.msg` text verbatim, then for every dependency not yet
emitted (sorted, depth first) a newline, 80 `=`, `MSG: <pkg>/<Type>` (short form) and its text.
"""
from __future__ import annotations

import functools
import json
import os
from pathlib import Path
import re
import sys

PRIMITIVES = frozenset(('bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                        'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))
_DEPENDENCY_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)$')
SEPARATOR = '=' * 80


def split_type(type_name: str) -> tuple[str, str]:
    """'geometry_msgs/msg/Pose' or 'geometry_msgs/Pose' → ('geometry_msgs', 'Pose')."""
    m = _TYPE_RE.match(type_name)
    if not m:
        raise ValueError(f'type_name must look like pkg/msg/Type, got {type_name!r}')
    return m.group(1), m.group(2)


def share_dirs() -> list[Path]:
    """`<prefix>/share` for every prefix on AMENT_PREFIX_PATH (the venv root if it is unset)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if not prefixes:
        prefixes = [sys.prefix]
    return [Path(p) / 'share' for p in prefixes]


@functools.lru_cache(maxsize=None)
def _interface_file(pkg: str, name: str, suffix: str) -> Path | None:
    for share in share_dirs():
        p = share / pkg / 'msg' / f'{name}{suffix}'
        if p.is_file():
            return p
    return None


def _dependencies(text: str, pkg: str) -> list[str]:
    deps = set()
    for token in _DEPENDENCY_RE.findall(text):
        if token in PRIMITIVES:
            continue
        parts = token.split('/')
        if len(parts) == 1:
            deps.add(f'{pkg}/{parts[0]}')
        elif len(parts) == 2:
            deps.add(token)
        elif len(parts) == 3 and parts[1] == 'msg':
            deps.add(f'{parts[0]}/{parts[2]}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> tuple[str, str]:
    """(schema encoding, schema data) of a message type, as rosbag2 Jazzy writes them.

    `('ros2msg', text)` when every `.msg` is found; `('', '')` when the root is missing (rosbag2
    then writes a schemaless channel, which no reader decodes: the caller should warn).
    """
    pkg, name = split_type(type_name)
    root = _interface_file(pkg, name, '.msg')
    if root is None:
        return '', ''
    parts = [root.read_text()]
    seen = {f'{pkg}/{name}'}

    def emit(text: str, text_pkg: str) -> None:
        for dep in _dependencies(text, text_pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dep_pkg, dep_name = dep.split('/')
            path = _interface_file(dep_pkg, dep_name, '.msg')
            if path is None:
                raise FileNotFoundError(f'definition of {dep} (needed by {type_name}) not found '
                                        f'under {[str(s) for s in share_dirs()]}')
            dep_text = path.read_text()
            parts.append(f'\n{SEPARATOR}\nMSG: {dep}\n{dep_text}')
            emit(dep_text, dep_pkg)

    emit(parts[0], pkg)
    return 'ros2msg', ''.join(parts)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 hash of a type from its installed `Type.json`, or '' if unknown."""
    pkg, name = split_type(type_name)
    path = _interface_file(pkg, name, '.json')
    if path is None:
        return ''
    try:
        doc = json.loads(path.read_text())
        entry = doc['type_hashes'][0]
    except (OSError, ValueError, KeyError, IndexError):
        return ''
    if entry.get('type_name') != f'{pkg}/msg/{name}':
        return ''
    value = entry.get('hash_string', '')
    return value if isinstance(value, str) and value.startswith('RIHS01_') else ''
