"""A publisher or subscription with a chosen QoS in its own process (a tool, a driver).

    python -m nodes.qos_peer pub|sub MODULE/TYPE TOPIC RELIABILITY DURABILITY [DEADLINE_S]

e.g. `sub geometry_msgs/TwistStamped /gr/cmd_vel reliable transient_local`. A publisher sends a
default message at 20 Hz. Prints `ready` once created; SIGINT: exit 0.
"""
import importlib
import sys

from nodes.spin import spin_until_shutdown
import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


def main() -> int:
    role, type_name, topic, reliability, durability = sys.argv[1:6]
    pkg, name = type_name.split('/')
    cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE
                     if reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL
                     if durability == 'transient_local' else DurabilityPolicy.VOLATILE)
    if len(sys.argv) > 6:
        qos.deadline = Duration(seconds=float(sys.argv[6]))
    rclpy.init()
    node = rclpy.create_node(f'qos_peer_{role}')
    if role == 'pub':
        pub = node.create_publisher(cls, topic, qos)
        node.create_timer(0.05, lambda: pub.publish(cls()))
    else:
        node.create_subscription(cls, topic, lambda _m: None, qos)
    print('ready', flush=True)
    return spin_until_shutdown(node)


if __name__ == '__main__':
    sys.exit(main())
