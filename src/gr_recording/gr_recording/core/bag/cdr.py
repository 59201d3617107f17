"""The few CDR layouts the recorder reads itself (no message classes in core)."""
from __future__ import annotations

import struct


def parse_string_message(data: bytes) -> str:
    """std_msgs/msg/String CDR (4-byte encapsulation, uint32 length incl. NUL, bytes) → str."""
    if len(data) < 8:
        raise ValueError(f'std_msgs/String CDR must be >= 8 bytes, got {len(data)}')
    little = data[1] == 1
    (n,) = struct.unpack_from('<I' if little else '>I', data, 4)
    if n == 0 or 8 + n > len(data):
        raise ValueError(f'std_msgs/String CDR length {n} does not fit {len(data)} bytes')
    return data[8:8 + n - 1].decode('utf-8', errors='replace')


def _align(p: int, n: int) -> int:
    return (p + n - 1) // n * n


def _string_end(data: bytes, p: int, fmt: str) -> int:
    """Offset (payload-relative) just past a CDR string starting at payload offset p."""
    p = _align(p, 4)
    (n,) = struct.unpack_from(fmt, data, 4 + p)
    end = p + 4 + n
    if 4 + end > len(data):
        raise ValueError(f'CDR string of {n} bytes overruns a {len(data)}-byte message')
    return end


def parse_pose(data: bytes, type_name: str) -> tuple[int, float, float, float, float, float,
                                                     float]:
    """(stamp_ns, x, y, qx, qy, qz, qw) of PoseStamped or Odometry CDR, without decoding it all.

    Layout (XCDR1, offsets from the end of the 4-byte encapsulation header): Header
    {int32 sec, uint32 nanosec, string frame_id}; Odometry adds string child_frame_id; then
    8-aligned float64 position x, y, z and orientation x, y, z, w.
    """
    if len(data) < 16:
        raise ValueError(f'{type_name} CDR must be >= 16 bytes, got {len(data)}')
    little = data[1] == 1
    e = '<' if little else '>'
    sec, nsec = struct.unpack_from(e + 'iI', data, 4)
    p = _string_end(data, 8, e + 'I')
    if type_name == 'nav_msgs/msg/Odometry':
        p = _string_end(data, p, e + 'I')
    elif type_name != 'geometry_msgs/msg/PoseStamped':
        raise ValueError(f'parse_pose handles PoseStamped and Odometry, not {type_name}')
    p = _align(p, 8)
    if 4 + p + 56 > len(data):
        raise ValueError(f'{type_name} CDR of {len(data)} bytes is too short for a pose')
    x, y, _z, qx, qy, qz, qw = struct.unpack_from(e + '7d', data, 4 + p)
    return sec * 1_000_000_000 + nsec, x, y, qx, qy, qz, qw
