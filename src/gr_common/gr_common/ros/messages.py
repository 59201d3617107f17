"""ROS message types and QoS between rclpy and plain data: a type name's class, a graph
offer's profile as the dict rosbag2 stores (core/qos_profiles.py), and the QoS that receives
from or replays a set of offers. Shared by the recorder, the replay and the live view's taps."""
from __future__ import annotations

import functools
import importlib

from gr_common.core import msgdefs
from gr_common.core import qos_profiles as qos
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


@functools.lru_cache(maxsize=None)
def message_class(type_name: str):
    """'geometry_msgs/msg/PoseStamped' → the Python class; ImportError/AttributeError if absent."""
    pkg, name = msgdefs.split_type(type_name)
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def _duration_ns(d) -> int:
    ns = int(d.nanoseconds)
    return qos.INFINITE_NS if ns <= 0 or ns >= qos.INFINITE_NS else ns


def profile_from_rclpy(p: QoSProfile) -> dict:
    """rclpy QoSProfile (as the graph reports it) → rosbag2's v9 profile dict.

    Zero durations (unset) are stored as infinite, as rmw reports them to rosbag2.
    """
    return qos.profile(history=p.history.short_key, depth=p.depth if p.history.short_key ==
                       'keep_last' else 0,
                       reliability=p.reliability.short_key, durability=p.durability.short_key,
                       deadline_ns=_duration_ns(p.deadline), lifespan_ns=_duration_ns(p.lifespan),
                       liveliness=p.liveliness.short_key,
                       liveliness_lease_duration_ns=_duration_ns(p.liveliness_lease_duration),
                       avoid_ros_namespace_conventions=p.avoid_ros_namespace_conventions)


def subscription_qos(offers: list[dict], depth: int) -> QoSProfile:
    """QoS that receives from every offer: reliable only if all offer reliable; transient local
    only if all offer it (so a latched spacetime is captured)."""
    reliable = bool(offers) and all(o['reliability'] == 'reliable' for o in offers)
    latched = bool(offers) and all(o['durability'] == 'transient_local' for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


def playback_qos(offers: list[dict]) -> QoSProfile:
    """The rclpy QoS a replay publisher offers for recorded offers (rosbag2 adaptation)."""
    p = qos.playback_profile(offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p['depth'],
                      reliability=ReliabilityPolicy.BEST_EFFORT
                      if p['reliability'] == 'best_effort' else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL
                      if p['durability'] == 'transient_local' else DurabilityPolicy.VOLATILE)
