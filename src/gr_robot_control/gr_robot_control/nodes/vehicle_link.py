"""vehicle_link node: the graph ↔ the vehicle's microcontroller over the vehicle link protocol.

In: cmd_vel (TwistStamped) or wheel_speeds (Float64MultiArray [left, right] rad/s), turned into
wheel setpoints with the robot file's geometry and limits; estop (std_msgs/Bool, from every
publisher: a reliable + transient-local subscription paired with a best-effort + volatile one).
Out: imu/data (sensor_msgs/Imu stamped at capture, REP 145, with covariances), joint_states
(the wheels), wheel/odom (encoder odometry), battery (BatteryState), /diagnostics (link RTT,
loss, clock offset and drift, battery, faults). Protocol and safety: docs/vehicle_link.md.

A receive thread decodes frames as they arrive and publishes at once; setpoints go out on each
command and again at setpoint_rate_hz. A stale command ramps to zero; e-stop and a low battery
latch a stop until ~/reset; if this node dies, the vehicle's own watchdog stops the motors.
"""
from __future__ import annotations

from collections import deque
import math
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_common.ros.params import ConfigError, quiet_pub, quiet_sub, run_node, \
    SchemaParameters
from gr_common.ros.qos_guard import EstopInput
from gr_robot_control.core import vehicle_link as vl
from gr_robot_control.core.robot import load_robot
from gr_robot_control.core.vehicle_session import CommandGate, VehicleLinkConfig, \
    VehicleSession, WheelOdometry
from gr_robot_control.core.vehicle_transport import open_transport
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import BatteryState, Imu, JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

CMD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
TRANSIENT_FAULTS = vl.Fault.BAD_FRAMES | vl.Fault.LOOP_OVERRUN


def _flags(value: int, enum_cls) -> str:
    names = [f.name.lower() for f in enum_cls if value & f.value]
    return ','.join(names) or 'none'


def _stamp(ns: int):
    return Time(nanoseconds=int(ns)).to_msg()


class VehicleLink(Node):
    """The host end of the vehicle link."""

    def __init__(self, **kwargs):
        super().__init__('vehicle_link', **kwargs)
        self.params = SchemaParameters(self, VehicleLinkConfig, apply=self._apply)
        cfg = self.params.config
        try:
            self.robot = load_robot(resolve_config('robots', cfg.robot))
            self.transport = open_transport(cfg)
        except (ValueError, OSError) as exc:
            raise ConfigError(str(exc)) from None
        self.lock = threading.RLock()
        self.gate = CommandGate(cfg, self.robot)
        self.session = VehicleSession(cfg)
        self.odom = WheelOdometry(self.robot, 1.0)
        self.imu_stamp_log: deque = deque(maxlen=4000)    # (vehicle µs, stamp ns): tests
        self.unsynced_imu = 0
        self._battery_logged = False
        self._last_status = None
        self._last_faults = 0
        self.transient_faults = {'bad_frames': 0, 'loop_overrun': 0}
        self._tel_count = 0
        self.pub_imu = self.create_publisher(Imu, 'imu/data', qos_profile_sensor_data,
                                             event_callbacks=quiet_pub())
        self.pub_joints = self.create_publisher(JointState, 'joint_states', 10,
                                                event_callbacks=quiet_pub())
        self.pub_odom = self.create_publisher(Odometry, 'wheel/odom', 10,
                                              event_callbacks=quiet_pub())
        self.pub_battery = self.create_publisher(BatteryState, 'battery', 10,
                                                 event_callbacks=quiet_pub())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd_vel, CMD_QOS,
                                 event_callbacks=quiet_sub())
        self.create_subscription(Float64MultiArray, 'wheel_speeds', self._on_wheels, CMD_QOS,
                                 event_callbacks=quiet_sub())
        # the e-stop obeys every publisher: latched ones (seen even if they started first)
        # and volatile / best-effort ones (ros2 topic pub, rqt, Foxglove)
        self.estop_input = EstopInput(self, self._on_estop)   # the controller's pair (issue 10)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.timer = self.create_timer(1.0 / cfg.setpoint_rate_hz, self._on_timer)
        self.diag_timer = self.create_timer(cfg.diagnostics_period_s, self._diagnostics)
        self._stop = threading.Event()
        self._rx = threading.Thread(target=self._receive_loop, name='vehicle-link-rx',
                                    daemon=True)
        self._rx.start()
        where = (f'{cfg.vehicle_address}:{cfg.vehicle_port} from '
                 f'{self.transport.local[0]}:{self.transport.local[1]}'
                 if cfg.transport == 'udp' else f'{cfg.serial_port} at {cfg.baud_rate} baud')
        self.get_logger().info(
            f'vehicle_link: {cfg.transport} {where}, robot {self.robot.name}, watchdog '
            f'{cfg.watchdog_ms} ms, setpoints at {cfg.setpoint_rate_hz:g} Hz')

    # --- parameters -----------------------------------------------------------------------
    def _apply(self, cfg: VehicleLinkConfig, changed: set, _prepared) -> None:
        with self.lock:
            self.gate.config = cfg
            self.session.config = cfg
        if changed & {'transport', 'vehicle_address', 'vehicle_port', 'local_address',
                      'local_port', 'serial_port', 'baud_rate', 'robot'}:
            self.get_logger().warning(f'{sorted(changed)} take effect at the next start')

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- commands -------------------------------------------------------------------------
    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        now = self._now_ns()
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with self.lock:
            ok = self.gate.command_twist(now * 1e-9, stamp if stamp > 0 else None,
                                         msg.twist.linear.x, msg.twist.angular.z)
        if not ok:
            self.get_logger().warning('cmd_vel dropped (non-finite, or older than '
                                      'cmd_timeout_s on arrival)', throttle_duration_sec=1.0)
            return
        self._send_setpoint(now)

    def _on_wheels(self, msg: Float64MultiArray) -> None:
        now = self._now_ns()
        data = list(msg.data)
        with self.lock:
            ok = len(data) == 2 and self.gate.command_wheels(now * 1e-9, data[0], data[1])
            if len(data) != 2:
                self.gate.dropped += 1
        if not ok:
            self.get_logger().warning(f'wheel_speeds must be 2 finite numbers, got '
                                      f'{data!r:.60}', throttle_duration_sec=1.0)
            return
        self._send_setpoint(now)

    def _on_estop(self, engaged: bool) -> None:
        with self.lock:
            self.gate.note_estop(self._now_ns() * 1e-9, bool(engaged))
        if engaged:
            self.get_logger().warning('e-stop engaged: vehicle stopped until ~/reset',
                                      throttle_duration_sec=1.0)
            self._send_setpoint(self._now_ns())

    def _on_reset(self, _req, resp):
        with self.lock:
            was = self.gate.reset()
            self._battery_logged = False
        resp.success = True
        resp.message = f'cleared: {was}' if was else 'nothing latched'
        self.get_logger().info(f'reset: {resp.message}')
        return resp

    def _send_setpoint(self, now_ns: int) -> None:
        try:
            with self.lock:
                if not self.session.connected:
                    return
                left, right, stop = self.gate.setpoint(now_ns * 1e-9)
                frame = self.session.setpoint(now_ns, left, right, stop, self.gate.cmd_stamp_ns)
            self.transport.send(frame)
        except Exception as exc:  # noqa: B902 - a callback never raises
            self.get_logger().error(f'setpoint failed: {exc!r}', throttle_duration_sec=1.0)

    def _on_timer(self) -> None:
        now = self._now_ns()
        try:
            with self.lock:
                frames = self.session.due(now)
            for f in frames:
                self.transport.send(f)
            self._send_setpoint(now)
            self._log_events()
        except Exception as exc:  # noqa: B902 - a callback never raises
            self.get_logger().error(f'link timer failed: {exc!r}', throttle_duration_sec=1.0)

    def _log_events(self) -> None:
        with self.lock:
            events, self.session.events = self.session.events, []
        for e in events:
            if e.startswith(('link lost', 'vehicle rebooted')):
                self.get_logger().warning(e)
            else:
                self.get_logger().info(e)

    # --- from the vehicle -----------------------------------------------------------------
    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frames = self.transport.recv(0.05)
            except Exception:  # noqa: B902 - a closed transport on the way out
                if self._stop.is_set():
                    return
                continue
            for data, rx_ns in frames:
                now = self._now_ns()
                if rx_ns is not None and 0 <= now - rx_ns < 1_000_000_000:
                    now = rx_ns                  # the kernel's receive stamp, same clock
                try:
                    with self.lock:
                        msg = self.session.receive(data, now)
                    if msg is not None:
                        self._handle(msg, now)
                except Exception as exc:  # noqa: B902 - never die on a frame
                    self.get_logger().error(f'frame handling failed: {exc!r}',
                                            throttle_duration_sec=1.0)

    def _stamp_ns(self, t_us: int, now_ns: int) -> int:
        with self.lock:
            t = self.session.clock.to_host_ns(t_us)
        if t is None or abs(t - now_ns) > 5e9:
            self.unsynced_imu += 1
            return now_ns
        return t

    def _handle(self, msg, now_ns: int) -> None:
        if isinstance(msg, vl.ImuBatch):
            self._publish_imu(msg, now_ns)
        elif isinstance(msg, vl.Telemetry):
            self._on_telemetry(msg, now_ns)
        elif isinstance(msg, vl.Identity):
            with self.lock:
                self.odom = WheelOdometry(self.robot, max(msg.counts_per_rev, 1.0))
            self._check_identity(msg)

    def _check_identity(self, ident: vl.Identity) -> None:
        r = self.robot
        for name, theirs, ours in (('wheel_radius_m', ident.wheel_radius_m, r.wheel_radius_m),
                                   ('wheel_separation_m', ident.wheel_separation_m,
                                    r.wheel_separation_m)):
            if abs(theirs - ours) > 1e-4:
                self.get_logger().warning(
                    f'vehicle firmware has {name} = {theirs:g}, robot file {ours:g}: '
                    'odometry uses the robot file; fix the vehicle config.json',
                    throttle_duration_sec=10.0)

    def _publish_imu(self, batch: vl.ImuBatch, now_ns: int) -> None:
        cfg = self.params.config
        av, gv = cfg.imu_accel_sigma_mps2 ** 2, cfg.imu_gyro_sigma_radps ** 2
        for s in batch.samples:
            vals = s.accel_mps2 + s.gyro_radps
            if not all(math.isfinite(x) for x in vals):
                self.session.stats.non_finite += 1
                continue
            stamp = self._stamp_ns(s.t_us, now_ns)
            self.imu_stamp_log.append((s.t_us, stamp))
            m = Imu()
            m.header.stamp = _stamp(stamp)
            m.header.frame_id = cfg.imu_frame_id
            m.orientation_covariance[0] = -1.0        # no orientation estimate (REP 145)
            a, g = m.linear_acceleration, m.angular_velocity
            a.x, a.y, a.z = (float(x) for x in s.accel_mps2)
            g.x, g.y, g.z = (float(x) for x in s.gyro_radps)
            m.linear_acceleration_covariance = [av, 0.0, 0.0, 0.0, av, 0.0, 0.0, 0.0, av]
            m.angular_velocity_covariance = [gv, 0.0, 0.0, 0.0, gv, 0.0, 0.0, 0.0, gv]
            self.pub_imu.publish(m)
            self.session.stats.imu_samples += 1

    def _on_telemetry(self, t: vl.Telemetry, now_ns: int) -> None:
        cfg = self.params.config
        stamp = self._stamp_ns(t.t_us, now_ns)
        speeds = (t.left_radps, t.right_radps)
        if not all(math.isfinite(x) for x in speeds + (t.battery_v,)):
            self.session.stats.non_finite += 1
            return
        with self.lock:
            odo = self.odom
            odo.update(t.left_count, t.right_count, t.left_radps, t.right_radps)
            low = (t.status & vl.Status.LOW_BATTERY_STOP) or (0.0 < t.battery_v
                                                              < cfg.battery_low_v)
            if low:
                self.gate.latch(f'battery low: {t.battery_v:.2f} V < {cfg.battery_low_v} V')
        if low and not self._battery_logged:
            self._battery_logged = True
            self.get_logger().error(f'battery low ({t.battery_v:.2f} V < battery_low_v '
                                    f'{cfg.battery_low_v} V): robot stopped until ~/reset; '
                                    'charge or swap the battery')
        lasting = t.faults & ~TRANSIENT_FAULTS     # a dropped frame, a late loop: counted only
        if lasting and lasting != self._last_faults:
            self.get_logger().warning(f'vehicle faults: {_flags(lasting, vl.Fault)}',
                                      throttle_duration_sec=1.0)
        self._last_faults = lasting
        with self.lock:
            for f in (vl.Fault.BAD_FRAMES, vl.Fault.LOOP_OVERRUN):
                if t.faults & f:
                    self.transient_faults[f.name.lower()] += 1
        rad = 2.0 * math.pi / odo.counts_per_rev
        js = JointState()
        js.header.stamp = _stamp(stamp)
        js.name = [cfg.left_joint, cfg.right_joint]
        js.position = [t.left_count * rad, t.right_count * rad]
        js.velocity = [float(t.left_radps), float(t.right_radps)]
        self.pub_joints.publish(js)
        od = Odometry()
        od.header.stamp = js.header.stamp
        od.header.frame_id = cfg.odom_frame_id
        od.child_frame_id = cfg.base_frame_id
        od.pose.pose.position.x, od.pose.pose.position.y = odo.x_m, odo.y_m
        od.pose.pose.orientation.z = math.sin(0.5 * odo.yaw_rad)
        od.pose.pose.orientation.w = math.cos(0.5 * odo.yaw_rad)
        od.twist.twist.linear.x = odo.v_mps
        od.twist.twist.angular.z = odo.omega_radps
        # dead reckoning: position uncertainty grows; velocity from encoders, ~1 % of reading
        for i, var in ((0, 1e-2), (7, 1e-2), (35, 1e-1)):
            od.pose.covariance[i] = var
        for i, var in ((0, 1e-4 + (0.01 * odo.v_mps) ** 2), (35, 1e-3)):
            od.twist.covariance[i] = var
        for i in (14, 21, 28):
            od.pose.covariance[i] = od.twist.covariance[i] = 1e6    # z, roll, pitch unused
        self.pub_odom.publish(od)
        self._tel_count += 1
        if self._tel_count % 10 == 1:
            self._publish_battery(t, stamp)

    def _publish_battery(self, t: vl.Telemetry, stamp_ns: int) -> None:
        cfg = self.params.config
        b = BatteryState()
        b.header.stamp = _stamp(stamp_ns)
        b.voltage = float(t.battery_v)
        b.temperature = b.current = b.charge = b.capacity = b.design_capacity = math.nan
        span = cfg.battery_full_v - cfg.battery_low_v
        b.percentage = float(min(1.0, max(0.0, (t.battery_v - cfg.battery_low_v) / span))
                             if span > 0 else math.nan)
        b.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        b.power_supply_health = (BatteryState.POWER_SUPPLY_HEALTH_DEAD
                                 if t.faults & vl.Fault.BATTERY_CRITICAL else
                                 BatteryState.POWER_SUPPLY_HEALTH_GOOD)
        b.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
        b.present = True
        self.pub_battery.publish(b)

    # --- diagnostics ----------------------------------------------------------------------
    def diagnostics_values(self) -> dict:
        now = self._now_ns()
        with self.lock:
            s, g = self.session, self.gate
            mode, reason = g.mode(now * 1e-9)
            st = s.stats
            ident, tel, clk = s.identity, s.telemetry, s.clock
            off = clk.offset_at_ns(now)
            values = {
                'connected': s.connected, 'mode': mode, 'reason': reason,
                'transport': self.params.config.transport,
                'vehicle': ident.name if ident else 'none',
                'firmware': ident.firmware if ident else 'none',
                'boot_id': f'{ident.boot_id:08x}' if ident else 'none',
                'watchdog_ms': ident.watchdog_ms if ident else 'none',
                'rtt_ms': 'none' if clk.last_rtt_ns is None else f'{clk.last_rtt_ns * 1e-6:.3f}',
                'rtt_min_ms': 'none' if clk.min_rtt_ns is None else
                f'{clk.min_rtt_ns * 1e-6:.3f}',
                'clock_offset_s': 'none' if off is None else f'{off * 1e-9:.6f}',
                'clock_uncertainty_ms': f'{clk.half_width_ns * 1e-6:.3f}',
                'clock_drift_ppm': f'{clk.skew * 1e6:.2f}',
                'frames_rx': st.frames_rx, 'frames_tx': st.frames_tx, 'lost': st.lost,
                'loss_ratio': f'{st.loss_ratio():.4f}', 'bad_frames': st.bad_total,
                **{f'bad_{k}': v for k, v in st.bad.items()},
                'ignored_foreign': self.transport.ignored,
                'framing_errors': getattr(self.transport, 'framing_errors', 0),
                'reboots': st.reboots, 'imu_samples': st.imu_samples,
                'imu_unsynced': self.unsynced_imu, 'non_finite': st.non_finite,
                'dropped_commands': g.dropped,
                'setpoint_left_radps': f'{g.last[0]:.3f}',
                'setpoint_right_radps': f'{g.last[1]:.3f}',
                'battery_v': 'none' if tel is None else f'{tel.battery_v:.3f}',
                'status': 'none' if tel is None else _flags(tel.status, vl.Status),
                'faults': 'none' if tel is None else _flags(tel.faults, vl.Fault),
                'lasting_faults': 0 if tel is None else int(tel.faults & ~TRANSIENT_FAULTS),
                'telemetry_with_bad_frames': self.transient_faults['bad_frames'],
                'telemetry_with_loop_overrun': self.transient_faults['loop_overrun'],
            }
        return values

    def _diagnostics(self) -> None:
        try:
            v = self.diagnostics_values()
        except Exception as exc:  # noqa: B902 - a callback never raises
            self.get_logger().error(f'diagnostics failed: {exc!r}', throttle_duration_sec=5.0)
            return
        st = DiagnosticStatus(name='vehicle_link', hardware_id=f'{v["vehicle"]}/{v["boot_id"]}')
        faults = bool(v['lasting_faults'])
        if not v['connected']:
            st.level, st.message = DiagnosticStatus.ERROR, 'no link to the vehicle'
        elif v['mode'] == 'latched' or faults:
            st.level = DiagnosticStatus.ERROR
            st.message = v['reason'] or f'vehicle faults: {v["faults"]}'
        elif v['mode'] in ('stale', 'waiting') or v['clock_offset_s'] == 'none':
            st.level = DiagnosticStatus.WARN
            st.message = v['reason'] or 'clock not synced yet'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'running'
        st.values = [KeyValue(key=k, value=str(x)) for k, x in v.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [st]
        self.pub_diag.publish(msg)

    def destroy_node(self):
        self._stop.set()
        try:
            with self.lock:
                frame = (self.session.setpoint(self._now_ns(), 0.0, 0.0, True)
                         if self.session.connected else None)
            if frame is not None:
                self.transport.send(frame)      # a courtesy: the watchdog stops it anyway
        except Exception:  # noqa: B902 - on the way out
            pass
        self._rx.join(timeout=1.0)
        self.transport.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(VehicleLink, args, 'vehicle_link')


if __name__ == '__main__':
    raise SystemExit(main())
