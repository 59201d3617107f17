"""`RecorderConfig`: every parameter of the recorder node, with units, defaults and bounds."""
from __future__ import annotations

from dataclasses import dataclass, field, fields
import math
import re
from typing import Any, Mapping

from gr_recording.core.bag.writer import check_name, COMPRESSIONS

# name → (description with unit, (min, max) or None); the node builds its descriptors from this
DESCRIPTIONS: dict[str, tuple[str, tuple[float, float] | None]] = {
    'output_dir': ('directory the bag directory is created in (relative: to the working '
                   'directory); unfinished bags found here are recovered at start', None),
    'bag_name': ('name of the bag directory; empty: rosbag2_YYYY_MM_DD-HH_MM_SS. A plain '
                 'name (no "/" or "..")', None),
    'topics': ('topics to record (relative names resolve in the node namespace); empty and '
               'regex empty: every topic', None),
    'regex': ('record every topic whose absolute name matches this Python regex (search)', None),
    'exclude': ('never record topics whose absolute name matches this regex', None),
    'include_hidden': ('also record hidden topics (a path element starting with "_")', None),
    'max_bag_size_bytes': ('split to a new file once the current one reaches this size [bytes];'
                           ' 0: never', (0, 2 ** 62)),
    'max_bag_duration_s': ('split to a new file once the current one spans this long [s]; '
                           '0: never', (0.0, 1.0e6)),
    'compression': ('MCAP chunk compression: zstd, lz4 or none', None),
    'chunk_size_bytes': ('MCAP chunk size before compression [bytes]', (1024, 1 << 30)),
    'flush_period_s': ('close the open chunk and hand it to the OS this often [s]; bounds the '
                       'data a crash loses (must be <= 1 s)', (0.01, 1.0)),
    'fsync': ('fsync at every flush (survive power loss, costs disk latency)', None),
    'discovery_period_s': ('poll the ROS graph for new topics and publishers this often [s]',
                           (0.05, 10.0)),
    'queue_limit': ('messages buffered between the callbacks and the writer thread before new '
                    'ones are dropped (and counted)', (100, 10_000_000)),
    'subscription_depth': ('history depth of each raw subscription; a burst that outruns the '
                           'recorder by more than this is replaced in the DDS history (keep '
                           'last) before it is taken, and not counted: raise it for bursts',
                           (1, 100_000)),
}


@dataclass(frozen=True)
class RecorderConfig:
    output_dir: str = 'runs'
    bag_name: str = ''
    topics: tuple[str, ...] = field(default_factory=tuple)
    regex: str = ''
    exclude: str = ''
    include_hidden: bool = False
    max_bag_size_bytes: int = 0
    max_bag_duration_s: float = 0.0
    compression: str = 'zstd'
    chunk_size_bytes: int = 1024 * 1024
    flush_period_s: float = 0.5
    fsync: bool = False
    discovery_period_s: float = 0.5
    queue_limit: int = 1_000_000
    subscription_depth: int = 1000

    def __post_init__(self):
        for f in fields(self):      # a wrong type is a ValueError naming the field, too
            v, d = getattr(self, f.name), f.default
            if (isinstance(d, bool) and not isinstance(v, bool)) or \
                    (isinstance(d, str) and not isinstance(v, str)):
                raise ValueError(f'{f.name} must be a {type(d).__name__}, got {v!r}')
        if not isinstance(self.output_dir, str) or not self.output_dir:
            raise ValueError(f'output_dir must be a non-empty path, got {self.output_dir!r}')
        if self.bag_name:
            try:
                check_name(self.bag_name)
            except ValueError as exc:
                raise ValueError(str(exc)) from None
        for t in self.topics:
            if not isinstance(t, str) or not t or ' ' in t:
                raise ValueError(f'topics entries must be topic names, got {t!r}')
        for key in ('regex', 'exclude'):
            try:
                re.compile(getattr(self, key))
            except re.error as exc:
                raise ValueError(f'{key} must be a valid regex, got {getattr(self, key)!r} '
                                 f'({exc})') from None
        if self.compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {sorted(COMPRESSIONS)}, '
                             f'got {self.compression!r}')
        for name, (_desc, bounds) in DESCRIPTIONS.items():
            if bounds is None:
                continue
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value) or not bounds[0] <= value <= bounds[1]:
                raise ValueError(f'{name} must be in [{bounds[0]}, {bounds[1]}], got {value!r}')

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any]) -> 'RecorderConfig':
        """Build from parameter values; unknown keys are ignored, None means the default."""
        kwargs = {}
        for f in fields(cls):
            if f.name in m and m[f.name] is not None:
                v = m[f.name]
                if f.name == 'topics':
                    v = tuple(v)
                kwargs[f.name] = v
        return cls(**kwargs)

    def selects(self, topic: str, namespace: str = '/') -> bool:
        """Whether the absolute topic name is to be recorded under this configuration."""
        if self.exclude and re.search(self.exclude, topic):
            return False
        if not self.include_hidden and any(p.startswith('_') for p in topic.split('/')):
            return False
        if not self.topics and not self.regex:
            return True
        if topic in {resolve_topic(t, namespace) for t in self.topics}:
            return True
        return bool(self.regex) and re.search(self.regex, topic) is not None


def resolve_topic(name: str, namespace: str = '/') -> str:
    """'mocap/pose' in '/gr' → '/gr/mocap/pose'; absolute names unchanged; '~' not supported."""
    if name.startswith('/'):
        return name
    ns = namespace.rstrip('/')
    return f'{ns}/{name}'
