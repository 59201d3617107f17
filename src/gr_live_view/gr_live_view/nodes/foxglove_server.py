"""Foxglove WebSocket server node: every topic of the graph, live, for the Foxglove app.

    ros2 run gr_live_view foxglove_server --ros-args -p port:=8765 [-p client_publish:=true]
    gr-bringup sim --foxglove        (this node in a child process: nodes/foxglove_link.py)

What a client sees, as with foxglove_bridge: one channel per topic, the raw ROS 2 CDR bytes
(`cdr`) with a `ros2msg` schema (`pkg/msg/Type`, the `.msg` text and its dependencies); the
server time (Time capability: the node clock, so the sim clock under use_sim_time; as
gr-bringup's child, the time its parent sends); the parameters of the graph's nodes, read and
set through each node's own validation (Parameters capability: in this process directly, in
others through their parameter services); and, only with client_publish, client channels
published into the graph with the default QoS (reliable, volatile, depth 10), as
foxglove_bridge publishes them.

Never in the graph's way:
- messages are taken by a tap node that no executor spins (nodes/topic_taps.py): the graph's
  executor pays no wake-up per message; a thread of this node (no executor wakes for it) takes
  what has arrived every poll_period_s (with max_rate_hz, the newest message of each topic at
  most that often) and hands it to the server (foxglove-sdk), which queues it per client
  (send_queue_messages, oldest dropped: a slow or stalled client loses its own messages);
- as gr-bringup's child (nodes/foxglove_link.py) it subscribes to nothing: the topics and their
  messages arrive on its stdin, taken in the graph's process, where a tap costs the publisher an
  in-process delivery instead of one to another process;
- the server's callbacks (other threads) only enqueue and trigger a guard condition; parameter
  changes and client messages are handled in the executor, client messages are decoded first
  and a malformed one is dropped and counted, never published;
- topics are taken best effort (no acknowledgements asked of the graph's publishers), except
  latched topics (all publishers transient local): reliable + transient local, their last
  message kept and re-sent when a client subscribes.
"""
from __future__ import annotations

import collections
import os
import re
import sys
import threading
import time

import foxglove
from foxglove.websocket import Capability
from gr_common.ros.messages import message_class
from gr_common.ros.params import run_node, SchemaParameters
from gr_live_view.core.live_view import coerce_for, FoxgloveConfig, LinkFrames, \
    ros2msg_schema
from gr_live_view.nodes.foxglove_params import ParameterAnswer, to_foxglove_parameter
from gr_live_view.nodes.link_child import die_with_parent, ParentLink
from gr_live_view.nodes.topic_taps import TopicTaps
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

CLIENT_QOS = QoSProfile(depth=10)    # foxglove_bridge: reliable, volatile, keep last 10
INBOX_MAX = 1000                     # client messages waiting for the executor
FED_MAX = 5000                       # messages from the parent waiting for the executor
REQUEST_TIMEOUT_S = 8.0
RESEND_MIN_S = 0.5                   # latched re-sends per topic at most this often
_STANDALONE = False                  # set by main(): its own process (nice_increment applies)


class _Listener(foxglove.websocket.ServerListener):
    """The server's callbacks (a server thread): enqueue for the node, never touch ROS here."""

    def __init__(self, node: 'FoxgloveServer'):
        self.node = node

    def on_subscribe(self, client, channel) -> None:
        self.node._resend.append(channel.id)

    def on_client_advertise(self, client, channel) -> None:
        self.node._post(('advertise', client.id, channel.id, channel.topic, channel.encoding,
                         channel.schema_name))

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self.node._post(('unadvertise', client.id, client_channel_id))

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        self.node._post(('message', client.id, client_channel_id, bytes(data)))

    def on_get_parameters(self, client, param_names, request_id=None):
        return self.node._request('get', list(param_names))

    def on_set_parameters(self, client, parameters, request_id=None):
        return self.node._request('set', [(p.name, p.get_value()) for p in parameters])


class _Tap:
    """One served topic: its channel, and its raw subscription (topic_taps.Tapped; None for a
    topic the parent feeds)."""

    def __init__(self, topic, type_name, tapped, channel, latched):
        self.topic = topic
        self.type_name = type_name
        self.tapped = tapped
        self.channel = channel
        self.latched = latched
        self.last: bytes | None = None
        self.had_sinks = False
        self.resent_at = -1e9


class FoxgloveServer(Node):
    """Serve the graph over the Foxglove WebSocket protocol (foxglove-sdk)."""

    def __init__(self, **kwargs):
        super().__init__('foxglove_server', **kwargs)
        self.params = SchemaParameters(self, FoxgloveConfig)
        c = self.config = self.params.config
        if _STANDALONE and c.nice_increment:
            os.nice(c.nice_increment)    # the viewer yields the CPU to the control loop
        self._client_topics = re.compile(c.client_topics)
        self._clock_channel = None
        # the tap node: subscriptions no executor waits on (taken by the poll timer)
        self._topic_taps = TopicTaps(
            self, exclude=c.exclude, max_rate_hz=c.max_rate_hz, depth=c.subscription_depth,
            # served from the link's time instead (see below)
            skip=lambda topic: topic == '/clock' and self._clock_channel is not None)
        self._taps: dict[str, _Tap] = {}
        self._by_channel: dict[int, _Tap] = {}
        self._fed: collections.deque = collections.deque()     # frames from the parent
        self._fed_taps: dict[int, _Tap] = {}
        self.fed_dropped = 0
        self._resend: collections.deque = collections.deque()
        self._resend_due: set[int] = set()
        self._inbox: collections.deque = collections.deque()
        self._requests: collections.deque = collections.deque()
        self.started_mono_s = time.monotonic()     # "get all" waits for the graph's discovery
        self._client_pubs: dict[tuple, object] = {}    # (client id, channel id) → (topic, cls)
        self._client_publishers: dict[tuple, object] = {}     # (topic, type) → rclpy publisher
        self._graph_nodes: dict[str, Node] = {}
        self._param_clients: dict[str, object] = {}
        self._rounds = 0
        self.forwarded = 0
        self.client_messages = 0
        self.client_dropped = 0
        self._last_drop_log: dict[str, float] = {}
        self._wake = self.create_guard_condition(self._serve_inbox)
        caps = [Capability.Time, Capability.Parameters]
        if c.client_publish:
            caps.append(Capability.ClientPublish)
        self._ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=f'gr-robot {self.get_namespace()}', host=c.host, port=c.port,
                capabilities=caps, server_listener=_Listener(self),
                supported_encodings=['cdr'] if c.client_publish else None,
                context=self._ctx, message_backlog_size=c.send_queue_messages)
        except Exception as exc:  # noqa: B902 - the SDK's error type: port in use, bad address
            self._topic_taps.destroy()
            raise RuntimeError(f'Foxglove server cannot listen on {c.host}:{c.port}: '
                               f'{exc}') from None
        self.port = self.server.port
        # a child of gr-bringup (nodes/foxglove_link.py)?
        self._link = ParentLink.from_env(self, _STANDALONE)
        self._clock_sent_ns = -1
        if self._link is not None and self._link.sim_clock:
            # the sim time arrives through the link: no /clock subscription, which would make
            # the in-process plant publish /clock on every tick just for the viewer
            name, encoding, data = ros2msg_schema('rosgraph_msgs/msg/Clock')
            self._clock_channel = foxglove.Channel(
                '/clock', message_encoding='cdr', context=self._ctx,
                schema=foxglove.Schema(name=name, encoding=encoding, data=data.encode()))
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        # the taps and channels: discovery (executor) and forwarding (the poll thread)
        self._lock = threading.Lock()
        self._discover()
        self._discovery_timer = self.create_timer(c.discovery_period_s, self._discover,
                                                  clock=wall)
        # forwarding on a thread of its own: an executor wake-up every poll period (wait set
        # of the node's services, timers and parameter clients) cost more than the forwarding
        self._poll_stop = threading.Event()
        self._poller = threading.Thread(target=self._poll_loop, name='foxglove-poll',
                                        daemon=True)
        self._poller.start()
        self.get_logger().info(
            f'Foxglove WebSocket server on ws://{c.host}:{self.port} (client publishing '
            f'{"ON: clients can publish to the graph" if c.client_publish else "off"}, '
            f'{c.send_queue_messages} messages per client queue)')
        if c.host not in ('127.0.0.1', 'localhost', '::1'):
            self.get_logger().warning(
                f'bound to {c.host}: anyone who reaches this port watches the run (no '
                'authentication)' + ('; client publishing is on: they can also drive the robot'
                                     if c.client_publish else ''))

    # -- the graph's nodes (parameters) -------------------------------------------------------
    def attach_nodes(self, nodes) -> None:
        """Serve the parameters of these in-process nodes (a dict or list of rclpy nodes)."""
        for n in (nodes.values() if isinstance(nodes, dict) else nodes):
            if n is not self:
                self._graph_nodes[n.get_fully_qualified_name()] = n
        self._graph_nodes[self.get_fully_qualified_name()] = self

    # -- discovery ----------------------------------------------------------------------------
    def _discover(self) -> None:
        try:
            if self._link is None:     # (a child of gr-bringup: the parent taps the topics)
                with self._lock:
                    new, gone = self._topic_taps.discover()
                    for tapped in new:
                        self._serve(tapped)
                    for tapped in gone:
                        self._unserve(tapped.topic)
            if self._rounds:   # (not in __init__: attach_nodes has not named ours yet)
                for fqn in self.remote_nodes():    # matched before a client asks
                    self.param_client(fqn)
            self._rounds += 1
        except Exception as exc:  # noqa: B902 - discovery must never kill the node
            self.get_logger().error(f'graph discovery failed: {exc!r}',
                                    throttle_duration_sec=5.0)

    def _serve(self, tapped) -> None:
        """A channel for a tapped topic (topic_taps.Tapped)."""
        try:
            name, encoding, data = ros2msg_schema(tapped.type_name)
        except (ValueError, OSError) as exc:
            self._topic_taps.skip(tapped.topic, f'type {tapped.type_name} has no installed '
                                  f'definition ({exc})')
            return
        self._add_channel(tapped.topic, tapped.type_name, tapped, tapped.latched, name,
                          encoding, data)

    def _add_channel(self, topic, type_name, tapped, latched, name, encoding, data) -> _Tap:
        channel = foxglove.Channel(topic, message_encoding='cdr', context=self._ctx,
                                   schema=foxglove.Schema(name=name, encoding=encoding,
                                                          data=data.encode()))
        tap = _Tap(topic, type_name, tapped, channel, latched)
        self._taps[topic] = tap
        self._by_channel[channel.id()] = tap
        self.get_logger().info(f'serving {topic} [{name}]{" (latched)" if latched else ""}')
        return tap

    def _unserve(self, topic: str) -> None:
        tap = self._taps.pop(topic, None)
        if tap is None:
            return
        self._by_channel.pop(tap.channel.id(), None)
        tap.channel.close()
        if tap.tapped is not None and tap.topic in self._topic_taps.taps:
            self._topic_taps.drop(tap.topic)

    # -- topics fed by the parent (a child of gr-bringup) -------------------------------------
    def feed(self, kind: bytes, value) -> None:
        """A frame from the parent (the link's reader thread): queued for the executor; a
        message beyond FED_MAX waiting is dropped (counted), topics never are."""
        if kind == LinkFrames.MESSAGE and len(self._fed) >= FED_MAX:
            self.fed_dropped += 1
            return
        self._fed.append((kind, value))

    def _serve_fed(self) -> None:
        while self._fed:
            kind, value = self._fed.popleft()
            if kind == LinkFrames.MESSAGE:
                tap_id, t_ns, data = value
                tap = self._fed_taps.get(tap_id)
                if tap is None:
                    continue     # a topic this process could not serve
                if tap.latched:
                    tap.last = data
                if tap.channel.has_sinks():
                    tap.channel.log(data, log_time=t_ns)
                    self.forwarded += 1
            elif kind == LinkFrames.ADVERTISE:
                tap_id, doc = value
                self._feed_topic(tap_id, str(doc['topic']), str(doc['type']),
                                 bool(doc['latched']))
            elif kind == LinkFrames.UNADVERTISE:
                tap = self._fed_taps.pop(value, None)
                if tap is not None:
                    self._unserve(tap.topic)

    def _feed_topic(self, tap_id: int, topic: str, type_name: str, latched: bool) -> None:
        if topic in self._taps:
            self._unserve(topic)
        try:
            name, encoding, data = ros2msg_schema(type_name)
        except (ValueError, OSError) as exc:
            self.get_logger().warning(f'not serving {topic}: type {type_name} has no installed '
                                      f'definition ({exc})')
            return
        self._fed_taps[tap_id] = self._add_channel(topic, type_name, None, latched, name,
                                                   encoding, data)

    # -- forwarding ---------------------------------------------------------------------------
    def _poll_loop(self) -> None:
        period = self.config.poll_period_s
        while not self._poll_stop.wait(period):
            try:
                if not self.context.ok():
                    return
                with self._lock:
                    self._poll()
            except Exception:  # noqa: B902 - shutting down under it (the context, the server)
                if self._poll_stop.is_set() or not self.context.ok():
                    return
                raise

    def _poll(self) -> None:
        link = self._link
        now_ns = self.get_clock().now().nanoseconds
        if link is not None:
            if link.time_ns is not None:
                now_ns = link.time_ns
            link.report_counters(self)
        try:
            self.server.broadcast_time(now_ns)
            if self._clock_channel is not None and now_ns != self._clock_sent_ns and \
                    link.time_ns is not None:
                self._clock_sent_ns = now_ns
                if self._clock_channel.has_sinks():
                    self._clock_channel.log(_clock_cdr(now_ns), log_time=now_ns)
            self._serve_fed()
            self._resend_latched(now_ns)
            for tap in list(self._taps.values()):
                if tap.tapped is not None:
                    self._forward(tap, now_ns)
        except Exception as exc:  # noqa: B902 - a viewer problem never reaches the graph
            self.get_logger().error(f'forwarding failed: {exc!r}', throttle_duration_sec=5.0)

    def _resend_latched(self, now_ns: int) -> None:
        """A latched topic's last message again for a client that subscribed. It goes to every
        subscriber of the channel (the SDK addresses no single client), so at most once per
        RESEND_MIN_S per topic: a client re-subscribing in a loop cannot flood the others."""
        while self._resend:
            self._resend_due.add(self._resend.popleft())
        t = time.monotonic()
        for cid in list(self._resend_due):
            tap = self._by_channel.get(cid)
            if tap is None or tap.last is None:
                self._resend_due.discard(cid)
            elif t - tap.resent_at >= RESEND_MIN_S:
                tap.channel.log(tap.last, log_time=now_ns)
                tap.resent_at = t
                self._resend_due.discard(cid)

    def _forward(self, tap: _Tap, now_ns: int) -> None:
        sinks = tap.channel.has_sinks()
        if not sinks and not tap.latched:
            tap.had_sinks = False
            return     # nobody watches: the keep-last history simply overwrites
        fresh = sinks and not tap.had_sinks and not tap.latched
        tap.had_sinks = sinks
        got = self._topic_taps.take(tap.tapped)
        if fresh:
            got = got[-1:]     # a new watcher gets the newest, not the backlog of no one
        if tap.latched and got:
            tap.last = got[-1]
        if sinks:
            for data in got:
                tap.channel.log(data, log_time=now_ns)
            self.forwarded += len(got)

    # -- client channels, parameters (requests from the server's threads) ---------------------
    def _post(self, item) -> None:
        if len(self._inbox) >= INBOX_MAX:
            self.client_dropped += 1
            return
        self._inbox.append(item)
        self._wake.trigger()

    def _request(self, kind: str, payload):
        done = threading.Event()
        box: dict = {}
        self._requests.append((kind, payload, box, done))
        self._wake.trigger()
        if not done.wait(REQUEST_TIMEOUT_S):
            return []
        return box.get('result', [])

    def _serve_inbox(self) -> None:
        while self._requests:
            kind, payload, box, done = self._requests.popleft()
            try:
                local = (self._get_parameters(payload) if kind == 'get'
                         else self._set_parameters(payload))
                ParameterAnswer(self, kind, payload, local, box, done).start()
            except Exception as exc:  # noqa: B902 - a bad request answers nothing
                self.get_logger().warning(f'parameter request failed: {exc!r}',
                                          throttle_duration_sec=2.0)
                done.set()
        while self._inbox:
            item = self._inbox.popleft()
            try:
                getattr(self, f'_client_{item[0]}')(*item[1:])
            except Exception as exc:  # noqa: B902 - garbage from a client is dropped
                self._dropped(item[0], exc)

    def _dropped(self, kind: str, exc: Exception) -> None:
        """Count a dropped client input; log it, at most every 2 s per kind."""
        self.client_dropped += 1
        now = time.monotonic()
        if now - self._last_drop_log.get(kind, -1e9) >= 2.0:
            self._last_drop_log[kind] = now
            self.get_logger().warning(f'client {kind} dropped ({self.client_dropped} client '
                                      f'inputs dropped so far): {exc!r}')

    def _client_advertise(self, client_id, channel_id, topic, encoding, schema_name) -> None:
        if not self.config.client_publish:
            raise PermissionError('client publishing is off')
        if encoding != 'cdr':
            raise ValueError(f'client channel {topic}: encoding must be cdr, got {encoding!r}')
        topic = self.resolve_topic_name(topic)
        if not self._client_topics.fullmatch(topic):
            raise PermissionError(f'{topic} does not match client_topics '
                                  f'{self.config.client_topics!r}')
        cls = message_class(schema_name)
        key = (topic, schema_name)
        if key not in self._client_publishers:
            self._client_publishers[key] = self.create_publisher(cls, topic, CLIENT_QOS)
            self.get_logger().warning(f'a client publishes to {topic} [{schema_name}]')
        self._client_pubs[(client_id, channel_id)] = (self._client_publishers[key], cls)

    def _client_unadvertise(self, client_id, channel_id) -> None:
        # the publisher stays: a reliable message just sent is still delivered to late readers
        self._client_pubs.pop((client_id, channel_id), None)

    def _client_message(self, client_id, channel_id, data: bytes) -> None:
        pub, cls = self._client_pubs[(client_id, channel_id)]   # KeyError: not advertised
        msg = deserialize_message(data, cls)      # malformed CDR raises: dropped, counted
        pub.publish(msg)
        self.client_messages += 1

    def _get_parameters(self, names: list[str]) -> list:
        if not names:
            names = [f'{fqn}.{p}' for fqn, node in self._graph_nodes.items()
                     for p in node.list_parameters([], 0).names]
        out = []
        for full in names:
            fqn, _, pname = full.partition('.')
            node = self._graph_nodes.get(fqn)
            if node is None or not node.has_parameter(pname):
                continue
            try:
                value = node.get_parameter(pname).value
            except Exception:  # noqa: B902 - declared without a value (uninitialized): unset
                value = None
            out.append(to_foxglove_parameter(full, value))
        return out

    def _set_parameters(self, items: list[tuple]) -> list:
        out = []
        for full, value in items:
            fqn, _, pname = full.partition('.')
            node = self._graph_nodes.get(fqn)
            if node is None:
                continue      # another process's node: ParameterAnswer asks its services
            if not node.has_parameter(pname):
                self.get_logger().warning(f'set {full}: no such parameter',
                                          throttle_duration_sec=1.0)
                continue
            current = node.get_parameter(pname).value
            try:
                result = node.set_parameters(
                    [Parameter(pname, value=coerce_for(current, value))])[0]
                ok, reason = result.successful, result.reason
            except Exception as exc:  # noqa: B902 - rclpy's own type/range checks
                ok, reason = False, str(exc)
            if not ok:
                self.get_logger().warning(f'set {full} = {value!r} rejected: {reason}')
            out.append(to_foxglove_parameter(full, node.get_parameter(pname).value))
        return out

    def remote_nodes(self) -> list[str]:
        """Fully qualified names of the graph's nodes in other processes that serve parameters
        (ROS parameter services), when remote_parameters is on."""
        if not self.config.remote_parameters:
            return []
        out = []
        mine = set(self._graph_nodes) | {self.get_fully_qualified_name(),
                                         self._topic_taps.node.get_fully_qualified_name()}
        # by service name, not by the node that hosts it: gr-bringup's link node hosts the
        # parameter services of in-process nodes started without their own (nodes/foxglove_link)
        services = {s for s, _ in self.get_service_names_and_types()}
        for name, ns in self.get_node_names_and_namespaces():
            fqn = f'{ns.rstrip("/")}/{name}'
            if fqn in mine or name.startswith('_') or fqn in out:
                continue
            if f'{fqn}/get_parameters' in services and f'{fqn}/set_parameters' in services:
                out.append(fqn)
        return out

    def param_client(self, fqn: str):
        from rclpy.parameter_client import AsyncParameterClient
        if fqn not in self._param_clients:
            self._param_clients[fqn] = AsyncParameterClient(self, fqn)
        return self._param_clients[fqn]

    # -- shutdown -----------------------------------------------------------------------------
    def destroy_node(self):
        stop = getattr(self, '_poll_stop', None)
        if stop is not None:
            stop.set()
            self._poller.join(timeout=2.0)
        try:
            self.server.stop()
        except Exception:  # noqa: B902 - already stopped
            pass
        for _, _, _, done in list(self._requests):
            done.set()
        if self._link is not None:
            self._link.report_counters(self, force=True)
        try:
            self._topic_taps.destroy()
        finally:
            super().destroy_node()


def _clock_cdr(t_ns: int) -> bytes:
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock as ClockMsg
    msg = ClockMsg()
    msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
    return serialize_message(msg)


def main(args=None) -> int:
    global _STANDALONE
    _STANDALONE = True
    if not die_with_parent():
        return 0
    return run_node(FoxgloveServer, args, 'foxglove_server', config_errors=(RuntimeError,))


if __name__ == '__main__':
    sys.exit(main())
