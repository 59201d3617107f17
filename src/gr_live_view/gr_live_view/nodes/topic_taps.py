"""Raw taps on every topic of the graph, for a viewer: subscriptions no executor waits on.

Used by the Foxglove server (nodes/foxglove_server.py, over DDS from its own process) and by
gr-bringup's side of it (nodes/foxglove_link.py, in the graph's process). The subscriptions live
on a node of their own that no executor spins, so the graph's executor pays no wake-up per
message; the owner's wall timer takes what has arrived.

- A topic is tapped once it has a publisher (their QoS decides the tap's): best effort (no
  acknowledgements asked of the graph's publishers) unless latched (every publisher transient
  local: then reliable + transient local, to get the publisher's history).
- `max_rate_hz` > 0: a non-latched tap keeps only the newest message (keep last 1) and is taken
  at most that often: the publisher's delivery to the tap overwrites one sample in a history,
  whatever the topic's rate. 0: every message (keep last `depth`, all taken each time).
- Latched taps: every message, always.
- A tap found empty is looked at less often, up to IDLE_MAX_S apart, until it has a message
  again: most topics of a graph are quiet (/rosout, /parameter_events, /diagnostics at 1 Hz,
  latched ones), and each look costs ~15 µs of the GIL the control loop needs. A quiet topic's
  next message then reaches the viewer up to IDLE_MAX_S late; nothing queued is lost. Not with
  max_rate_hz 0 (every message): a topic back from quiet at more than depth / IDLE_MAX_S
  would overflow its history in that wait.
"""
from __future__ import annotations

import re
import time
from typing import Callable

from gr_common.ros.messages import message_class, profile_from_rclpy, \
    subscription_qos
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

IDLE_FIRST_S = 0.01     # after one empty look; doubled per further empty look
IDLE_MAX_S = 0.25


class Tapped:
    """One tapped topic: its raw subscription, and when it may be taken next."""

    def __init__(self, topic: str, type_name: str, sub, latched: bool):
        self.topic = topic
        self.type_name = type_name
        self.sub = sub
        self.latched = latched
        self.due_s = -1e18
        self.empty = 0            # looks in a row that found nothing


class TopicTaps:
    """Taps on the topics of `owner`'s graph (see the module docstring)."""

    def __init__(self, owner: Node, *, exclude: str = '', max_rate_hz: float = 0.0,
                 depth: int = 200, skip: Callable[[str], bool] = lambda topic: False):
        self.owner = owner
        self.node = Node(f'{owner.get_name()}_taps', context=owner.context,
                         namespace=owner.get_namespace(), start_parameter_services=False,
                         use_global_arguments=False)
        self._exclude = re.compile(exclude) if exclude else None
        self.max_rate_hz = float(max_rate_hz)
        self.depth = int(depth)
        self._skip_topic = skip
        self.taps: dict[str, Tapped] = {}
        self.skipped: set[str] = set()

    def discover(self) -> tuple[list[Tapped], list[Tapped]]:
        """Tap the topics that appeared, drop those gone: (new taps, dropped taps)."""
        new, seen = [], set()
        for topic, types in self.owner.get_topic_names_and_types():
            seen.add(topic)
            if topic in self.taps or topic in self.skipped or self._skip_topic(topic):
                continue
            if self._exclude is not None and self._exclude.search(topic):
                continue
            if len(types) != 1:
                self.skip(topic, f'has several types {types}')
                continue
            tap = self._tap(topic, types[0])
            if tap is not None:
                new.append(tap)
        gone = [self.drop(t) for t in [t for t in self.taps if t not in seen]]
        return new, gone

    def _tap(self, topic: str, type_name: str) -> Tapped | None:
        infos = self.owner.get_publishers_info_by_topic(topic)
        if not infos:
            return None    # tapped once it has a publisher (their QoS decides ours)
        try:
            cls = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            self.skip(topic, f'type {type_name} is not installed ({exc})')
            return None
        qos = subscription_qos([profile_from_rclpy(i.qos_profile) for i in infos], self.depth)
        latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        if not latched:
            # a viewer needs no acknowledgements: no reliable-reader traffic for the graph's
            # publishers (a latched topic needs reliable to get the publisher's history)
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
            if self.max_rate_hz > 0:
                qos.depth = 1      # the newest only: taken at most max_rate_hz
        sub = self.node.create_subscription(cls, topic, _never_called, qos, raw=True)
        tap = Tapped(topic, type_name, sub, latched)
        self.taps[topic] = tap
        return tap

    def skip(self, topic: str, why: str) -> None:
        """Never tap `topic` (logged once); drops its tap if it has one."""
        if topic in self.taps:
            self.drop(topic)
        self.skipped.add(topic)
        self.owner.get_logger().warning(f'not serving {topic}: {why}')

    def drop(self, topic: str) -> Tapped:
        tap = self.taps.pop(topic)
        try:
            self.node.destroy_subscription(tap.sub)
        except InvalidHandle:
            pass
        return tap

    def take(self, tap: Tapped, now_s: float | None = None) -> list[bytes]:
        """What `tap` holds now, oldest first (with max_rate_hz: the newest, if due)."""
        limited = self.max_rate_hz > 0 and not tap.latched
        now_s = time.monotonic() if now_s is None else now_s
        if now_s < tap.due_s:
            return []
        got = []
        sub = tap.sub
        try:
            with sub.handle:
                for _ in range(1 if limited else self.depth):
                    m = sub.handle.take_message(sub.msg_type, True)
                    if m is None:
                        break
                    got.append(m[0])
        except InvalidHandle:
            return []
        if not got:
            if limited or tap.latched:
                # quiet: look again later, less often the longer it stays quiet (module doc)
                tap.empty += 1
                tap.due_s = now_s + min(IDLE_MAX_S, IDLE_FIRST_S * 2 ** min(tap.empty - 1, 10))
            return got
        tap.empty = 0
        if limited:
            # on a schedule of one period: polls at the rate itself (jitter included) keep it;
            # after a pause (no message) the schedule restarts instead of bursting
            period = 1.0 / self.max_rate_hz
            tap.due_s = now_s + period if tap.due_s < -1e17 else \
                max(tap.due_s + period, now_s - 0.5 * period)
        else:
            tap.due_s = now_s
        return got

    def destroy(self) -> None:
        self.node.destroy_node()


def _never_called(_msg) -> None:   # the tap node is never spun
    pass
