"""`BagReader`: read a bag directory (every split, one log-time ordered stream) or one `.mcap`.

Every failure of the underlying MCAP library (truncated file, bad magic, bad CRC, bad chunk)
becomes a `BagError` whose one-line message names the file and suggests `gr-bag recover`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import heapq
from pathlib import Path
import re
from typing import Iterable, Iterator

from gr_common.core import qos_profiles as qos
from gr_recording.core.bag import metadata as md
from gr_recording.core.bag.errors import BagError
from mcap.reader import make_reader

_SPLIT_RE = re.compile(r'^(?P<bag>.+)_(?P<index>\d+)\.mcap$')


@dataclass
class RawMessage:
    topic: str
    type: str  # noqa: A003 (rosbag2's field name)
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class TopicInfo:
    name: str
    type: str  # noqa: A003 (rosbag2's field name)
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0
    schema_encoding: str = ''
    schema_data: bytes = b''


def _fail(path: Path, exc: BaseException) -> BagError:
    reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return BagError(f'{path}: corrupt or truncated MCAP ({type(exc).__name__}: {reason}); '
                    f'try: gr-bag recover {path.parent if path.suffix == ".mcap" else path}')


def split_files(bag_dir: Path) -> list[Path]:
    """The `<name>_N.mcap` files of a bag directory, in split order."""
    found = []
    for p in Path(bag_dir).iterdir():
        m = _SPLIT_RE.match(p.name)
        if m and p.is_file():
            found.append((int(m.group('index')), p))
    return [p for _i, p in sorted(found)]


class _McapFile:
    """One MCAP file opened with a seeking reader; its summary read eagerly (fails early)."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.stream = open(path, 'rb')
        except OSError as exc:
            raise BagError(f'{path}: cannot open ({exc.strerror})') from None
        try:
            self.reader = make_reader(self.stream, validate_crcs=True)
            header = self.reader.get_header()
            self.summary = self.reader.get_summary()
        except Exception as exc:  # any mcap/zstd/struct failure → one clear error
            self.stream.close()
            raise _fail(path, exc) from None
        if header.profile != 'ros2':
            self.stream.close()
            raise BagError(f'{path}: MCAP profile is {header.profile!r}, not ros2')
        if self.summary is None:
            self.stream.close()
            raise BagError(f'{path}: MCAP file has no summary; try: gr-bag recover {path.parent}')

    def messages(self, topics: set[str] | None, ordered: bool = True) -> Iterator[RawMessage]:
        try:
            for schema, channel, message in self.reader.iter_messages(
                    topics=list(topics) if topics is not None else None,
                    log_time_order=ordered):
                yield RawMessage(channel.topic, schema.name if schema else '', message.data,
                                 message.log_time, message.publish_time)
        except BagError:
            raise
        except Exception as exc:
            raise _fail(self.path, exc) from None

    def close(self) -> None:
        self.stream.close()


class BagReader:
    """A bag directory or a bare `.mcap` file; `topics`, `messages()`, `info()`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.metadata: dict | None = None
        if self.path.is_dir():
            self.metadata = md.read_metadata(self.path)
            names = self.metadata['relative_file_paths']
            files = [self.path / n for n in names]
            missing = [str(f) for f in files if not f.is_file()]
            if missing:
                raise BagError(f'{self.path}: metadata.yaml lists missing file(s) '
                               f'{", ".join(missing)}')
        elif self.path.is_file():
            files = [self.path]
        else:
            raise BagError(f'{self.path}: no such bag (directory or .mcap file)')
        self.files: list[_McapFile] = []
        try:
            for f in files:
                self.files.append(_McapFile(f))
        except BagError:
            self.close()
            raise
        self.topics: dict[str, TopicInfo] = {}
        self._collect_topics()

    def _collect_topics(self) -> None:
        yaml_topics = {}
        if self.metadata is not None:
            for entry in self.metadata['topics_with_message_count']:
                tm = entry['topic_metadata']
                yaml_topics[tm['name']] = (tm, entry['message_count'])
        for f in self.files:
            s = f.summary
            counts = s.statistics.channel_message_counts if s.statistics else {}
            for cid, ch in s.channels.items():
                schema = s.schemas.get(ch.schema_id)
                info = self.topics.get(ch.topic)
                if info is None:
                    try:
                        profiles = qos.from_yaml(ch.metadata.get('offered_qos_profiles', ''))
                    except ValueError as exc:
                        raise BagError(f'{f.path}: channel {ch.topic}: bad '
                                       f'offered_qos_profiles ({exc})') from None
                    info = TopicInfo(ch.topic, schema.name if schema else '', profiles,
                                     ch.metadata.get('topic_type_hash', ''),
                                     schema_encoding=schema.encoding if schema else '',
                                     schema_data=schema.data if schema else b'')
                    self.topics[ch.topic] = info
                info.message_count += counts.get(cid, 0)
        for name, (tm, _count) in yaml_topics.items():
            if name not in self.topics:
                self.topics[name] = TopicInfo(name, tm['type'],
                                              [qos.normalise(p)
                                               for p in tm['offered_qos_profiles']],
                                              tm['type_description_hash'])

    def messages(self, topics: Iterable[str] | None = None,
                 ordered: bool = True) -> Iterator[RawMessage]:
        """Every message of every split in log-time order (ties: split order).

        `ordered=False`: file order (chunk by chunk, faster) for callers that sort themselves.
        """
        wanted = set(topics) if topics is not None else None
        if wanted is not None:
            unknown = sorted(wanted - set(self.topics))
            if unknown:
                raise BagError(f'{self.path}: no topic(s) {", ".join(unknown)} in the bag; '
                               f'it has {", ".join(sorted(self.topics)) or "none"}')
        streams = [f.messages(wanted, ordered) for f in self.files]
        if not ordered:
            return (m for s in streams for m in s)
        if len(streams) == 1:
            return streams[0]
        return heapq.merge(*streams, key=lambda m: m.log_time_ns)

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def time_range_ns(self) -> tuple[int, int]:
        starts, ends = [], []
        for f in self.files:
            st = f.summary.statistics
            if st and st.message_count:
                starts.append(st.message_start_time)
                ends.append(st.message_end_time)
        if not starts:
            return 0, 0
        return min(starts), max(ends)

    def info(self) -> dict:
        """What `ros2 bag info` shows, as a mapping."""
        start, end = self.time_range_ns()
        compression = set()
        size = 0
        for f in self.files:
            size += f.path.stat().st_size
            for ci in f.summary.chunk_indexes:
                compression.add(ci.compression or 'none')
        return {
            'path': str(self.path),
            'files': [str(f.path.name) for f in self.files],
            'size_bytes': size,
            'storage_identifier': 'mcap',
            'duration_ns': end - start,
            'start_ns': start,
            'end_ns': end,
            'message_count': self.message_count,
            'chunk_compression': sorted(compression),
            'topics': [{'name': t.name, 'type': t.type, 'count': t.message_count,
                        'serialization_format': 'cdr',
                        'type_description_hash': t.type_description_hash,
                        'offered_qos_profiles': t.offered_qos_profiles}
                       for t in sorted(self.topics.values(), key=lambda t: t.name)],
        }

    def close(self) -> None:
        for f in self.files:
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
