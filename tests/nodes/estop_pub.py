"""An operator tool in its own process: publishes std_msgs/Bool on an e-stop topic, as
`ros2 topic pub` would, with one of its QoS choices.

    python -m nodes.estop_pub KIND TOPIC        KIND: reliable | best_effort | latched

reliable = `ros2 topic pub` default (reliable, volatile, depth 10); best_effort = with
`--qos-reliability best_effort`; latched = with `--qos-durability transient_local` (reliable,
depth 1). Once a subscription matched (`-w 1`), and 1 s later (so the reader has matched
this writer too), it prints `ready`. Each stdin line `true` or
`false` is published; right before the publish it prints `sent <value> <time_ns>` (CLOCK_REALTIME,
the clock the controller stamps cmd_vel with). stdin closed or SIGINT: exit 0.
"""
import sys
import threading
import time

from nodes.spin import spin_until_shutdown
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

PROFILES = {
    'reliable': QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE),
    'best_effort': QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE),
    'latched': QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL),
}


def main() -> int:
    kind, topic = sys.argv[1], sys.argv[2]
    wait_matched = '--no-wait' not in sys.argv
    rclpy.init()
    node = rclpy.create_node(f'estop_pub_{kind}')
    pub = node.create_publisher(Bool, topic, PROFILES[kind])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    done = threading.Event()

    def read_stdin():
        for line in sys.stdin:
            word = line.strip()
            if word in ('true', 'false'):
                value = word == 'true'
                print(f'sent {word} {time.time_ns()}', flush=True)
                pub.publish(Bool(data=value))
        done.set()

    def run():
        while wait_matched and pub.get_subscription_count() < 1:
            executor.spin_once(timeout_sec=0.05)
        # the writer has matched; give the reader time to match the writer too, or a single
        # best-effort message can be dropped by a reader that does not know this writer yet
        t_end = time.monotonic() + (1.0 if wait_matched else 0.0)
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
        print('ready', flush=True)
        threading.Thread(target=read_stdin, daemon=True).start()
        while not done.is_set():
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.3)   # let the last message go out, as ros2 topic pub --once does

    return spin_until_shutdown(node, run)


if __name__ == '__main__':
    sys.exit(main())
