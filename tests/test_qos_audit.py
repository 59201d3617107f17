"""The QoS audit of docs/closed_loop.md is what the nodes request, and no input that a driver or
an operator tool feeds asks for more than such a publisher offers.

Both graphs (sim and hardware, with the tilt filter and the recorder) are built from
`gr_bringup.core.graph.describe` by `Bringup` on a real context; every subscription's
requested profile is checked against the four publisher kinds by rmw's own rule
(`qos_check_compatible`).
"""
from __future__ import annotations

from pathlib import Path
import re

from gr_bringup.cli.bringup import Bringup
from gr_bringup.core.graph import GraphOptions
import pytest
from rclpy.qos import DurabilityPolicy, qos_check_compatible, QoSCompatibility, QoSProfile
from rclpy.qos import ReliabilityPolicy

ROOT = Path(__file__).resolve().parents[1]
KINDS = {   # publisher kind → its offer
    'reliable volatile': (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
    'best effort volatile': (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE),
    'reliable latched': (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
    'best effort latched': (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL),
}
EVERY = frozenset(KINDS)
RELIABLE = frozenset({'reliable volatile', 'reliable latched'})
# (node, topic) → publisher kinds it must match; inputs fed by drivers and tools match every
# kind, commands the reliable ones (as diff_drive_controller); see the table for why
EXPECTED = {
    ('plant', 'cmd_vel'): RELIABLE,
    ('plant', 'wheel_speeds'): RELIABLE,
    ('state', 'mocap/pose'): EVERY,
    ('tilt_filter', 'imu/data'): EVERY,
    ('tilt_filter', 'cmd_vel'): RELIABLE,
    ('controller', 'state/odom'): EVERY,
    ('controller', 'tilt/odom'): EVERY,
    ('controller', 'estop'): EVERY,
}
PHRASES = {EVERY: 'every publisher', RELIABLE: 'reliable ones, volatile or latched'}


def _offer(kind: str) -> QoSProfile:
    rel, dur = KINDS[kind]
    return QoSProfile(depth=10, reliability=rel, durability=dur)


def _matched_kinds(profiles: list) -> frozenset:
    """Kinds at least one of the node's subscriptions on the topic receives from."""
    return frozenset(k for k in KINDS if any(
        qos_check_compatible(_offer(k), p)[0] != QoSCompatibility.ERROR for p in profiles))


@pytest.fixture
def graphs(ros_graph, tmp_path):
    out = {}
    for mode in ('sim', 'hardware'):
        b = Bringup(GraphOptions(mode=mode, state_source='mocap', record=True,
                                 record_dir=str(tmp_path / mode),
                                 controller={'fallback_source': 'tilt'},
                                 natnet={'server_address': '127.0.0.1', 'transport': 'unicast',
                                         'local_interface': '127.0.0.1'}),
                    context=ros_graph.context)
        nodes = b.start()
        subs: dict[tuple[str, str], list] = {}
        for name, node in nodes.items():
            for sub in node.subscriptions:
                topic = sub.topic_name.removeprefix('/gr/')
                subs.setdefault((name, topic), []).append(sub.qos_profile)
        out[mode] = (b, nodes, subs)
    yield {mode: subs for mode, (_b, _n, subs) in out.items()}
    for b, _nodes, _subs in out.values():
        b.shutdown()


def test_no_driver_or_tool_input_requests_more_than_its_publishers_offer(graphs):
    seen = set()
    for mode, subs in graphs.items():
        for (node, topic), profiles in subs.items():
            if (node, topic) in EXPECTED:
                seen.add((node, topic))
                assert _matched_kinds(profiles) == EXPECTED[(node, topic)], (mode, node, topic)
            # no deadline requested anywhere by default: a standard publisher offers none
            assert all(p.deadline.nanoseconds == 0 for p in profiles), (mode, node, topic)
    assert seen == set(EXPECTED)
    # the e-stop pair: also a latched subscription, so a late joiner sees a standing true
    ctrl = graphs['sim'][('controller', 'estop')]
    assert {p.durability for p in ctrl} == {DurabilityPolicy.TRANSIENT_LOCAL,
                                            DurabilityPolicy.VOLATILE}
    # and a reliable volatile one, to which a reliable one-shot's early sample is resent
    assert any(p.durability == DurabilityPolicy.VOLATILE and
               p.reliability == ReliabilityPolicy.RELIABLE for p in ctrl)
    # the tilt filter subscribes only the speed input it uses (cmd_vel by default), so the
    # death of the state node cannot hold its receive path (tests/test_fault_recovery.py)
    for subs in graphs.values():
        assert ('tilt_filter', 'cmd_vel') in subs and ('tilt_filter', 'state/odom') not in subs


def test_the_audit_table_in_closed_loop_md_says_what_the_nodes_request():
    text = (ROOT / 'docs' / 'closed_loop.md').read_text()
    section = text.split('### QoS audit', 1)[1]
    table = next(b for b in section.split('\n\n') if b.startswith('|'))
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip('|').split('|')]
        topic = re.sub(r'[`]', '', cells[0])
        for node in re.findall(r'[a-z_]+', cells[1].split('(')[0]):
            rows[(node, topic)] = cells
    for key, kinds in EXPECTED.items():
        assert key in rows, f'{key} missing from the QoS audit table'
        assert PHRASES[kinds] in rows[key][3], (key, rows[key])
