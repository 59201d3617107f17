"""Publishes a fixed TwistStamped on `cmd_vel` at 20 Hz, stamped with now()."""
from geometry_msgs.msg import TwistStamped
from nodes.spin import spin_until_shutdown
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy


class TwistTalker(Node):

    def __init__(self):
        super().__init__('twist_talker')
        self.declare_parameter('linear_x_mps', 0.25)
        self.declare_parameter('angular_z_radps', -1.5)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(TwistStamped, 'cmd_vel', qos)
        self.timer = self.create_timer(0.05, self.tick)

    def tick(self):
        msg = TwistStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'base_link'
        msg.twist.linear.x = self.get_parameter('linear_x_mps').value
        msg.twist.angular.z = self.get_parameter('angular_z_radps').value
        self.pub.publish(msg)


def main(args=None):
    rclpy.init(args=args)
    node = TwistTalker()
    spin_until_shutdown(node)


if __name__ == '__main__':
    main()
