"""gr_recording's ROS-free bag library: what BagWriter writes, BagReader and mcap read back."""
from __future__ import annotations

import struct

from gr_recording.core.bag.cdr import parse_string_message
from gr_recording.core.bag.errors import BagError
from gr_recording.core.bag.reader import BagReader
from gr_recording.core.bag.writer import BagWriter, WriterOptions
from mcap.reader import make_reader
import pytest
import yaml


def _string_cdr(text: str) -> bytes:
    raw = text.encode() + b'\0'
    return b'\x00\x01\x00\x00' + struct.pack('<I', len(raw)) + raw


def test_written_messages_read_back_in_order_with_metadata_and_a_schema(tmp_path):
    bag = tmp_path / 'run'
    w = BagWriter(bag, WriterOptions())
    w.add_topic('/gr/spacetime', 'std_msgs/msg/String')
    for i in range(50):
        w.write('/gr/spacetime', _string_cdr(f'm{i}'), 1_000_000 * i, 1_000_000 * i + 7)
    w.close()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 50 and meta['storage_identifier'] == 'mcap'
    with BagReader(bag) as r:
        got = [(m.log_time_ns, parse_string_message(m.data)) for m in r.messages()]
    assert got == [(1_000_000 * i, f'm{i}') for i in range(50)]
    mcap_file = next(bag.glob('*.mcap'))
    with open(mcap_file, 'rb') as f:            # the independent reader: mcap's own
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    assert schemas['std_msgs/msg/String'].encoding == 'ros2msg'


def test_misuse_is_a_bag_error_naming_what_is_wrong(tmp_path):
    w = BagWriter(tmp_path / 'b')
    with pytest.raises(BagError, match="topic '/x' was not added"):
        w.write('/x', b'', 0, 0)
    w.close()
    with pytest.raises(BagError, match='write after close'):
        w.write('/x', b'', 0, 0)
    with pytest.raises(BagError, match='exists and is not empty'):
        BagWriter(tmp_path / 'b')
