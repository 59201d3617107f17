"""State node: mocap/pose (PoseStamped, frame `membrane`) → state/odom (Odometry).

Pose as measured, body-frame velocity by a filtered finite difference, covariance filled;
non-finite, out-of-order and jumping poses are rejected and counted; /diagnostics reports the
input rate, rejections and staleness. state/odom offers a QoS deadline (`offered_deadline_s`)
so a controller can request one.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from gr_common.ros.params import quiet_pub, quiet_sub, run_node, SchemaParameters
from gr_tracking_bridge.core.state_estimator import PoseDifferentiator, StateConfig, \
    yaw_from_quaternion
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile


def state_qos(offered_deadline_s: float) -> QoSProfile:
    """Sensor-data QoS for state/odom, with an offered deadline if > 0."""
    qos = QoSProfile(depth=qos_profile_sensor_data.depth,
                     reliability=qos_profile_sensor_data.reliability,
                     durability=qos_profile_sensor_data.durability,
                     history=qos_profile_sensor_data.history)
    if offered_deadline_s > 0:
        qos.deadline = Duration(seconds=offered_deadline_s)
    return qos


class StateNode(Node):
    """mocap/pose → state/odom."""

    def __init__(self, **kwargs):
        super().__init__('state', **kwargs)
        self.params = SchemaParameters(self, StateConfig, apply=self._apply)
        cfg = self.params.config
        self.filter = PoseDifferentiator(cfg)
        self.last_rx_s: float | None = None
        self._out = Odometry()       # reused: publish() serialises it at once
        self._out.twist.covariance[14] = self._out.twist.covariance[21] = \
            self._out.twist.covariance[28] = 1e6     # not estimated
        self._clock = self.get_clock()
        self.pub = self.create_publisher(Odometry, 'state/odom',
                                         state_qos(cfg.offered_deadline_s),
                                         event_callbacks=quiet_pub())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(PoseStamped, 'mocap/pose', self._on_pose, qos_profile_sensor_data,
                                 event_callbacks=quiet_sub())
        self.create_timer(cfg.diagnostics_period_s, self._diagnostics)
        self.get_logger().info(f'state: mocap/pose → state/odom, velocity cutoff '
                               f'{cfg.velocity_cutoff_hz:g} Hz, stale after '
                               f'{cfg.stale_timeout_s:g} s')

    def _apply(self, cfg, changed, _prepared) -> None:
        self.filter.config = cfg

    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            self._handle(msg)
        except Exception as exc:  # noqa: B902 - never let a callback raise
            self.filter.rejected += 1
            self.get_logger().warning(f'pose dropped: {exc!r}', throttle_duration_sec=1.0)

    def _handle(self, msg: PoseStamped) -> None:
        cfg = self.params.config
        if msg.header.frame_id and msg.header.frame_id != cfg.frame_id:
            self.filter.rejected += 1
            self.get_logger().warning(f'pose in frame {msg.header.frame_id!r} dropped, '
                                      f'expected {cfg.frame_id!r}', throttle_duration_sec=1.0)
            return
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        p, q = msg.pose.position, msg.pose.orientation
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
        st = self.filter.update(t, p.x, p.y, p.z, yaw)
        if st is None:
            self.get_logger().warning('non-finite, out-of-order or jumping pose dropped',
                                      throttle_duration_sec=1.0)
            return
        self.last_rx_s = self._clock.now().nanoseconds * 1e-9
        out = self._out
        out.header.stamp = msg.header.stamp
        out.header.frame_id = cfg.frame_id
        out.child_frame_id = cfg.child_frame_id
        out.pose.pose = msg.pose
        pc = out.pose.covariance       # numpy, in place (the other entries stay 0)
        pc[0], pc[7], pc[35] = st.pose_var
        pc[14] = st.pose_var[0]
        pc[21] = pc[28] = st.pose_var[2]
        out.twist.twist.linear.x = st.v_forward_mps
        out.twist.twist.linear.y = st.v_left_mps
        out.twist.twist.angular.z = st.yaw_rate_radps
        tc = out.twist.covariance
        tc[0], tc[7], tc[35] = st.twist_var
        self.pub.publish(out)

    def _diagnostics(self) -> None:
        cfg = self.params.config
        now = self.get_clock().now().nanoseconds * 1e-9
        st = DiagnosticStatus(name='state', hardware_id='mocap')
        age = None if self.last_rx_s is None else now - self.last_rx_s
        if age is None or age > cfg.stale_timeout_s:
            st.level = DiagnosticStatus.WARN
            st.message = 'stale: no pose' if age is None else f'stale: last pose {age:.3f} s ago'
        else:
            st.level = DiagnosticStatus.OK
            st.message = 'ok'
        f = self.filter
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('accepted', f.accepted), ('rejected', f.rejected),
            ('age_s', 'none' if age is None else f'{age:.3f}'))]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [st]
        self.pub_diag.publish(msg)


def main(args=None) -> int:
    return run_node(StateNode, args, 'state')


if __name__ == '__main__':
    raise SystemExit(main())
