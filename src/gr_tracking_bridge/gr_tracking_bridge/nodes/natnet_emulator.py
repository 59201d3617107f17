"""natnet_emulator: serve NatNet (like Motive) from a pose topic, to rehearse hardware mode.

Subscribes to the plant's `sim/ground_truth` (nav_msgs/Odometry) or any PoseStamped topic (poses
in the membrane frame, z up) and streams that body as rigid body `body_id`/`body_name`, in the
chosen NatNet version and Up Axis, at `rate_hz`. No input for `input_timeout_s` → the body is
streamed with tracking lost, as Motive does when markers are occluded.
"""
from __future__ import annotations

import sys
import threading
import time

from geometry_msgs.msg import PoseStamped
from gr_common.ros.params import run_node
from gr_tracking_bridge.core.natnet import protocol as p
from gr_tracking_bridge.core.natnet.bridge_config import EmulatorConfig
from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
from gr_tracking_bridge.core.natnet.encoder import BodyDef, rigid_body
from gr_tracking_bridge.core.natnet.frames import from_z_up
from gr_tracking_bridge.nodes.natnet_bridge import declare_schema
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data


class NatNetEmulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__('natnet_emulator', **kwargs)
        self.config = cfg = EmulatorConfig.from_mapping(
            declare_schema(self, EmulatorConfig.field_specs()))
        self._lock = threading.Lock()
        self._pose = None
        self._last_input = -1e9
        self.inputs = 0
        self.emulator = NatNetEmulator(
            p.parse_version(cfg.version), bind_address=cfg.bind_address,
            command_port=cfg.command_port, bodies=[BodyDef(cfg.body_name, cfg.body_id)],
            trajectory=self._bodies, rate_hz=cfg.rate_hz,
            multicast=cfg.transport == 'multicast', multicast_group=cfg.multicast_group,
            data_port=cfg.data_port, latency_s=cfg.latency_s)
        msg_type = Odometry if cfg.source == 'ground_truth' else PoseStamped
        self.create_subscription(msg_type, cfg.input_topic, self._on_input,
                                 qos_profile_sensor_data)
        self.emulator.start()
        self.get_logger().info(
            f'serving NatNet {cfg.version} ({cfg.transport}, Up Axis {cfg.up_axis}) on '
            f'{cfg.bind_address}:{self.emulator.command_port} at {cfg.rate_hz:g} Hz: '
            f'{cfg.input_topic} → body {cfg.body_id} {cfg.body_name!r}')

    def _on_input(self, msg) -> None:
        pose = msg.pose.pose if isinstance(msg, Odometry) else msg.pose
        p_, o = pose.position, pose.orientation
        with self._lock:
            self._pose = ((p_.x, p_.y, p_.z), (o.x, o.y, o.z, o.w))
            self._last_input = time.monotonic()
            self.inputs += 1

    def _bodies(self, _t_s: float):
        cfg = self.config
        with self._lock:
            pose, last = self._pose, self._last_input
        if pose is None:
            return [rigid_body(cfg.body_id, (0.0, 0.0, 0.0), tracking_valid=False)]
        valid = time.monotonic() - last <= cfg.input_timeout_s
        pos, quat = from_z_up(pose[0], pose[1], cfg.up_axis)
        return [rigid_body(cfg.body_id, pos, quat, 0.0002, tracking_valid=valid)]

    def destroy_node(self):
        self.emulator.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(NatNetEmulatorNode, args, 'natnet_emulator')


if __name__ == '__main__':
    sys.exit(main())
