"""`BagWriter`: a rosbag2 (Jazzy) MCAP bag directory, written from raw CDR.

Not thread-safe: one thread (the recorder's writer thread) calls everything.
"""
from __future__ import annotations

from dataclasses import dataclass
import fcntl
import os
from pathlib import Path
import re
from typing import Mapping

from gr_common.core import msgdefs
from gr_common.core import qos_profiles as qos
from gr_recording.core.bag import metadata as md
from gr_recording.core.bag.errors import BagError, BagNameError
from mcap.writer import CompressionType, Writer

_NAME_RE = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$')
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
DEFAULT_CHUNK_SIZE = 1024 * 1024
LIBRARY = 'gr_recording (mcap-python)'
LOCK_NAME = '.recording.lock'


def is_recording(bag_dir: str | os.PathLike) -> bool:
    """Whether a live BagWriter (any process) holds this bag directory's lock."""
    path = Path(bag_dir) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def check_name(name: str, what: str = 'bag name') -> str:
    """A bag name is one plain path component: letters, digits, '.', '_', '-'; no '..'."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or '..' in name:
        raise BagNameError(f'{what} must be a plain name of letters, digits, ".", "_", "-" '
                           f'(no "/" and no ".."), got {name!r}')
    return name


def bag_path(output_dir: str | os.PathLike, name: str) -> Path:
    """`output_dir/name`, refusing any name that would leave output_dir."""
    check_name(name)
    root = Path(output_dir).resolve()
    path = (root / name).resolve()
    if path.parent != root:
        raise BagNameError(f'bag name {name!r} escapes the output directory {root}')
    return path


def split_file_name(bag_name: str, index: int) -> str:
    """`<bag>_<index>.mcap`, the name rosbag2 gives split `index`."""
    return check_name(f'{bag_name}_{int(index)}.mcap', 'split file name')


@dataclass
class WriterOptions:
    compression: str = 'zstd'
    chunk_size: int = DEFAULT_CHUNK_SIZE
    max_bag_size_bytes: int = 0        # 0: never split by size
    max_bag_duration_ns: int = 0       # 0: never split by duration

    def __post_init__(self):
        if self.compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {sorted(COMPRESSIONS)}, '
                             f'got {self.compression!r}')
        if self.chunk_size < 1024:
            raise ValueError(f'chunk_size must be >= 1024 bytes, got {self.chunk_size}')
        if self.max_bag_size_bytes < 0:
            raise ValueError(f'max_bag_size_bytes must be >= 0, got {self.max_bag_size_bytes}')
        if self.max_bag_duration_ns < 0:
            raise ValueError(f'max_bag_duration_ns must be >= 0, got {self.max_bag_duration_ns}')


class _File:
    """One open split: the MCAP writer and its per-file statistics."""

    def __init__(self, path: Path, options: WriterOptions):
        self.path = path
        self.stream = open(path, 'xb')
        self.writer = Writer(self.stream, chunk_size=options.chunk_size,
                             compression=COMPRESSIONS[options.compression])
        self.writer.start(profile='ros2', library=LIBRARY)
        self.record = md.FileRecord(path=path.name)
        self.first_ns: int | None = None
        self.last_ns = 0
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}

    def size_bytes(self) -> int:
        return self.stream.tell()

    def count(self, log_time_ns: int) -> None:
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        self.last_ns = max(self.last_ns, log_time_ns)
        r = self.record
        r.message_count += 1
        r.starting_time_ns = self.first_ns
        r.duration_ns = self.last_ns - self.first_ns


class BagWriter:
    """Write a bag directory `<bag_dir>/<name>_N.mcap` + metadata.yaml, rosbag2 Jazzy layout.

    `add_topic` registers schema and channel (QoS YAML + type hash in the channel metadata);
    `write` takes raw CDR; `flush` closes the open chunk so a crash loses at most what came
    after it; `close` finishes the last file and writes metadata.yaml atomically.
    """

    def __init__(self, bag_dir: str | os.PathLike, options: WriterOptions | None = None,
                 custom_data: Mapping[str, str] | None = None):
        self.bag_dir = Path(bag_dir)
        self.name = check_name(self.bag_dir.name)
        self.options = options or WriterOptions()
        self.custom_data = dict(custom_data or {})
        if self.bag_dir.exists() and any(self.bag_dir.iterdir()):
            raise BagError(f'{self.bag_dir}: bag directory exists and is not empty')
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        # held while recording (released by the kernel even on SIGKILL): recovery skips live bags
        self._lock_fd = os.open(self.bag_dir / LOCK_NAME, os.O_CREAT | os.O_RDWR, 0o644)
        fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self.topics: dict[str, md.TopicRecord] = {}
        self._definitions: dict[str, tuple[str, str]] = {}
        self.files: list[md.FileRecord] = []
        self.split_count = 0
        self._file: _File | None = None
        self._since_size_check = 0
        self.closed = False
        self._open_next()

    # -- topics -------------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: list | None = None,
                  type_hash: str | None = None) -> md.TopicRecord:
        """Register a topic once; later calls return the existing record unchanged.

        `type_hash` None → from the installed Type.json; a graph hash wins when given.
        """
        if topic in self.topics:
            return self.topics[topic]
        msgdefs.split_type(type_name)
        pkg, name = msgdefs.split_type(type_name)
        type_name = f'{pkg}/msg/{name}'
        if type_hash is None:
            type_hash = msgdefs.type_hash(type_name)
        profiles = [qos.normalise(p) for p in (offered_qos_profiles or [])]
        rec = md.TopicRecord(name=topic, type=type_name, offered_qos_profiles=profiles,
                             type_description_hash=type_hash or '')
        if type_name not in self._definitions:
            self._definitions[type_name] = msgdefs.message_definition(type_name)
        self.topics[topic] = rec
        self._register(self._file, rec)
        return rec

    def _register(self, f: _File, rec: md.TopicRecord) -> int:
        if rec.type not in f.schemas:
            encoding, text = self._definitions[rec.type]
            f.schemas[rec.type] = f.writer.register_schema(rec.type, encoding, text.encode())
        channel_id = f.writer.register_channel(
            rec.name, 'cdr', f.schemas[rec.type],
            {'offered_qos_profiles': qos.to_yaml(rec.offered_qos_profiles),
             'topic_type_hash': rec.type_description_hash})
        f.channels[rec.name] = channel_id
        return channel_id

    # -- messages -----------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one raw CDR message; splits first when the current file is full."""
        if self.closed:
            raise BagError(f'{self.bag_dir}: write after close')
        rec = self.topics.get(topic)
        if rec is None:
            raise BagError(f'topic {topic!r} was not added to {self.bag_dir}')
        f = self._file
        if self._should_split(f, log_time_ns):
            self.split()
            f = self._file
        f.writer.add_message(f.channels[topic], int(log_time_ns), data, int(publish_time_ns), 0)
        f.count(int(log_time_ns))
        rec.message_count += 1

    def _should_split(self, f: _File, log_time_ns: int) -> bool:
        if f.record.message_count == 0:
            return False
        o = self.options
        if o.max_bag_duration_ns and log_time_ns - f.first_ns >= o.max_bag_duration_ns:
            return True
        if o.max_bag_size_bytes:
            self._since_size_check += 1
            if self._since_size_check >= 64:
                self._since_size_check = 0
                return f.size_bytes() >= o.max_bag_size_bytes
        return False

    def flush(self, fsync: bool = False) -> None:
        """Close the open chunk and push it to the OS (and to the disk with fsync)."""
        if self._file is None:
            return
        self._file.writer.flush()
        if fsync:
            os.fsync(self._file.stream.fileno())
        if self.options.max_bag_size_bytes and \
                self._file.size_bytes() >= self.options.max_bag_size_bytes and \
                self._file.record.message_count:
            self.split()

    # -- files --------------------------------------------------------------------------------
    def _metadata(self) -> dict:
        return md.bag_metadata(list(self.topics.values()), self.files, self.custom_data)

    def _open_next(self) -> None:
        path = self.bag_dir / split_file_name(self.name, len(self.files))
        f = _File(path, self.options)
        self.files.append(f.record)
        self._file = f
        for rec in self.topics.values():
            self._register(f, rec)
        f.writer.add_metadata('rosbag2', {'serialized_metadata': md.dump(self._metadata(),
                                                                         top_level=False)})

    def _finish_file(self) -> None:
        f = self._file
        f.writer.add_metadata('rosbag2', {'serialized_metadata': md.dump(self._metadata(),
                                                                         top_level=False)})
        f.writer.finish()
        f.stream.flush()
        os.fsync(f.stream.fileno())
        f.stream.close()
        self._file = None

    def split(self) -> None:
        """Finish the current file and continue in `<bag>_<N+1>.mcap`."""
        self._finish_file()
        self.split_count += 1
        self._open_next()

    def close(self) -> dict:
        """Finish the last file and write metadata.yaml atomically; returns the BagMetadata."""
        if self.closed:
            return self._metadata()
        self._finish_file()
        self.closed = True
        meta = self._metadata()
        md.write_atomic(self.bag_dir, meta)
        os.unlink(self.bag_dir / LOCK_NAME)
        os.close(self._lock_fd)
        return meta

    @property
    def message_count(self) -> int:
        return sum(f.message_count for f in self.files)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
