"""Bags recorded before the package layout changed still read.

tests/data/bags/sim_before_layout was recorded by `gr-bringup sim --record --duration-s 4
--plant mocap_rate_hz=50 imu_rate_hz=50` at commit 2ae1897, when the recorder was
gr_robot_control's. It is read here by today's library, CLI and analysis, and checked against
rosbags, an independent reader.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path
import subprocess
import sys

from gr_recording.core.analysis import read_spacetime, read_trajectory
from gr_recording.core.bag.reader import BagReader
from rosbags.highlevel import AnyReader
import yaml

BAG = Path(__file__).resolve().parent / 'data' / 'bags' / 'sim_before_layout'


def _metadata_counts() -> dict[str, int]:
    meta = yaml.safe_load((BAG / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']}


def test_the_library_reads_every_message_the_metadata_counts():
    counts = _metadata_counts()
    assert sum(counts.values()) == 1363 and counts['/gr/cmd_vel'] == 373
    with BagReader(BAG) as r:
        got: dict[str, int] = {}
        for m in r.messages(sorted(r.topics)):
            got[m.topic] = got.get(m.topic, 0) + 1
    assert got == {t: n for t, n in counts.items() if n}


def test_the_analysis_reads_its_trajectory_and_spacetime():
    with BagReader(BAG) as r:
        traj = read_trajectory(r)
        docs = read_spacetime(r)
    assert len(traj.t_s) >= 180 and abs(traj.x_m[0] - 0.3) < 1e-9
    assert docs and docs[0]['name'] == 'schwarzschild_isotropic'


def test_gr_bag_export_agrees_with_rosbags():
    out = subprocess.run([sys.executable, '-m', 'gr_recording.cli.bag', 'export', str(BAG),
                          '--topic', '/gr/state/odom', '--csv'],
                         capture_output=True, text=True, timeout=120, check=True)
    rows = list(csv.DictReader(io.StringIO(out.stdout)))
    with AnyReader([BAG]) as reader:
        conns = [c for c in reader.connections if c.topic == '/gr/state/odom']
        ref = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(conns)]
    assert len(rows) == len(ref) == _metadata_counts()['/gr/state/odom']
    for row, msg in zip(rows, ref):
        assert float(row['pose.pose.position.x']) == msg.pose.pose.position.x
        assert float(row['twist.twist.linear.x']) == msg.twist.twist.linear.x
        assert int(row['header.stamp.nanosec']) == msg.header.stamp.nanosec
