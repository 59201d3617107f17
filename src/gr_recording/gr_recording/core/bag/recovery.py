"""Recover an unfinished bag: a directory of `<name>_N.mcap` files without metadata.yaml.

Procedure (reference notes §11.5): every file that still opens with an intact summary is kept.
Every other one is stream-read (mcap `StreamReader`, CRCs checked) up to the first damaged
record; its schemas, channels, messages and non-`rosbag2` metadata are rewritten into a new
indexed file, which is read back and counted before it replaces the original. metadata.yaml is
then built from the channel metadata (QoS, type hash) and the counted messages, and written
atomically.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path

from gr_common.core import qos_profiles as qos
from gr_recording.core.bag import metadata as md
from gr_recording.core.bag.errors import BagError
from gr_recording.core.bag.reader import split_files
from gr_recording.core.bag.writer import COMPRESSIONS, is_recording, LIBRARY
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer


@dataclass
class FileReport:
    path: str
    intact: bool
    messages: int
    lost_bytes: int = 0
    error: str = ''


@dataclass
class RecoveryReport:
    bag_dir: str
    files: list[FileReport] = field(default_factory=list)
    metadata: dict | None = None

    @property
    def message_count(self) -> int:
        return sum(f.messages for f in self.files)


def is_unfinished(bag_dir: Path) -> bool:
    """A directory holding split files but no metadata.yaml, whose writer is gone: a recording
    that never closed (a live recording holds its lock and is not unfinished)."""
    bag_dir = Path(bag_dir)
    return bag_dir.is_dir() and not (bag_dir / 'metadata.yaml').exists() and \
        bool(split_files(bag_dir)) and not is_recording(bag_dir)


def find_unfinished(output_dir: Path) -> list[Path]:
    """Every unfinished bag directly below output_dir."""
    output_dir = Path(output_dir)
    if not output_dir.is_dir():
        return []
    return sorted(p for p in output_dir.iterdir() if is_unfinished(p))


def _intact_stats(path: Path):
    """The summary if the file has a valid footer and summary and every chunk reads, else None."""
    try:
        with open(path, 'rb') as f:
            reader = make_reader(f, validate_crcs=True)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None or header.profile != 'ros2':
                return None
            n = sum(1 for _ in reader.iter_messages(log_time_order=False))
    except Exception:  # damaged: recovered by streaming below
        return None
    if summary.statistics and n != summary.statistics.message_count:
        return None
    return summary


def _salvage(path: Path, compression: str) -> FileReport:
    """Stream-copy the readable prefix of `path` into a new indexed file, verify, replace."""
    tmp = path.with_name(f'.{path.name}.recovering')
    n_messages = 0
    error = ''
    good_offset = 0
    with open(path, 'rb') as src, open(tmp, 'wb') as dst:
        writer = Writer(dst, compression=COMPRESSIONS[compression])
        writer.start(profile='ros2', library=LIBRARY)
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        try:
            for record in StreamReader(src, validate_crcs=True, record_size_limit=1 << 30).records:
                if isinstance(record, Schema):
                    if record.id not in schema_map:
                        schema_map[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    if record.id not in channel_map and record.schema_id in schema_map:
                        channel_map[record.id] = writer.register_channel(
                            record.topic, record.message_encoding,
                            schema_map[record.schema_id], dict(record.metadata))
                elif isinstance(record, Message):
                    cid = channel_map.get(record.channel_id)
                    if cid is not None:
                        writer.add_message(cid, record.log_time, record.data,
                                           record.publish_time, record.sequence)
                        n_messages += 1
                elif isinstance(record, Metadata) and record.name != 'rosbag2':
                    writer.add_metadata(record.name, dict(record.metadata))
                good_offset = src.tell()
        except Exception as exc:  # the damaged tail: stop here, keep what was read
            error = f'{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ""}'
        writer.finish()
        dst.flush()
        os.fsync(dst.fileno())
    size = path.stat().st_size
    # verify the copy with an independent (seeking, indexed) read before replacing
    try:
        with open(tmp, 'rb') as f:
            summary = make_reader(f).get_summary()
            counted = summary.statistics.message_count if summary and summary.statistics else 0
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        raise BagError(f'{path}: recovered copy does not verify ({exc}); original kept') from None
    if counted != n_messages:
        tmp.unlink(missing_ok=True)
        raise BagError(f'{path}: recovered copy holds {counted} messages, expected {n_messages}; '
                       f'original kept')
    os.replace(tmp, path)
    return FileReport(str(path.name), False, n_messages, max(0, size - good_offset), error)


def recover_bag(bag_dir: str | os.PathLike, compression: str = 'zstd',
                force: bool = False) -> RecoveryReport:
    """Make an unfinished bag directory readable again and write its metadata.yaml.

    With `force`, a bag that has a metadata.yaml is rebuilt too. Raises BagError if bag_dir is
    not a bag directory.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f'{bag_dir}: not a bag directory')
    if is_recording(bag_dir):
        raise BagError(f'{bag_dir}: is being recorded right now (its writer holds the lock)')
    if (bag_dir / 'metadata.yaml').exists() and not force:
        raise BagError(f'{bag_dir}: has a metadata.yaml already (finished bag); '
                       f'use --force to rebuild it')
    files = split_files(bag_dir)
    if not files:
        raise BagError(f'{bag_dir}: no <name>_N.mcap files to recover')
    report = RecoveryReport(str(bag_dir))
    topics: dict[str, md.TopicRecord] = {}
    file_records: list[md.FileRecord] = []
    for path in files:
        if path.stat().st_size == 0:
            path.unlink()
            report.files.append(FileReport(path.name, False, 0, 0, 'empty file removed'))
            continue
        summary = _intact_stats(path)
        if summary is None:
            report.files.append(_salvage(path, compression))
            with open(path, 'rb') as f:
                summary = make_reader(f).get_summary()
        else:
            report.files.append(FileReport(path.name, True,
                                           summary.statistics.message_count
                                           if summary.statistics else 0))
        st = summary.statistics
        rec = md.FileRecord(path.name)
        if st and st.message_count:
            rec.message_count = st.message_count
            rec.starting_time_ns = st.message_start_time
            rec.duration_ns = st.message_end_time - st.message_start_time
        file_records.append(rec)
        counts = st.channel_message_counts if st else {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            t = topics.get(ch.topic)
            if t is None:
                try:
                    profiles = qos.from_yaml(ch.metadata.get('offered_qos_profiles', ''))
                except ValueError:
                    profiles = []
                t = md.TopicRecord(ch.topic, schema.name if schema else '', profiles,
                                   ch.metadata.get('topic_type_hash', ''))
                topics[ch.topic] = t
            t.message_count += counts.get(cid, 0)
    meta = md.bag_metadata(list(topics.values()), file_records,
                           {'gr_robot.recovered': 'true'})
    md.write_atomic(bag_dir, meta)
    report.metadata = meta
    return report
