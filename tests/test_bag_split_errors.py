"""Split bags read as one, the playback pacer, bag names, and clear errors for damaged bags
(the timing of a real playback: tests/test_bag_play_timing.py, in the serial phase)."""
from __future__ import annotations

import shutil

from bag_support import gr_bag, T0_NS, write_pose_bag
from gr_common.core import qos_profiles as qos
from gr_recording.core.bag import metadata as md
from gr_recording.core.bag.errors import BagError, BagNameError
from gr_recording.core.bag.player import Pacer, Ticker
from gr_recording.core.bag.reader import BagReader
from gr_recording.core.bag.writer import bag_path
from mcap.reader import make_reader
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
import yaml


def test_pacer_schedules_by_log_time_at_rate_and_ticks_the_clock():
    now = [100.0]
    ticks = []
    pacer = Pacer(2.0, clock=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s))
    pacer.ticker = Ticker(10.0, ticks.append)
    assert pacer.wait(T0_NS) == 0.0 and now[0] == 100.0       # the first message: at once
    assert pacer.wait(T0_NS + 1_000_000_000) == 0.0          # 1 s of bag time at rate 2
    assert now[0] == pytest.approx(100.5)
    assert len(ticks) == 6 and ticks == sorted(ticks)        # 10 Hz wall clock, bag time
    assert ticks[1] - ticks[0] == pytest.approx(200_000_000, abs=10)
    now[0] = 102.0                                           # starved: late, no tick burst
    assert pacer.wait(T0_NS + 2_000_000_000) == pytest.approx(1.0)
    assert len(ticks) == 7
    with pytest.raises(ValueError, match='rate must be > 0'):
        Pacer(0.0)


def test_split_bags_read_as_one(tmp_path):
    log_times = T0_NS + np.arange(300) * 10_000_000          # 3 s at 100 Hz
    w = write_pose_bag(tmp_path / 'split', log_times, max_bag_duration_ns=1_000_000_000)
    files = sorted(p.name for p in (tmp_path / 'split').glob('*.mcap'))
    assert files == ['split_0.mcap', 'split_1.mcap', 'split_2.mcap'] and w.split_count == 2
    meta = md.read_metadata(tmp_path / 'split')
    assert meta['relative_file_paths'] == files
    assert [f['message_count'] for f in meta['files']] == [100, 100, 100]
    with BagReader(tmp_path / 'split') as r:
        got = [m.log_time_ns for m in r.messages()]
    assert got == list(log_times)
    with AnyReader([tmp_path / 'split']) as reader:
        assert [t for _c, t, _r in reader.messages()] == list(log_times)


def test_size_split_starts_a_new_file_when_full(tmp_path):
    log_times = T0_NS + np.arange(4000) * 1_000_000
    write_pose_bag(tmp_path / 'bysize', log_times, max_bag_size_bytes=40_000, chunk_size=8192,
                   compression='none')
    files = list((tmp_path / 'bysize').glob('*.mcap'))
    assert len(files) >= 3
    with BagReader(tmp_path / 'bysize') as r:
        assert r.message_count == 4000


@pytest.mark.parametrize('name', ['../escape', 'a/b', '..', '.hidden', '', 'x' * 300])
def test_bag_names_cannot_escape_the_output_directory(tmp_path, name):
    with pytest.raises(BagNameError, match='plain name'):
        bag_path(tmp_path, name)


def _one_line_error(out, *needles):
    assert out.returncode == 1, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('gr-bag: error:'), out.stderr
    assert 'Traceback' not in out.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture
def good_bag(tmp_path):
    write_pose_bag(tmp_path / 'good', T0_NS + np.arange(2000) * 1_000_000, chunk_size=4096)
    return tmp_path / 'good'


def test_truncated_file_gives_one_clear_line_then_recovers(good_bag, tmp_path):
    bad = tmp_path / 'bad'
    shutil.copytree(good_bag, bad)
    (bad / 'metadata.yaml').unlink()
    (bad / 'good_0.mcap').rename(bad / 'bad_0.mcap')
    data = (bad / 'bad_0.mcap').read_bytes()
    (bad / 'bad_0.mcap').write_bytes(data[:len(data) * 2 // 3])
    _one_line_error(gr_bag('info', bad / 'bad_0.mcap'), 'corrupt or truncated', 'recover')
    _one_line_error(gr_bag('info', bad), 'no metadata.yaml', 'gr-bag recover')
    out = gr_bag('recover', bad)
    assert out.returncode == 0, out.stderr
    with BagReader(bad) as r:
        n = r.message_count
        assert 1000 < n < 2000
        assert [m.log_time_ns for m in r.messages()] == \
            list(T0_NS + np.arange(n) * 1_000_000)


def test_garbage_and_malformed_metadata_give_clear_errors(good_bag, tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all' * 10)
    _one_line_error(gr_bag('info', junk), 'corrupt or truncated')
    _one_line_error(gr_bag('info', tmp_path / 'missing'), 'no such bag')
    meta_path = good_bag / 'metadata.yaml'
    doc = yaml.safe_load(meta_path.read_text())
    del doc['rosbag2_bagfile_information']['files'][0]['message_count']
    meta_path.write_text(yaml.safe_dump(doc))
    _one_line_error(gr_bag('info', good_bag), 'files[0] lacks required key(s) message_count')
    meta_path.write_text('rosbag2_bagfile_information: [unclosed')
    _one_line_error(gr_bag('info', good_bag), 'not valid YAML')
    _one_line_error(gr_bag('export', junk, '--topic', '/x', '--csv'), 'corrupt')


def test_export_writes_one_csv_row_per_message(good_bag, tmp_path):
    out = gr_bag('export', good_bag, '--topic', '/gr/mocap/pose', '--csv', '--out',
                 tmp_path / 'pose.csv')
    assert out.returncode == 0, out.stderr
    lines = (tmp_path / 'pose.csv').read_text().splitlines()
    assert lines[0].startswith('log_time_ns,publish_time_ns,header.stamp.sec')
    assert len(lines) == 2001 and lines[5].split(',')[5] == '4.0'
    _one_line_error(gr_bag('export', good_bag, '--topic', '/nope', '--csv'), 'no topic /nope')


@pytest.mark.parametrize('key', md.REQUIRED_KEYS)
def test_metadata_check_rejects_every_missing_required_key(good_bag, key):
    doc = yaml.safe_load((good_bag / 'metadata.yaml').read_text())
    md.check_metadata(doc)
    del doc[md.TOP_KEY][key]
    with pytest.raises(BagError, match=f'lacks required key.*{key}'):
        md.check_metadata(doc)


@pytest.mark.parametrize('key', md.TOPIC_KEYS)
def test_metadata_check_rejects_every_missing_topic_key(good_bag, key):
    doc = yaml.safe_load((good_bag / 'metadata.yaml').read_text())
    del doc[md.TOP_KEY]['topics_with_message_count'][0]['topic_metadata'][key]
    with pytest.raises(BagError, match=f'topic_metadata lacks required key.*{key}'):
        md.check_metadata(doc)


def test_metadata_check_rejects_version_8_string_qos(good_bag):
    doc = yaml.safe_load((good_bag / 'metadata.yaml').read_text())
    tm = doc[md.TOP_KEY]['topics_with_message_count'][0]['topic_metadata']
    tm['offered_qos_profiles'] = '[]'
    with pytest.raises(BagError, match='must be a sequence in version 9'):
        md.check_metadata(doc)
    doc[md.TOP_KEY]['version'] = 8
    with pytest.raises(BagError, match='version must be 9'):
        md.check_metadata(doc)


def test_a_corrupt_chunk_gives_one_line_then_recover_keeps_the_chunks_before_it(good_bag):
    f = good_bag / 'good_0.mcap'
    with open(f, 'rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    ci = chunks[len(chunks) // 2]                      # inside the middle chunk's records
    at = ci.chunk_start_offset + ci.chunk_length // 2
    data = bytearray(f.read_bytes())
    data[at:at + 16] = bytes(b ^ 0xFF for b in data[at:at + 16])
    f.write_bytes(bytes(data))
    _one_line_error(gr_bag('export', good_bag, '--topic', '/gr/mocap/pose', '--csv', '--out',
                           good_bag.parent / 'x.csv'), 'corrupt or truncated')
    _one_line_error(gr_bag('recover', good_bag), 'has a metadata.yaml already')
    out = gr_bag('recover', good_bag, '--force')
    assert out.returncode == 0, out.stderr
    assert 'damaged bytes dropped' in out.stdout
    with BagReader(good_bag) as r:
        n = r.message_count
        assert 300 < n < 2000
        assert [m.log_time_ns for m in r.messages()] == list(T0_NS + np.arange(n) * 1_000_000)


def test_older_metadata_versions_are_read_with_the_keys_they_required(good_bag):
    doc = yaml.safe_load((good_bag / 'metadata.yaml').read_text())
    meta = doc[md.TOP_KEY]
    meta['version'] = 6
    tm = meta['topics_with_message_count'][0]['topic_metadata']
    profiles = tm['offered_qos_profiles']
    tm['offered_qos_profiles'] = qos.to_yaml(profiles)      # v4–8 stored a YAML string
    for key in ('type_description_hash', 'ros_distro'):     # keys of versions 7 and 8
        tm.pop(key, None)
        meta.pop(key, None)
    (good_bag / 'metadata.yaml').write_text(yaml.safe_dump(doc))
    with pytest.raises(BagError, match='version must be 9'):
        md.check_metadata(doc)
    with BagReader(good_bag) as r:
        assert r.metadata['version'] == 6
        assert r.topics['/gr/mocap/pose'].offered_qos_profiles == profiles
        assert r.message_count == 2000
    del meta['files']                                       # required since version 5
    (good_bag / 'metadata.yaml').write_text(yaml.safe_dump(doc))
    _one_line_error(gr_bag('info', good_bag), 'lacks required key(s) files')
