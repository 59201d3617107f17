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
