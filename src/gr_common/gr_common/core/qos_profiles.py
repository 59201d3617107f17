"""Offered QoS profiles as rosbag2 stores them (metadata version 9).

A profile is a plain dict with exactly the 9 keys of rosbag2_storage/qos.cpp (jazzy); policies are
strings, durations `{sec, nsec}` with infinite = 2^63 - 1 ns. The channel metadata stores the list
as a YAML *string* (yaml-cpp block style, `[]` if empty); metadata.yaml v9 as a YAML sequence.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

import yaml

INFINITE_NS = 2 ** 63 - 1
KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
        'liveliness_lease_duration', 'avoid_ros_namespace_conventions')
HISTORY = ('keep_last', 'keep_all', 'system_default', 'unknown')
RELIABILITY = ('reliable', 'best_effort', 'system_default', 'best_available', 'unknown')
DURABILITY = ('volatile', 'transient_local', 'system_default', 'best_available', 'unknown')
LIVELINESS = ('automatic', 'manual_by_topic', 'system_default', 'best_available', 'unknown')
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
# rmw enum values (rmw/types.h), for v <= 8 bags that stored integers
_INT_POLICIES = {
    'history': {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'},
    'reliability': {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                    4: 'best_available'},
    'durability': {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
                   4: 'best_available'},
    'liveliness': {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
                   5: 'best_available'},
}


def duration(ns: int) -> dict:
    """ns → {sec, nsec}; infinite (2^63 - 1) → {sec: 9223372036, nsec: 854775807}."""
    ns = int(ns)
    if ns < 0:
        raise ValueError(f'duration must be >= 0 ns, got {ns}')
    sec, nsec = divmod(min(ns, INFINITE_NS), 10 ** 9)
    return {'sec': sec, 'nsec': nsec}


def duration_ns(d: Mapping) -> int:
    return int(d['sec']) * 10 ** 9 + int(d['nsec'])


def profile(history: str = 'unknown', depth: int = 0, reliability: str = 'reliable',
            durability: str = 'volatile', deadline_ns: int = INFINITE_NS,
            lifespan_ns: int = INFINITE_NS, liveliness: str = 'automatic',
            liveliness_lease_duration_ns: int = INFINITE_NS,
            avoid_ros_namespace_conventions: bool = False) -> dict:
    """One offered QoS profile in rosbag2's v9 form; a bad policy name raises ValueError."""
    for key, value, allowed in (('history', history, HISTORY),
                                ('reliability', reliability, RELIABILITY),
                                ('durability', durability, DURABILITY),
                                ('liveliness', liveliness, LIVELINESS)):
        if value not in allowed:
            raise ValueError(f'{key} must be one of {allowed}, got {value!r}')
    return {'history': history, 'depth': int(depth), 'reliability': reliability,
            'durability': durability, 'deadline': duration(deadline_ns),
            'lifespan': duration(lifespan_ns), 'liveliness': liveliness,
            'liveliness_lease_duration': duration(liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


def to_yaml(profiles: Iterable[Mapping]) -> str:
    """The channel-metadata string: a YAML block sequence, `[]` when there is no profile."""
    lines = []
    for p in profiles:
        first = True
        for key in KEYS:
            value = p[key]
            prefix = '- ' if first else '  '
            first = False
            if key in _DURATIONS:
                lines.append(f'{prefix}{key}:')
                lines.append(f'    sec: {int(value["sec"])}')
                lines.append(f'    nsec: {int(value["nsec"])}')
            elif isinstance(value, bool):
                lines.append(f'{prefix}{key}: {"true" if value else "false"}')
            else:
                lines.append(f'{prefix}{key}: {value}')
    return '\n'.join(lines) if lines else '[]'


def normalise(p: Mapping[str, Any]) -> dict:
    """A parsed profile (v9 strings or v<=8 integers) → the v9 dict; ValueError if malformed."""
    missing = [k for k in KEYS if k not in p]
    if missing:
        raise ValueError(f'QoS profile lacks {missing}')
    out = dict(p)
    for key, table in _INT_POLICIES.items():
        if isinstance(out[key], int) and not isinstance(out[key], bool):
            out[key] = table.get(out[key], 'unknown')
    for key in _DURATIONS:
        out[key] = {'sec': int(out[key]['sec']), 'nsec': int(out[key]['nsec'])}
    out['depth'] = int(out['depth'])
    out['avoid_ros_namespace_conventions'] = bool(out['avoid_ros_namespace_conventions'])
    return {k: out[k] for k in KEYS}


def from_yaml(text: str) -> list[dict]:
    """Parse the channel-metadata string (or '' → [])."""
    if not text or not text.strip():
        return []
    doc = yaml.safe_load(text)
    if doc is None:
        return []
    if not isinstance(doc, list):
        raise ValueError(f'offered_qos_profiles must be a YAML sequence, got {type(doc).__name__}')
    return [normalise(p) for p in doc]


def playback_profile(offers: list[Mapping]) -> dict:
    """The QoS a replay offers (rosbag2 adapt_offer_to_recorded_offers).

    Recorded reliability, durability, deadline, lifespan and liveliness when every recorded offer
    agrees, else the defaults (reliable, volatile, infinite, automatic); history keep_last(10).
    """
    result = profile(history='keep_last', depth=10)
    for key in ('reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
                'liveliness_lease_duration'):
        values = [o[key] for o in offers]
        if values and all(v == values[0] for v in values) and values[0] not in (
                'unknown', 'system_default', 'best_available'):
            result[key] = values[0]
    return result
