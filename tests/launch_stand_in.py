"""Minimal stand-ins for launch and launch_ros (not installable in the pip setup).

`stand_in_launch_modules(monkeypatch)` puts them into `sys.modules` and returns `(built,
OpaqueFunction)`: evaluating a launch file then records its `DeclareLaunchArgument` defaults
in `built['args']` and the keyword arguments of every launch_ros `Node` in `built['nodes']`.
"""
from __future__ import annotations

import sys
import types


def stand_in_launch_modules(monkeypatch):
    built: dict = {'args': {}, 'nodes': []}

    class Node:
        def __init__(self, **kw):
            built['nodes'].append(kw)

    class DeclareLaunchArgument:
        def __init__(self, name, default_value=None, description=''):
            built['args'][name] = default_value

    class OpaqueFunction:
        def __init__(self, function):
            self.function = function

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    class LaunchDescription(list):
        pass

    mods = {'launch': types.SimpleNamespace(LaunchDescription=LaunchDescription),
            'launch.actions': types.SimpleNamespace(DeclareLaunchArgument=DeclareLaunchArgument,
                                                    OpaqueFunction=OpaqueFunction),
            'launch.substitutions': types.SimpleNamespace(
                LaunchConfiguration=LaunchConfiguration),
            'launch_ros': types.SimpleNamespace(),
            'launch_ros.actions': types.SimpleNamespace(Node=Node)}
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return built, OpaqueFunction
