"""Pose bags for the bag tests: `write_pose_bag(dir, log_times_ns, **WriterOptions)` and
`gr_bag(*args)` (the CLI, as a subprocess)."""
from __future__ import annotations

from pathlib import Path
import subprocess
import sys

from geometry_msgs.msg import PoseStamped
from gr_common.core import qos_profiles as qos
from gr_recording.core.bag.writer import BagWriter, WriterOptions
from rclpy.serialization import serialize_message

POSE = 'geometry_msgs/msg/PoseStamped'
T0_NS = 1_700_000_000 * 10 ** 9


def pose_cdr(i: int) -> bytes:
    m = PoseStamped()
    m.header.frame_id = 'membrane'
    m.pose.position.x = float(i)
    return serialize_message(m)


def write_pose_bag(bag: Path, log_times_ns, **options) -> BagWriter:
    w = BagWriter(bag, WriterOptions(**options))
    w.add_topic('/gr/mocap/pose', POSE, [qos.profile(reliability='reliable')])
    for i, t in enumerate(log_times_ns):
        w.write('/gr/mocap/pose', pose_cdr(i), int(t), int(t) - 1000)
    w.close()
    return w


def gr_bag(*args, timeout=60):
    return subprocess.run([sys.executable, '-m', 'gr_recording.cli.bag', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)
