"""Fixtures shared by every package test and system test (see tests/ros_harness.py)."""
from __future__ import annotations

import functools
import os
from pathlib import Path
import re

import pytest
from ros_harness import DomainLease, InProcessGraph, NodeProcess, stop_all


# The serial phase of `make test` (tools/run_tests.py runs the rest on two workers first):
# - timing-bound multi-process tests: their bounds (a stop within a control period after kill -9,
#   exit within 2 s of a signal, e-stop latency, 5 ms playback timing, a late joiner's e-stop
#   race) are the product's, measured on a machine that is not also running another test;
# - test_lint.py: it starts flake8 when collected (each parallel worker would start one).
SERIAL_FILES = frozenset({
    'test_bag_play_timing.py', 'test_calibration_run_signal.py', 'test_closed_loop_processes.py',
    'test_estop_any_publisher.py', 'test_estop_one_shot.py', 'test_estop_settle.py',
    'test_fault_injection.py',
    'test_fault_recovery.py', 'test_foxglove_link.py', 'test_foxglove_live.py',
    'test_hardware_launch_loopback.py', 'test_lint.py', 'test_signal_shutdown.py',
    'test_vehicle_link.py', 'test_vehicle_speed_loop_delay.py',
})


# What makes a test module need ROS: an import of rclpy, of a message package or of the
# harnesses that start nodes (`--ros-free` keeps the others: tools/run_tests.py's portability
# phase runs them again under the other numpy dispatch, docs/testing.md "Floats")
ROS_IMPORT = re.compile(r'^\s*(?:from|import)\s+(?:rclpy|\w+_msgs|ros_harness|controller_probe|'
                        r'process_support|closed_loop_support|launch_stand_in)\b', re.M)
ROS_FIXTURES = frozenset({'ros_graph', 'node_process'})


def pytest_addoption(parser):
    parser.addoption('--ros-free', action='store_true',
                     help='only the tests whose module imports no ROS and that use no ROS '
                          'fixture (ros_graph, node_process)')


@functools.lru_cache(maxsize=None)
def _imports_ros(path: Path) -> bool:
    return bool(ROS_IMPORT.search(path.read_text()))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SERIAL_FILES:
            item.add_marker(pytest.mark.serial)
    if config.getoption('--ros-free'):
        keep, drop = [], []
        for item in items:
            ros = _imports_ros(item.path) or bool(ROS_FIXTURES & set(item.fixturenames))
            (drop if ros else keep).append(item)
        if drop:
            config.hook.pytest_deselected(items=drop)
            items[:] = keep


@pytest.fixture(autouse=True)
def ros_domain_id(monkeypatch):
    """Every test runs on a ROS_DOMAIN_ID of its own, with loopback-only discovery."""
    lease = DomainLease()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(lease.domain_id))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
    yield lease.domain_id
    lease.release()


@pytest.fixture
def ros_graph(ros_domain_id):
    """An in-process graph on the test's domain; fails the test if a callback raised."""
    graph = InProcessGraph(ros_domain_id)
    yield graph
    try:
        graph.raise_errors()
    finally:
        graph.shutdown()


@pytest.fixture
def node_process(ros_domain_id, tmp_path):
    """Factory: node_process('pkg.nodes.x', ros_args=[...]) starts a node in its own process.

    At teardown every process is stopped with SIGINT; one that crashed (exited on its own with a
    non-zero code, or did not exit cleanly on SIGINT) fails the test with its stderr.
    """
    started: list[NodeProcess] = []

    def start(module: str, **kwargs) -> NodeProcess:
        proc = NodeProcess(module, ros_domain_id, tmp_path / 'logs', **kwargs)
        started.append(proc)
        return proc

    yield start
    problems = stop_all(started)
    if problems:
        pytest.fail('node process crashed:\n' + '\n'.join(problems))


def pytest_report_header(config):
    return [f'ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")}',
            'ROS_DOMAIN_ID: one per test (tests/ros_harness.py DomainLease)']
