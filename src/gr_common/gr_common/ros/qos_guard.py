"""Safety inputs that obey every publisher, and QoS mismatches that cannot go unnoticed.

`EstopInput(node, on_estop)` is the e-stop subscription every node that can move the robot
uses (the controller; a vehicle link). It is three subscriptions on one topic:

    latched half   reliable + transient_local, depth 1   sees a latched `true` published before
                                                          this node started (late joiner stops)
    any half       best_effort + volatile, depth 10      matches every publisher: reliable or
                                                          best effort, volatile or latched
    repair half    reliable + volatile, depth 10         a reliable publisher's lost or early
                                                          sample is resent to it (below)

The repair half is there for the operator's one-shot command. `ros2 topic pub --once -w 1`
publishes as soon as its writer has matched this node's reader, which can be a millisecond
before this node has matched the writer. The sample then reaches a reader that does not yet
know its writer, and is dropped. A best-effort reader has lost it for good. A reliable reader
asks for it again once it has matched the writer (its first ACKNACK), if the writer still
lives (`--keep-alive`, 0.1 s by default).

So `ros2 topic pub --once -w 1 /gr/estop std_msgs/msg/Bool "{data: true}"` (reliable, volatile),
the same with `--qos-reliability best_effort`, rqt, Foxglove's publish panel, a teleop node and
a latched `--qos-durability transient_local` publisher all reach the node. A reliable publisher
reaches two halves and a latched one all three, so `on_estop(engaged: bool)` may be called up
to three times for one message: it must be idempotent (a latch is). `ready()` tells a node
when it may start moving (not before a latched publisher visible on the graph delivered its
history). The latched half is incompatible with every volatile publisher by design; it is
created without rclpy's default QoS-event handler (no WARN in this node), and `QosWatch` does
not count it as a fault because another subscription of the three matches. (The volatile
publisher's own process still logs rclpy's WARN 'New subscription discovered ... incompatible
QoS ... DURABILITY' for the latched half: expected; its message reaches the other halves.)

`QosWatch(node)` (installed on every node by `run_node` and by `gr-bringup`, see `watch_qos`)
checks, once per `period_s` of wall time, every subscription and publisher of its node against
the graph's endpoints on the same topic (`rclpy.qos.qos_check_compatible`). A peer endpoint
none of the node's endpoints on that topic can talk to is a mismatch: one ERROR line naming the
topic, both endpoints, the policy and the fix, and a `<node> qos` status at level ERROR on
`/diagnostics` for as long as it lasts (OK again, and an INFO line, once it is resolved). The
full check (graph queries per endpoint: a millisecond or more per node, under the GIL of the
graph's process) runs when the count of publishers or subscriptions on one of the node's topics
changed since the last one, while a mismatch is active or pending, and every FULL_CHECK_EVERY
periods anyway (an endpoint replaced by one of another QoS between two checks).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, qos_check_compatible, QoSCompatibility
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

ESTOP_LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                               reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
ESTOP_ANY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.BEST_EFFORT,
                           durability=DurabilityPolicy.VOLATILE)
ESTOP_REPAIR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
# rcl's own topics: their QoS is rcl's, not ours to report
IGNORED_TOPICS = ('/rosout', '/parameter_events')
FULL_CHECK_EVERY = 10    # periods between two full checks of an unchanged graph


class EstopInput:
    """The e-stop's three subscriptions on `topic` (relative names resolve in the node's
    namespace; see the module docstring).

    `on_estop(engaged)` runs on the node's executor for every message of every publisher; a
    reliable publisher's message arrives on two of them, a latched one's on all three.
    Exceptions in it are caught, counted in `errors` and logged (throttled), never raised into
    the executor.
    """

    # discovery time granted to a latched publisher before motion. It must outlast Fast DDS's
    # participant announcement period (3 s): when a new participant's first announcements are
    # missed, the next periodic one is what discovers it. 0.5 s and then 1.5 s each let a late
    # controller drive past a standing e-stop (CI, quiet machine: not discovered in 1.5 s),
    # and 3.5 s once (a full test suite at load 5: the latched true arrived 3.6 s after the
    # controller started, 0.1 s after its first motion command).
    SETTLE_S = 4.5
    MAX_HOLD_S = 6.0     # longest hold for a visible latched publisher's history

    def __init__(self, node, on_estop: Callable[[bool], None], topic: str = 'estop',
                 callback_group=None, settle_s: float | None = None,
                 max_hold_s: float | None = None):
        self.settle_s = self.SETTLE_S if settle_s is None else float(settle_s)
        # (never shorter than the settle hold; default MAX_HOLD_S)
        self.max_hold_s = max(self.MAX_HOLD_S if max_hold_s is None else float(max_hold_s),
                              self.settle_s)
        self._node = node
        self._on_estop = on_estop
        self.errors = 0
        self.received = 0
        self.latched_received = 0
        self._clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._t0_ns = self._clock.now().nanoseconds
        self._ready = False

        def subscribe(callback, qos):
            # no rclpy default QoS-event handler: QosWatch reports what no half matches
            return node.create_subscription(
                Bool, topic, callback, qos, callback_group=callback_group,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self.latched = subscribe(self._on_latched, ESTOP_LATCHED_QOS)
        self.any = subscribe(self._on, ESTOP_ANY_QOS)
        self.repair = subscribe(self._on, ESTOP_REPAIR_QOS)

    @property
    def topic_name(self) -> str:
        return self.any.topic_name

    def ready(self) -> bool:
        """May the node start moving? Not while a latched e-stop could still be on its way.

        False for `settle_s` (steady time; default SETTLE_S) after construction, then as long
        as a transient_local publisher is visible on the graph but its history has not reached
        the latched half (at most `max_hold_s`, default MAX_HOLD_S, after construction).
        Once True, it stays True.
        A node that moves the robot calls it before its first motion command and holds
        (commands nothing, or zero) while it is False: a latched `true` published before the
        node started then stops it before it ever moves.
        """
        if self._ready:
            return True
        age_s = (self._clock.now().nanoseconds - self._t0_ns) * 1e-9
        if age_s < self.settle_s:
            return False
        if age_s < self.max_hold_s and not self.latched_received:
            try:
                infos = self._node.get_publishers_info_by_topic(self.latched.topic_name)
            except Exception:  # noqa: B902 - shutting down
                return False
            if any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                   for i in infos):
                return False
        self._ready = True
        return True

    def _on_latched(self, msg: Bool) -> None:
        self.latched_received += 1
        self._on(msg)

    def _on(self, msg: Bool) -> None:
        self.received += 1
        try:
            self._on_estop(bool(msg.data))
        except Exception as exc:  # noqa: B902 - never raise from a callback
            self.errors += 1
            self._node.get_logger().error(f'e-stop handling failed: {exc!r}',
                                          throttle_duration_sec=1.0)


@dataclass(frozen=True)
class Mismatch:
    """One peer endpoint that none of this node's endpoints on `topic` can talk to."""

    topic: str
    kind: str          # 'subscription' (ours; the peer publishes) | 'publisher' (ours)
    peer: str          # the peer node's full name
    policy: str        # RELIABILITY | DURABILITY | DEADLINE | LIVELINESS | ...
    reason: str        # rmw's words
    offered: str       # the publisher's QoS, short
    requested: str     # the subscription's QoS, short

    @property
    def key(self) -> tuple:
        return (self.topic, self.kind, self.peer, self.policy)

    def describe(self, node_name: str) -> str:
        pub, sub = (self.peer, node_name) if self.kind == 'subscription' else \
            (node_name, self.peer)
        return (f'QoS mismatch on {self.topic}: publisher {pub} offers {self.offered}, '
                f'subscription {sub} requests {self.requested}; incompatible {self.policy}, '
                f'no messages flow. Fix: {fix_for(self.policy, self.topic)}')


def policy_of(reason: str) -> str:
    r = reason.lower()
    for word, policy in (('reliab', 'RELIABILITY'), ('best effort', 'RELIABILITY'),
                         ('durab', 'DURABILITY'), ('volatile', 'DURABILITY'),
                         ('transient', 'DURABILITY'), ('deadline', 'DEADLINE'),
                         ('lease', 'LIVELINESS'), ('liveliness', 'LIVELINESS')):
        if word in r:
            return policy
    return 'QOS'


def fix_for(policy: str, topic: str) -> str:
    if policy == 'RELIABILITY':
        return ('publish reliable (ros2 topic pub: drop --qos-reliability best_effort), or '
                'subscribe best_effort')
    if policy == 'DURABILITY':
        return ('publish transient_local (ros2 topic pub --qos-durability transient_local), or '
                'subscribe volatile')
    if policy == 'DEADLINE':
        hint = ' (controller: -p use_qos_deadline:=false)' if topic.endswith('state/odom') \
            else ''
        return ('offer a deadline at least as short on the publisher, or request none on the '
                f'subscription{hint}')
    if policy == 'LIVELINESS':
        return 'match the liveliness kind and lease duration of both sides'
    return 'make the publisher offer at least what the subscription requests'


def short_qos(q) -> str:
    parts = [q.reliability.short_key, q.durability.short_key]
    ns = int(q.deadline.nanoseconds)
    if 0 < ns < (1 << 62):
        parts.append(f'deadline {ns * 1e-9:g} s')
    return '+'.join(parts)


UNKNOWN_PEER = '(unknown node)'
UNKNOWN_PEER_CHECKS = 3   # checks an unnamed peer's mismatch must persist before it is reported


def _full_name(info) -> str:
    if info.node_name == '_NODE_NAME_UNKNOWN_':
        # rmw knows the endpoint before its node's name (discovery still under way, or a
        # non-ROS DDS participant): one placeholder, so a named report replaces it later
        return UNKNOWN_PEER
    ns = info.node_namespace.rstrip('/')
    return f'{ns}/{info.node_name}'


def node_topics(node) -> list[tuple[str, str]]:
    """Sorted (kind, topic) of the node's endpoints, kind 'subscription' or 'publisher'."""
    topics: set[tuple[str, str]] = set()
    for kind, ents in (('subscription', node.subscriptions), ('publisher', node.publishers)):
        for ent in list(ents):
            try:
                topics.add((kind, ent.topic_name))
            except Exception:  # noqa: B902 - destroyed meanwhile
                continue
    return sorted(topics)


def find_mismatches(node) -> list[Mismatch]:
    """Every peer endpoint on this node's topics that none of its endpoints there matches.

    Both sides' profiles are the graph's (as DDS uses them: an unset duration reads infinite),
    not the profile the node asked for (where an unset duration is 0).
    """
    me = node.get_fully_qualified_name()
    out: list[Mismatch] = []
    for kind, topic in node_topics(node):
        if topic in IGNORED_TOPICS:
            continue
        if kind == 'subscription':
            mine = node.get_subscriptions_info_by_topic(topic)
            peers = node.get_publishers_info_by_topic(topic)
        else:
            mine = node.get_publishers_info_by_topic(topic)
            peers = node.get_subscriptions_info_by_topic(topic)
        profiles = [i.qos_profile for i in mine if _full_name(i) == me]
        by_peer: dict[str, list] = {}
        for info in peers:
            name = _full_name(info)
            if name != me:
                by_peer.setdefault(name, []).append(info.qos_profile)
        for peer, theirs in by_peer.items():
            first = None
            matched = False
            for a in profiles:
                for b in theirs:
                    pub, sub = (b, a) if kind == 'subscription' else (a, b)
                    compat, reason = qos_check_compatible(pub, sub)
                    if compat != QoSCompatibility.ERROR:
                        matched = True
                        break
                    if first is None:
                        first = (pub, sub, reason)
                if matched:
                    break
            if not matched and first is not None:
                pub, sub, reason = first
                out.append(Mismatch(topic, kind, peer, policy_of(reason), reason.strip(),
                                    short_qos(pub), short_qos(sub)))
    return out


class QosWatch:
    """Periodic QoS check of one node's endpoints (see the module docstring)."""

    def __init__(self, node, period_s: float = 1.0, diagnostics: bool = True):
        self._node = node
        self.active: dict[tuple, Mismatch] = {}
        self.reported = 0
        self.checks = 0
        self.skipped = 0     # periods whose graph counts had not changed (no full check)
        self._signature: tuple | None = None
        self._since_full = 0
        self._unnamed: dict[tuple, int] = {}   # key → consecutive checks with an unnamed peer
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10) \
            if diagnostics else None
        self._timer = node.create_timer(period_s, self.check,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _graph_signature(self) -> tuple | None:
        """(kind, topic, publishers, subscriptions) of every topic of the node: cheap counts
        from the graph cache, no endpoint info."""
        node = self._node
        try:
            return tuple((k, t, node.count_publishers(t), node.count_subscribers(t))
                         for k, t in node_topics(node))
        except Exception:  # noqa: B902 - the graph query raced a shutdown: check in full
            return None

    def check(self) -> list[Mismatch]:
        node = self._node
        sig = self._graph_signature()
        if sig is not None and sig == self._signature and not self.active and \
                not self._unnamed and self._since_full < FULL_CHECK_EVERY - 1:
            self._since_full += 1
            self.skipped += 1
            self._publish(node.get_fully_qualified_name())
            return []
        self._signature, self._since_full = sig, 0
        try:
            found = find_mismatches(node)
        except Exception as exc:  # noqa: B902 - graph queries race a shutdown
            node.get_logger().debug(f'QoS check failed: {exc!r}')
            return list(self.active.values())
        self.checks += 1
        me = node.get_fully_qualified_name()
        now = {m.key: m for m in found}
        # a peer whose node name discovery has not delivered yet is usually named by the next
        # check: report it only once it persisted UNKNOWN_PEER_CHECKS checks unnamed
        self._unnamed = {k: self._unnamed.get(k, 0) + 1 for k, m in now.items()
                         if m.peer == UNKNOWN_PEER}
        now = {k: m for k, m in now.items()
               if m.peer != UNKNOWN_PEER or self._unnamed[k] >= UNKNOWN_PEER_CHECKS}
        for key, m in now.items():
            if key not in self.active:
                self.reported += 1
                node.get_logger().error(m.describe(me))
        for key, m in self.active.items():
            if key not in now:
                node.get_logger().info(f'QoS mismatch on {m.topic} with {m.peer} resolved')
        self.active = now
        self._publish(me)
        return found

    def _publish(self, me: str) -> None:
        if self._pub is None:
            return
        st = DiagnosticStatus(name=f'{me.lstrip("/")} qos', hardware_id=me)
        if self.active:
            st.level = DiagnosticStatus.ERROR
            st.message = '; '.join(m.describe(me) for m in self.active.values())
        else:
            st.level = DiagnosticStatus.OK
            st.message = 'every peer endpoint matched'
        st.values = [KeyValue(key='mismatches', value=str(len(self.active)))] + [
            KeyValue(key=f'{m.topic} {m.policy}', value=f'{m.kind} vs {m.peer}: {m.reason}')
            for m in self.active.values()]
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [st]
        try:
            self._pub.publish(msg)
        except Exception:  # noqa: B902 - context shut down meanwhile
            pass


def watch_qos(node, period_s: float = 1.0) -> QosWatch:
    """Install one QosWatch on `node` (idempotent: a node that made its own keeps it)."""
    existing = getattr(node, 'qos_watch', None)
    if isinstance(existing, QosWatch):
        return existing
    watch = QosWatch(node, period_s)
    try:
        node.qos_watch = watch
    except AttributeError:
        pass
    return watch
