"""A stand-in for the state node and an operator, for tests of the controller node over DDS."""
from __future__ import annotations

import json
import math
import time

from geometry_msgs.msg import TwistStamped
from gr_tracking_bridge.nodes.state import state_qos
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, String

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
# A controller of a test not about a standing e-stop that precedes it starts without the wall-time
# e-stop settle hold (estop_settle_s, 4.5 s by default; tests/test_estop_any_publisher.py's late
# joiner and tests/test_estop_settle.py keep or check it): as process arguments, as a parameter.
NO_SETTLE_ARGS = ['-p', 'estop_settle_s:=0.0']
NO_SETTLE = {'name': 'estop_settle_s', 'value': 0.0}


class StateProbe:
    """Publishes state/odom at 100 Hz (wall) with the state node's QoS; records cmd_vel and the
    latched spacetime fact; holds the e-stop publisher, latched, its standing `false` published
    at once (as an e-stop panel does: a controller need not wait out a silent latched publisher).

    ``cmds`` holds (t, v, ω) with t the command's header stamp: the controller's now() (the
    wall clock here), i.e. when it decided, not when this loaded process received it.
    """

    def __init__(self, ros_graph, ns: str = '/gr', name: str = 'probe', r_m: float = 0.3,
                 theta_rad: float = math.pi / 2, v_mps: float = 0.2):
        self.node = ros_graph.create_node(name, namespace=ns)
        # like the state node: offers a deadline, which the controller's request needs
        self.pub_state = self.node.create_publisher(Odometry, 'state/odom', state_qos(0.1))
        self.pub_estop = self.node.create_publisher(Bool, 'estop', LATCHED)
        self.pub_estop.publish(Bool(data=False))
        self.cmds: list[tuple[float, float, float]] = []
        self.facts: list[dict] = []
        self.node.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd, RELIABLE1)
        self.node.create_subscription(String, 'spacetime', lambda m: self.facts.append(
            json.loads(m.data)), LATCHED)
        self.r_m, self.theta, self.v_mps = r_m, theta_rad, v_mps
        self.publishing = True
        self.last_pub_s: float | None = None
        self.node.create_timer(0.01, self._tick)

    def _on_cmd(self, msg: TwistStamped) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.cmds.append((t, msg.twist.linear.x, msg.twist.angular.z))

    def _tick(self) -> None:
        if not self.publishing:
            return
        m = Odometry()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.header.frame_id = 'membrane'
        m.pose.pose.position.x = self.r_m
        yaw = self.theta      # at φ = 0 the yaw is θ
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(
            yaw / 2)
        m.twist.twist.linear.x = self.v_mps
        self.pub_state.publish(m)
        self.last_pub_s = time.time()

    def first_zero_after(self, t_s: float) -> float | None:
        return next((s for s, v, w in self.cmds if s >= t_s and v == 0.0 and w == 0.0), None)

    def since(self, t_s: float) -> list[tuple[float, float, float]]:
        """The commands stamped at or after t_s (by the controller's decision time)."""
        return [c for c in list(self.cmds) if c[0] >= t_s]

    def moving(self) -> bool:
        return bool(self.cmds) and self.cmds[-1][1] > 0.05
