"""Fixtures shared by every package test and system test (see tests/ros_harness.py)."""
from __future__ import annotations

import os

import pytest
from ros_harness import DomainLease, InProcessGraph, NodeProcess, stop_all


# The serial phase of `make test` (tools/run_tests.py runs the rest on two workers first):
# - timing-bound multi-process tests: their bounds (a stop within a control period after kill -9,
#   exit within 2 s of a signal, e-stop latency, 5 ms playback timing, a late joiner's e-stop
#   race) are the product's, measured on a machine that is not also running another test;
# - test_lint.py: it starts flake8 when collected (each parallel worker would start one).
SERIAL_FILES = frozenset({
    'test_bag_play_split_errors.py', 'test_closed_loop_processes.py',
    'test_estop_any_publisher.py', 'test_estop_settle.py', 'test_fault_injection.py',
    'test_fault_recovery.py', 'test_foxglove_link.py', 'test_foxglove_live.py',
    'test_hardware_launch_loopback.py', 'test_lint.py', 'test_signal_shutdown.py',
    'test_vehicle_link.py', 'test_vehicle_speed_loop_delay.py',
})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SERIAL_FILES:
            item.add_marker(pytest.mark.serial)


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
