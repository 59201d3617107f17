"""Prints every TwistStamped received on `cmd_vel` as one JSON line on stdout."""
import json
import time

from geometry_msgs.msg import TwistStamped
from nodes.spin import spin_until_shutdown
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy


class TwistListener(Node):

    def __init__(self):
        super().__init__('twist_listener')
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = self.create_subscription(TwistStamped, 'cmd_vel', self.on_twist, qos)

    def on_twist(self, msg):
        print(json.dumps({
            'linear_x': msg.twist.linear.x, 'angular_z': msg.twist.angular.z,
            'frame_id': msg.header.frame_id, 'sec': msg.header.stamp.sec,
            'nanosec': msg.header.stamp.nanosec, 'received_wall_s': time.time(),
        }), flush=True)


def main(args=None):
    rclpy.init(args=args)
    node = TwistListener()
    spin_until_shutdown(node)


if __name__ == '__main__':
    main()
