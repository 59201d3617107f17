"""Recorder node: every selected topic, raw CDR, into a rosbag2 (Jazzy) MCAP bag.

`ros2 run gr_recording recorder --ros-args -p output_dir:=runs -p topics:=[...]`, or
in-process: `Recorder(context=ctx, parameter_overrides=[Parameter('output_dir', value=...)])`.

Callbacks only enqueue `(topic, bytes, log_ns, publish_ns)`, and each callback also takes what
else is already waiting in its subscription (up to DRAIN_MAX): the executor's per-message cost
(wait set, task, coroutine) is paid once per burst, not once per message, so under load the
recorder keeps up with a subscriber that only counts. One writer thread owns the
`BagWriter` (register topics, write, flush every flush_period_s, split, close). The graph is polled
every discovery_period_s for new topics and late-joining publishers.
"""
from __future__ import annotations

import collections
from datetime import datetime
import functools
import json
from pathlib import Path
import re
import sys
import threading
import time

from gr_common.ros.messages import message_class, profile_from_rclpy, subscription_qos
from gr_common.ros.params import run_node
from gr_recording.core.bag.cdr import parse_string_message
from gr_recording.core.bag.config import DESCRIPTIONS, RecorderConfig
from gr_recording.core.bag.errors import BagError
from gr_recording.core.bag.recovery import find_unfinished, recover_bag
from gr_recording.core.bag.writer import bag_path, BagWriter, WriterOptions
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy

_PARAM_TYPES = {str: ParameterType.PARAMETER_STRING, bool: ParameterType.PARAMETER_BOOL,
                int: ParameterType.PARAMETER_INTEGER, float: ParameterType.PARAMETER_DOUBLE}
SPACETIME_TYPE = 'std_msgs/msg/String'
BATCH_PERIOD_S = 0.01   # writer thread wake-up period
DRAIN_MAX = 256         # messages a callback takes beyond the one it was given


class Recorder(Node):
    """Record raw CDR of the selected topics into `<output_dir>/<bag_name>/`."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.config = RecorderConfig.from_mapping(self._declare_parameters())
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        out_dir = Path(self.config.output_dir)
        self.recovered = []
        for unfinished in find_unfinished(out_dir):
            try:
                report = recover_bag(unfinished, self.config.compression)
                self.recovered.append(report)
                self.get_logger().warn(f'recovered unfinished bag {unfinished}: '
                                       f'{report.message_count} messages')
            except Exception as exc:  # a bag we cannot recover must not stop a new recording
                self.get_logger().error(f'could not recover {unfinished}: {exc}')
        name = self.config.bag_name or self._default_name(out_dir)
        self.bag_dir = bag_path(out_dir, name)
        c = self.config
        self._writer = BagWriter(self.bag_dir, WriterOptions(
            compression=c.compression, chunk_size=c.chunk_size_bytes,
            max_bag_size_bytes=c.max_bag_size_bytes,
            max_bag_duration_ns=int(c.max_bag_duration_s * 1e9)),
            custom_data={'gr_robot.recorder': 'gr_recording.nodes.recorder'})
        self._queue: collections.deque = collections.deque()   # append/popleft are atomic
        self._subs: dict[str, object] = {}
        self._offers: dict[str, list[dict]] = {}
        self._reliable: dict[str, bool] = {}
        self._skipped: set[str] = set()
        self.received = 0
        self.drained = 0     # of received: taken by a callback beyond its own message
        self.written = 0
        self.dropped = 0
        self.write_errors = 0
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._writer_loop, name='bag-writer', daemon=True)
        self._thread.start()
        self._discover()
        self._timer = self.create_timer(c.discovery_period_s, self._discover)
        self.get_logger().info(f'recording to {self.bag_dir} ({c.compression}, flush every '
                               f'{c.flush_period_s} s)')

    # -- parameters ---------------------------------------------------------------------------
    def _declare_parameters(self) -> dict:
        values = {}
        defaults = RecorderConfig()
        for name, (description, bounds) in DESCRIPTIONS.items():
            default = getattr(defaults, name)
            d = ParameterDescriptor(description=description, read_only=True)
            if name == 'topics':
                d.type = ParameterType.PARAMETER_STRING_ARRAY
                value = self.declare_parameter(name, Parameter.Type.STRING_ARRAY, d).value
                values[name] = tuple(value) if value else ()
                continue
            d.type = _PARAM_TYPES[type(default)]
            if bounds is not None and isinstance(default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                             to_value=float(bounds[1]))]
            elif bounds is not None and isinstance(default, int):
                d.integer_range = [IntegerRange(from_value=int(bounds[0]),
                                                to_value=int(bounds[1]))]
            values[name] = self.declare_parameter(name, default, d).value
        return values

    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name in DESCRIPTIONS:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} cannot change while recording')
        for p in params:
            if p.name == 'use_sim_time':   # log times follow the clock the node now uses
                self._sim_time = bool(p.value)
        return SetParametersResult(successful=True)

    @staticmethod
    def _default_name(out_dir: Path) -> str:
        base = datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        name, i = base, 1
        while (out_dir / name).exists():
            name, i = f'{base}_{i}', i + 1
        return name

    # -- discovery ----------------------------------------------------------------------------
    def _selected(self, topic: str, types: list[str]) -> bool:
        if self.config.selects(topic, self.get_namespace()):
            return True
        # the active spacetime is always kept: it is what the run is compared with
        return topic.rsplit('/', 1)[-1] == 'spacetime' and SPACETIME_TYPE in types and \
            not (self.config.exclude and re.search(self.config.exclude, topic))

    def _discover(self) -> None:
        try:
            for topic, types in self.get_topic_names_and_types():
                if topic in self._skipped or not self._selected(topic, types):
                    continue
                if topic in self._subs:
                    self._check_publishers(topic)
                elif len(types) != 1:
                    self._skip(topic, f'has several types {types}')
                else:
                    self._subscribe(topic, types[0])
        except Exception as exc:  # discovery must never kill the recorder
            self.get_logger().error(f'graph discovery failed: {exc!r}',
                                    throttle_duration_sec=5.0)

    def _skip(self, topic: str, why: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warn(f'not recording {topic}: {why}')

    def _offers_of(self, topic: str) -> tuple[list[dict], str]:
        infos = self.get_publishers_info_by_topic(topic)
        offers = [profile_from_rclpy(i.qos_profile) for i in infos]
        hashes = {str(i.topic_type_hash) for i in infos}
        graph_hash = hashes.pop() if len(hashes) == 1 else ''
        return offers, graph_hash if graph_hash.startswith('RIHS01_') and \
            graph_hash != 'RIHS01_' + '0' * 64 else ''

    def _subscribe(self, topic: str, type_name: str) -> None:
        offers, graph_hash = self._offers_of(topic)
        if not offers:
            return  # unpublished topic: picked up once a publisher appears
        try:
            cls = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            self._skip(topic, f'type {type_name} is not installed ({exc})')
            return
        self._queue.append(('topic', topic, type_name, offers, graph_hash or None))
        self._create_sub(topic, cls, offers)
        self._offers[topic] = offers
        self.get_logger().info(f'recording {topic} [{type_name}]')

    def _create_sub(self, topic: str, cls, offers: list[dict]) -> None:
        q = subscription_qos(offers, self.config.subscription_depth)
        self._reliable[topic] = q.reliability == ReliabilityPolicy.RELIABLE
        self._subs[topic] = self.create_subscription(
            cls, topic, functools.partial(self._on_message, topic), q, raw=True)

    def _check_publishers(self, topic: str) -> None:
        """A late publisher that offers best effort cannot reach a reliable subscription:
        resubscribe best effort so it is recorded too."""
        if not self._reliable.get(topic):
            return
        offers, _ = self._offers_of(topic)
        if any(o['reliability'] == 'best_effort' for o in offers):
            old = self._subs[topic]
            self._create_sub(topic, old.msg_type, offers)
            self.destroy_subscription(old)
            self.get_logger().info(f'{topic}: a best-effort publisher joined; resubscribed')

    # -- messages -----------------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes, info) -> None:
        self._enqueue(topic, data, info)
        sub = self._subs.get(topic)
        if sub is None:
            return
        # The executor runs this callback exclusively (the node's default, mutually exclusive
        # callback group), so no other take on this subscription interleaves: order is kept.
        try:
            with sub.handle:
                for _ in range(DRAIN_MAX):
                    got = sub.handle.take_message(sub.msg_type, True)
                    if got is None:
                        break
                    self.drained += 1
                    self._enqueue(topic, got[0], got[1])
        except InvalidHandle:      # resubscribed meanwhile: the new subscription takes over
            pass

    def _enqueue(self, topic: str, data: bytes, info) -> None:
        self.received += 1
        if self._sim_time:
            log_ns = self.get_clock().now().nanoseconds
        else:
            log_ns = info['received_timestamp']
        if len(self._queue) >= self.config.queue_limit:
            self.dropped += 1
            self.get_logger().warn(f'writer queue full: dropped {self.dropped} messages',
                                   throttle_duration_sec=2.0)
            return
        self._queue.append(('msg', topic, data, log_ns, info['source_timestamp']))

    def _writer_loop(self) -> None:
        """Drain the queue in batches (one GIL hand-off per batch, not per message), flush every
        flush_period_s, and on stop write everything still queued."""
        period = self.config.flush_period_s
        next_flush = time.monotonic() + period
        w = self._writer
        dq = self._queue
        while True:
            stopping = self._stop.is_set()
            for _ in range(len(dq)):      # bounded: a flush is never starved
                self._handle(w, dq.popleft())
            now = time.monotonic()
            if now >= next_flush:
                try:
                    w.flush(fsync=self.config.fsync)
                except Exception as exc:
                    self.write_errors += 1
                    print(f'recorder: flush failed: {exc!r}', file=sys.stderr)
                next_flush = now + period
            if stopping and not dq:
                return
            time.sleep(BATCH_PERIOD_S)

    def _handle(self, w: BagWriter, item) -> None:
        try:
            if item[0] == 'msg':
                _, topic, data, log_ns, pub_ns = item
                w.write(topic, data, log_ns, pub_ns)
                self.written += 1
                if topic.endswith('/spacetime'):
                    self._note_spacetime(w, topic, data)
            else:
                _, topic, type_name, offers, graph_hash = item
                w.add_topic(topic, type_name, offers, graph_hash)
        except Exception as exc:  # a bad message or a full disk: count, never kill the thread
            self.write_errors += 1
            if self.write_errors <= 5 or self.write_errors % 1000 == 0:
                print(f'recorder: write failed ({self.write_errors}): {exc!r}', file=sys.stderr)

    @staticmethod
    def _note_spacetime(w: BagWriter, topic: str, data: bytes) -> None:
        if w.topics[topic].type != SPACETIME_TYPE:
            return
        try:
            doc = json.loads(parse_string_message(data))
        except ValueError:
            return
        if isinstance(doc, dict):
            for key in ('name', 'content_hash', 'hash'):
                if isinstance(doc.get(key), str):
                    w.custom_data[f'gr_robot.spacetime_{key}'] = doc[key]

    # -- shutdown -----------------------------------------------------------------------------
    def close(self) -> dict | None:
        """Stop the writer thread, write what is queued, close the bag (metadata.yaml)."""
        if self._closed:
            return None
        self._closed = True
        self._drain_subscriptions()
        self._stop.set()
        self._thread.join(timeout=30.0)
        meta = self._writer.close()
        self.get_logger().info(f'closed {self.bag_dir}: {self.received} messages received, '
                               f'{self.written} written, '
                               f'{self.dropped} dropped, {self.write_errors} write errors')
        return meta

    def _drain_subscriptions(self) -> None:
        """Take what DDS already delivered but the executor had not handed over yet, so every
        message received before the stop signal reaches the bag."""
        for topic, sub in list(self._subs.items()):
            try:
                with sub.handle:
                    for _ in range(min(self.config.queue_limit, 100_000)):
                        got = sub.handle.take_message(sub.msg_type, True)
                        if got is None:
                            break
                        self._enqueue(topic, got[0], got[1])
            except Exception:  # noqa: B902 - destroyed or shut down meanwhile: nothing to take
                continue

    def destroy_node(self):
        try:
            self.close()
        finally:
            super().destroy_node()


def main(args=None) -> int:
    return run_node(Recorder, args, 'recorder', config_errors=(BagError,))


if __name__ == '__main__':
    sys.exit(main())
