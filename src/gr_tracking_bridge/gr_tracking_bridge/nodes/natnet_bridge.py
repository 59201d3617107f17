"""natnet_bridge: OptiTrack NatNet → geometry_msgs/PoseStamped in the `membrane` frame.

Publishes the vehicle body on `mocap/pose`, every other body on `mocap/<name>/pose` (sensor-data
QoS), and `/diagnostics`. Frames are received and published from the NatNet client's receive
thread (event-driven; rclpy publish is thread-safe); a timer only writes diagnostics and checks
per-body staleness. Bodies whose tracking-valid bit is clear are never published.
"""
from __future__ import annotations

import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from gr_common.ros.params import run_node
from gr_tracking_bridge.core.natnet.bridge_config import BridgeConfig, sanitise_name
from gr_tracking_bridge.core.natnet.client import NatNetClient
from gr_tracking_bridge.core.natnet.frames import MembraneCalibration, to_z_up
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data

# distinct body names tracked (publishers, counters, diagnostics keys): a corrupt or hostile
# stream of random body ids must not grow them without bound
MAX_BODIES = 64


def declare_schema(node: Node, specs) -> dict:
    """Declare every (name, default, metadata) with a descriptor; return the values."""
    values = {}
    for name, default, md in specs:
        desc = ParameterDescriptor(description=md['description']
                                   + (f' (one of {", ".join(md["choices"])})'
                                      if md.get('choices') else ''))
        if isinstance(default, float) or name.startswith('version'):
            # accept `yaw: 0` for 0.0 and `version: 4.1` for '4.1'; the schema checks types
            desc.dynamic_typing = True
        if isinstance(default, float) and md.get('lo') is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(md['lo']), to_value=float(md['hi']), step=0.0)]
        elif (isinstance(default, int) and not isinstance(default, bool)
              and md.get('lo') is not None):
            desc.integer_range = [IntegerRange(from_value=int(md['lo']), to_value=int(md['hi']),
                                               step=1)]
        values[name] = node.declare_parameter(name, default, desc).value
    return values


class NatNetBridge(Node):
    def __init__(self, **kwargs):
        super().__init__('natnet_bridge', **kwargs)
        specs = BridgeConfig.field_specs()
        self._runtime = {name for name, _d, md in specs if md['runtime']}
        self.config = BridgeConfig.from_mapping(declare_schema(self, specs))
        cfg = self.config
        self._lock = threading.Lock()
        self._calibration = cfg.calibration()
        self._calibrated = not cfg.calibration_body
        self._cal_samples: list = []
        self._pose_pub = self.create_publisher(PoseStamped, 'mocap/pose', qos_profile_sensor_data)
        self._body_pubs: dict[str, object] = {}
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.published = 0
        self.lost: dict[str, int] = {}
        self.ignored_bodies = 0
        self.last_valid: dict[str, float] = {}
        self._stale_warned: set[str] = set()
        self._rate_window: list[float] = []
        self._latency_s: float | None = None
        self._pipeline_latency_s: float | None = None
        self.client = NatNetClient(cfg.client_config(), on_frame=self._on_frame,
                                   clock_ns=lambda: self.get_clock().now().nanoseconds,
                                   on_log=self._log)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_timer = self.create_timer(cfg.diagnostics_period_s, self._on_diagnostics)
        self.client.start()
        self.get_logger().info(
            f'NatNet {cfg.transport} from {cfg.server_address}:{cfg.command_port} on '
            f'{cfg.local_interface}; vehicle {cfg.vehicle_body!r} → mocap/pose in '
            f'{cfg.frame_id!r}, up_axis={cfg.up_axis}, stamp_source={cfg.stamp_source}'
            + (f', calibration body {cfg.calibration_body!r}' if cfg.calibration_body else ''))

    # ------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {prm.name: prm.value for prm in params}
        fixed = sorted(n for n in changes if n not in self._runtime)
        if fixed:
            return SetParametersResult(successful=False,
                                       reason=f'{fixed[0]} can only be set at start-up')
        merged = {n: getattr(self.config, n) for n, _d, _m in BridgeConfig.field_specs()}
        merged.update(changes)
        try:
            new = BridgeConfig.from_mapping(merged)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self.config = new
            if not new.calibration_body:
                self._calibration = new.calibration()
        return SetParametersResult(successful=True)

    def _log(self, level: str, text: str) -> None:
        log = self.get_logger()
        if level == 'info':
            log.info(text)
        elif level == 'warn':
            log.warning(text, throttle_duration_sec=5.0)
        else:
            log.error(text, throttle_duration_sec=5.0)

    # ------------------------------------------------------------ frames (receive thread)
    def _on_frame(self, frame, stamp_ns: int, receipt_ns: int) -> None:
        cfg = self.config
        cal = self._calibration
        names = self.client.names_by_id
        now_mono = time.monotonic()
        self._rate_window.append(now_mono)
        if len(self._rate_window) > 2000:
            del self._rate_window[:1000]
        latency = self.client.stats.last_latency_s
        if latency is not None:
            self._latency_s = latency
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        for rb in frame.rigid_bodies:
            name = names.get(rb.id, f'id{rb.id}')
            if name not in self.last_valid and name not in self.lost and \
                    len(self.last_valid) + len(self.lost) >= MAX_BODIES and \
                    name not in (cfg.vehicle_body, cfg.calibration_body):
                self.ignored_bodies += 1
                continue
            if not rb.tracking_valid:
                self.lost[name] = self.lost.get(name, 0) + 1
                continue
            if not all(map(math.isfinite, rb.position + rb.orientation)):
                self.lost[name] = self.lost.get(name, 0) + 1
                continue
            self.last_valid[name] = now_mono
            if name in self._stale_warned:
                self._stale_warned.discard(name)
                self.get_logger().info(f'body {name!r} tracked again')
            if not self._calibrated:
                if name == cfg.calibration_body:
                    self._add_calibration_sample(rb)
                continue
            pos, quat = to_z_up(rb.position, rb.orientation, cfg.up_axis)
            pos, quat = cal.apply(pos, quat)
            msg = PoseStamped()
            msg.header.stamp.sec = int(sec)
            msg.header.stamp.nanosec = int(nsec)
            msg.header.frame_id = cfg.frame_id
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = pos
            o = msg.pose.orientation
            o.x, o.y, o.z, o.w = quat
            if name == cfg.vehicle_body:
                self._pose_pub.publish(msg)
            elif cfg.publish_other_bodies:
                self._body_publisher(name).publish(msg)
            else:
                continue
            self.published += 1
        self._pipeline_latency_s = (self.get_clock().now().nanoseconds - receipt_ns) * 1e-9

    def _body_publisher(self, name: str):
        pub = self._body_pubs.get(name)
        if pub is None:
            pub = self.create_publisher(PoseStamped, f'mocap/{sanitise_name(name)}/pose',
                                        qos_profile_sensor_data)
            self._body_pubs[name] = pub
        return pub

    def _add_calibration_sample(self, rb) -> None:
        pos, quat = to_z_up(rb.position, rb.orientation, self.config.up_axis)
        self._cal_samples.append(MembraneCalibration.from_body(pos, quat))
        n = len(self._cal_samples)
        if n < self.config.calibration_samples:
            return
        ox = sum(c.origin_m[0] for c in self._cal_samples) / n
        oy = sum(c.origin_m[1] for c in self._cal_samples) / n
        oz = sum(c.origin_m[2] for c in self._cal_samples) / n
        yaw = math.atan2(sum(math.sin(c.yaw_rad) for c in self._cal_samples),
                         sum(math.cos(c.yaw_rad) for c in self._cal_samples))
        self._calibration = MembraneCalibration((ox, oy, oz), yaw)
        self._calibrated = True
        self.get_logger().info(f'membrane frame from {self.config.calibration_body!r} over {n} '
                               f'frames: origin ({ox:.4f}, {oy:.4f}, {oz:.4f}) m, yaw '
                               f'{math.degrees(yaw):.2f} deg')

    # ------------------------------------------------------------ diagnostics (timer)
    def _on_diagnostics(self) -> None:
        try:
            self._publish_diagnostics()
        except Exception as exc:  # noqa: BLE001 - never let a timer callback raise
            self.get_logger().error(f'diagnostics failed: {exc!r}', throttle_duration_sec=10.0)

    def _publish_diagnostics(self) -> None:
        cfg = self.config
        now = time.monotonic()
        stale = []
        expected = [cfg.vehicle_body] + ([cfg.calibration_body] if not self._calibrated else [])
        for name in set(self.last_valid) | set(self.lost) | set(expected):
            last = self.last_valid.get(name)
            if last is None or now - last > cfg.staleness_timeout_s:
                stale.append(name)
                if name not in self._stale_warned and (last is not None or self.client.connected):
                    self._stale_warned.add(name)
                    age = ('never tracked' if last is None
                           else f'not tracked for {now - last:.2f} s')
                    self.get_logger().warning(f'body {name!r} stale: {age}')
        window = [t for t in self._rate_window[-2000:] if now - t <= 2.0]
        rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 2 else 0.0
        st, dec = self.client.stats, self.client.decoder
        if not self.client.connected:
            level, message = DiagnosticStatus.ERROR, 'not connected to the NatNet server'
        elif cfg.vehicle_body in stale:
            level, message = DiagnosticStatus.WARN, f'vehicle {cfg.vehicle_body!r} not tracked'
        elif not self._calibrated:
            level, message = DiagnosticStatus.WARN, 'waiting for the calibration body'
        elif dec.malformed:
            level, message = DiagnosticStatus.WARN, f'{dec.malformed} malformed packets'
        else:
            level, message = DiagnosticStatus.OK, 'streaming'
        values = {
            'connected': self.client.connected, 'rate_hz': f'{rate:.2f}', 'frames': st.frames,
            'published_poses': self.published, 'frame_gaps': st.gaps,
            'duplicate_frames': st.duplicates, 'malformed_packets': dec.malformed,
            'partial_frames': dec.partial, 'rejected_source_packets': st.rejected_source,
            'ignored_bodies_over_limit': self.ignored_bodies,
            'reconnects': st.reconnects, 'modeldef_requests': st.modeldef_requests,
            'motive_latency_ms': ('' if self._latency_s is None
                                  else f'{self._latency_s * 1e3:.3f}'),
            'bridge_latency_ms': ('' if self._pipeline_latency_s is None
                                  else f'{self._pipeline_latency_s * 1e3:.3f}'),
            'clock_sync_samples': self.client.echo_clock.accepted,
            'natnet_version': ('' if dec.version is None
                               else f'{dec.version[0]}.{dec.version[1]}'),
            'stale_bodies': ','.join(sorted(stale)), 'last_error': dec.last_error,
        }
        for name, n in sorted(self.lost.items()):
            values[f'tracking_lost.{name}'] = n
        status = DiagnosticStatus(level=level, name='natnet_bridge: NatNet', message=message,
                                  hardware_id=f'{cfg.server_address}:{cfg.command_port}')
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status]
        self._diag_pub.publish(arr)

    def destroy_node(self):
        self.client.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(NatNetBridge, args, 'natnet_bridge')


if __name__ == '__main__':
    sys.exit(main())
