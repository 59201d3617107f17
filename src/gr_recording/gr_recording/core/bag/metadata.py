"""metadata.yaml, version 9, exactly as rosbag2 Jazzy reads it (rosbag2_storage/yaml.hpp).

The decoder calls `node[key].as<T>()` for every key, so every key of `REQUIRED_KEYS`,
`TOPIC_KEYS` and `FILE_KEYS` is mandatory; `check_metadata` enforces the same rule here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any, Mapping

from gr_common.core import qos_profiles as qos
from gr_recording.core.bag.errors import BagError
import yaml

VERSION = 9
TOP_KEY = 'rosbag2_bagfile_information'
REQUIRED_KEYS = ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                 'topics_with_message_count', 'compression_format', 'compression_mode',
                 'relative_file_paths', 'files', 'custom_data', 'ros_distro')
TOPIC_KEYS = ('name', 'type', 'serialization_format', 'offered_qos_profiles',
              'type_description_hash')
FILE_KEYS = ('path', 'starting_time', 'duration', 'message_count')
# the metadata version that made a key mandatory (rosbag2_storage/yaml.hpp); absent: version 1
SINCE = {'compression_format': 3, 'compression_mode': 3, 'files': 5, 'custom_data': 6,
         'ros_distro': 8, 'offered_qos_profiles': 4, 'type_description_hash': 7}


@dataclass
class TopicRecord:
    """One topic of a bag: what the channel metadata and metadata.yaml both say about it."""

    name: str
    type: str  # noqa: A003 (rosbag2's field name)
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    message_count: int = 0


@dataclass
class FileRecord:
    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def bag_metadata(topics: list[TopicRecord], files: list[FileRecord],
                 custom_data: Mapping[str, str] | None = None,
                 ros_distro: str | None = None) -> dict:
    """The BagMetadata mapping (no top-level key) for these topics and files."""
    counted = [f for f in files if f.message_count > 0]
    if counted:
        start = min(f.starting_time_ns for f in counted)
        end = max(f.starting_time_ns + f.duration_ns for f in counted)
    else:
        start = end = 0
    return {
        'version': VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(end - start)},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(sum(f.message_count for f in files)),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.type,
                                'serialization_format': t.serialization_format,
                                'offered_qos_profiles': [dict(p) for p in t.offered_qos_profiles],
                                'type_description_hash': t.type_description_hash},
             'message_count': int(t.message_count)} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [{'path': f.path,
                   'starting_time': {'nanoseconds_since_epoch': int(f.starting_time_ns)},
                   'duration': {'nanoseconds': int(f.duration_ns)},
                   'message_count': int(f.message_count)} for f in files],
        'custom_data': {str(k): str(v) for k, v in (custom_data or {}).items()},
        'ros_distro': (ros_distro if ros_distro is not None
                       else os.environ.get('ROS_DISTRO', 'jazzy')),
    }


def dump(meta: Mapping, top_level: bool = True) -> str:
    """YAML text: with the `rosbag2_bagfile_information` key for metadata.yaml, without it for
    the MCAP `rosbag2` metadata record (`serialized_metadata`)."""
    doc = {TOP_KEY: dict(meta)} if top_level else dict(meta)
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=False, width=1000)


def write_atomic(bag_dir: Path, meta: Mapping) -> Path:
    """Write `<bag_dir>/metadata.yaml` through a temp file, fsync and os.replace."""
    path = Path(bag_dir) / 'metadata.yaml'
    tmp = path.with_name('.metadata.yaml.tmp')
    with open(tmp, 'w') as f:
        f.write(dump(meta))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def _need(mapping: Any, keys, where: str) -> None:
    if not isinstance(mapping, Mapping):
        raise BagError(f'{where} must be a mapping, got {type(mapping).__name__}')
    missing = [k for k in keys if k not in mapping]
    if missing:
        raise BagError(f'{where} lacks required key(s) {", ".join(missing)}')


def check_metadata(doc: Any, source: str = 'metadata.yaml', accept_older: bool = False) -> dict:
    """Validate a parsed metadata.yaml with every key rosbag2 Jazzy requires; return BagMetadata.

    Version 9 only by default (what we write, checked key by key). `accept_older` also reads
    versions 1–8 with the keys each one required, normalised to the version-9 form (QoS strings
    parsed into lists, later keys filled with their empty values). Raises BagError naming the
    first missing or malformed key.
    """
    _need(doc, (TOP_KEY,), source)
    meta = doc[TOP_KEY]
    _need(meta, ('version',), f'{source}: {TOP_KEY}')
    v = meta['version']
    if not isinstance(v, int) or isinstance(v, bool) or not (
            v == VERSION or (accept_older and 1 <= v < VERSION)):
        want = f'1..{VERSION}' if accept_older else str(VERSION)
        raise BagError(f'{source}: version must be {want}, got {v!r}')
    _need(meta, [k for k in REQUIRED_KEYS if SINCE.get(k, 1) <= v], f'{source}: {TOP_KEY}')
    if v < VERSION:
        meta = dict(meta)
        meta.setdefault('compression_format', '')
        meta.setdefault('compression_mode', '')
        meta.setdefault('files', [])
        meta.setdefault('custom_data', {})
        meta.setdefault('ros_distro', '')
    if meta['storage_identifier'] != 'mcap':
        raise BagError(f'{source}: storage_identifier must be mcap, got '
                       f'{meta["storage_identifier"]!r}')
    _need(meta['duration'], ('nanoseconds',), f'{source}: duration')
    _need(meta['starting_time'], ('nanoseconds_since_epoch',), f'{source}: starting_time')
    if not isinstance(meta['topics_with_message_count'], list):
        raise BagError(f'{source}: topics_with_message_count must be a sequence')
    for i, entry in enumerate(meta['topics_with_message_count']):
        where = f'{source}: topics_with_message_count[{i}]'
        _need(entry, ('topic_metadata', 'message_count'), where)
        tm = entry['topic_metadata']
        _need(tm, [k for k in TOPIC_KEYS if SINCE.get(k, 1) <= v], where + '.topic_metadata')
        if v < VERSION:
            tm.setdefault('type_description_hash', '')
            profiles = tm.get('offered_qos_profiles', '')
            if isinstance(profiles, str):
                try:
                    tm['offered_qos_profiles'] = qos.from_yaml(profiles)
                except ValueError as exc:
                    raise BagError(f'{where}.topic_metadata.offered_qos_profiles: {exc}') from None
        if not isinstance(tm['offered_qos_profiles'], list):
            raise BagError(f'{where}.topic_metadata.offered_qos_profiles must be a sequence '
                           f'in version 9')
    if not isinstance(meta['relative_file_paths'], list):
        raise BagError(f'{source}: relative_file_paths must be a sequence')
    for p in meta['relative_file_paths']:
        if not isinstance(p, str) or '/' in p or '\\' in p or p in ('', '.', '..'):
            raise BagError(f'{source}: relative_file_paths entry {p!r} is not a plain file name')
    if not isinstance(meta['files'], list):
        raise BagError(f'{source}: files must be a sequence')
    for i, entry in enumerate(meta['files']):
        where = f'{source}: files[{i}]'
        _need(entry, FILE_KEYS, where)
        _need(entry['starting_time'], ('nanoseconds_since_epoch',), where + '.starting_time')
        _need(entry['duration'], ('nanoseconds',), where + '.duration')
    if meta['custom_data'] is not None and not isinstance(meta['custom_data'], Mapping):
        raise BagError(f'{source}: custom_data must be a mapping or ~')
    return meta


def read_metadata(bag_dir: Path) -> dict:
    """Load and check `<bag_dir>/metadata.yaml` (every key its version requires; versions 1–9
    read, normalised to 9); BagError names the problem."""
    path = Path(bag_dir) / 'metadata.yaml'
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise BagError(f'{bag_dir}: no metadata.yaml (unfinished bag? run: gr-bag recover '
                       f'{bag_dir})') from None
    except OSError as exc:
        raise BagError(f'{path}: cannot read ({exc.strerror})') from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        reason = str(exc).splitlines()[0]
        raise BagError(f'{path}: not valid YAML ({reason})') from None
    return check_metadata(doc, str(path), accept_older=True)
