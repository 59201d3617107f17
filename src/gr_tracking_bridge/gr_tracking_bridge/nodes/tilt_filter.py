"""Tilt filter node: imu/data (+ cmd_vel or state/odom speed) → tilt/odom (r, θ) and /diagnostics.

`ros2 run gr_tracking_bridge tilt_filter --ros-args --params-file config/tilt_filter.yaml`

Subscribes `imu/data` (sensor_msgs/Imu, sensor QoS), `cmd_vel` (geometry_msgs/TwistStamped,
reliable) or, with `speed_source: odom`, `state/odom` (nav_msgs/Odometry twist) for the speed the
kinematic compensation and the EKF prediction use. Publishes `tilt/odom` (nav_msgs/Odometry,
sensor QoS) in the azimuth-free convention: the robot on +x at distance r (pose.position.x = r,
y = 0, z = z(r)), yaw = θ, stamped with the IMU time; and `/diagnostics`.
The pipeline lives in `gr_tracking_bridge.core.tilt` (ROS-free).
"""
from __future__ import annotations

import dataclasses
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_common.ros.params import run_node
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_tracking_bridge.core.tilt import SpeedInput, TiltFilterParams
from gr_tracking_bridge.core.tilt import TiltFilter as TiltCore
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

# Changes to these only retune the running filter; any other change rebuilds it (state reset).
LIVE = {'sigma_gamma_rad', 'sigma_h', 'gamma_min_rad', 'q_r_mps', 'q_theta_radps',
        'gate_chi2_2dof', 'gate_chi2_1dof', 'gate_reset_count', 'r_min_m', 'gap_sigma_r_mps',
        'gap_sigma_theta_radps', 'publish_every_n', 'cmd_timeout_s', 'compensate',
        'stationary_gyro_radps', 'bias_tau_s'}
ALIAS = 'membrane'     # the bringup (gr_bringup.core.graph) passes the membrane name so


def _stamp_s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _descriptor(name: str, default) -> ParameterDescriptor:
    d = ParameterDescriptor(description=TiltFilterParams.describe(name))
    b = TiltFilterParams.bounds(name)
    if b is not None and isinstance(default, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(b[0]),
                                                     to_value=float(b[1]), step=0.0)]
    elif b is not None and isinstance(default, int) and not isinstance(default, bool):
        d.integer_range = [IntegerRange(from_value=int(b[0]), to_value=int(b[1]), step=1)]
    return d


class TiltFilter(Node):
    """imu/data → (r, θ) on the membrane, published as tilt/odom."""

    def __init__(self, **kwargs):
        super().__init__('tilt_filter', **kwargs)
        # parameters → core object
        self._names = [f.name for f in dataclasses.fields(TiltFilterParams)]
        for f in dataclasses.fields(TiltFilterParams):
            default = list(f.default) if isinstance(f.default, tuple) else f.default
            self.declare_parameter(f.name, default, _descriptor(f.name, f.default))
        self.declare_parameter(ALIAS, '', ParameterDescriptor(
            description='alias of membrane_file (non-empty overrides it); set by the bringup'))
        self.params = TiltFilterParams.from_mapping(self._values())
        self.core = self._build(self.params)
        self.speed = SpeedInput(self.params.speed_filter_tau_s, self.params.cmd_timeout_s,
                                self.params.max_accel_mps2)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._pending: TiltFilterParams | None = None
        # pubs/subs
        self.pub_odom = self.create_publisher(Odometry, 'tilt/odom', qos_profile_sensor_data)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(Imu, 'imu/data', self._on_imu, qos_profile_sensor_data)
        self._speed_sub = None
        self._subscribe_speed(self.params.speed_source)
        # timers
        self._diag_timer = self.create_timer(self.params.diagnostics_period_s, self._publish_diag)
        self.callback_errors = 0
        self.bad_inputs = 0
        self.published = 0
        self._n_since_pub = 0
        self._gate_opened = False
        self._imu_count_at_diag = 0
        self._last_diag_s = self._now_s()
        self.get_logger().info(
            f'tilt_filter: membrane {self.core.membrane.name}, speed from '
            f'{self.params.speed_source}, compensation {"on" if self.params.compensate else "OFF"}'
            f', imu {self.params.imu_rate_hz:g} Hz, mount rpy {self.params.mount_rpy_rad} rad')

    def _subscribe_speed(self, source: str) -> None:
        """Subscribe the speed input of `source` only (cmd_vel or state/odom). A subscription
        to the one not used is a DDS association with its publisher: when that process died
        (kill -9 of the state node, the mocap path), Fast DDS's shared-memory transport held
        this participant's receive path on the dead port for its 1 s health check, and no IMU
        sample arrived: the tilt fallback went silent exactly when mocap was lost."""
        if self._speed_sub is not None:
            self.destroy_subscription(self._speed_sub)
        if source == 'odom':
            self._speed_sub = self.create_subscription(Odometry, 'state/odom', self._on_odom,
                                                       qos_profile_sensor_data)
        else:
            cmd_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
            self._speed_sub = self.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd,
                                                       cmd_qos)

    # ---------------------------------------------------------------- parameters
    def _values(self, overrides: dict | None = None) -> dict:
        values = {n: self.get_parameter(n).value for n in self._names}
        alias = self.get_parameter(ALIAS).value
        if overrides:
            alias = overrides.pop(ALIAS, alias)
            values.update(overrides)
        if isinstance(alias, str) and alias:
            values['membrane_file'] = alias
        if isinstance(values.get('mount_rpy_rad'), (list, tuple)) or hasattr(
                values.get('mount_rpy_rad'), 'tolist'):
            values['mount_rpy_rad'] = tuple(float(a) for a in values['mount_rpy_rad'])
        return values

    @staticmethod
    def _build(params: TiltFilterParams) -> TiltCore:
        path = resolve_config('membranes', params.membrane_file)
        return TiltCore(load_membrane(path), params)

    def _on_set(self, changed) -> SetParametersResult:
        overrides = {p.name: p.value for p in changed if p.name in self._names or p.name == ALIAS}
        if not overrides:
            return SetParametersResult(successful=True)
        try:
            new = TiltFilterParams.from_mapping(self._values(overrides))
            if new.membrane_file != self.params.membrane_file:
                resolve_config('membranes', new.membrane_file)      # must exist
        except (ValueError, OSError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = new
        return SetParametersResult(successful=True)

    def _post_set(self, changed) -> None:
        new, self._pending = self._pending, None
        if new is None:
            return
        diff = {f.name for f in dataclasses.fields(new)
                if getattr(new, f.name) != getattr(self.params, f.name)}
        self.params = new
        if diff <= LIVE:
            self.core.p = new
            self.core.ekf.p = new
            self.speed.timeout_s = new.cmd_timeout_s
        else:
            try:
                self.core = self._build(new)
            except (ValueError, OSError) as exc:
                self.get_logger().error(f'cannot rebuild the tilt filter: {exc}')
                return
            self.speed = SpeedInput(new.speed_filter_tau_s, new.cmd_timeout_s,
                                    new.max_accel_mps2)
            if 'speed_source' in diff:
                self._subscribe_speed(new.speed_source)
            self._gate_opened = False
            self.get_logger().warn(f'tilt filter rebuilt (state reset) for {sorted(diff)}')

    # ---------------------------------------------------------------- callbacks
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _msg_time_s(self, header) -> float:
        t = _stamp_s(header.stamp)
        return t if t > 0 else self._now_s()

    def _on_cmd(self, msg: TwistStamped) -> None:
        try:
            if self.params.speed_source != 'cmd_vel':
                return
            if not self.speed.set(self._msg_time_s(msg.header), float(msg.twist.linear.x),
                                  float(msg.twist.angular.z)):
                self._bad('non-finite cmd_vel dropped')
        except Exception as exc:  # noqa: B902 - a callback never raises
            self._error(exc)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            if self.params.speed_source != 'odom':
                return
            if not self.speed.set(self._msg_time_s(msg.header), float(msg.twist.twist.linear.x),
                                  float(msg.twist.twist.angular.z)):
                self._bad('non-finite state/odom twist dropped')
        except Exception as exc:  # noqa: B902
            self._error(exc)

    def _on_imu(self, msg: Imu) -> None:
        try:
            if msg.linear_acceleration_covariance[0] == -1.0 or \
                    msg.angular_velocity_covariance[0] == -1.0:
                self._bad('IMU message without acceleration or angular velocity (REP 145: '
                          'covariance[0] = -1) dropped')
                return
            t = self._msg_time_s(msg.header)
            a, w = msg.linear_acceleration, msg.angular_velocity
            v, dv, stationary = self.speed.at(t)
            est = self.core.update(t, (a.x, a.y, a.z), (w.x, w.y, w.z), v, dv, stationary)
            if est is None:
                self._bad('IMU sample dropped (non-finite, or stamp not newer than the last)')
                return
            if not est.initialized:
                return
            if not self._gate_opened:
                # covariance gate: nothing reaches the controller (it stays silent, the robot
                # still) until the estimate is trustworthy; once open it stays open
                if not self.core.gate_open(est):
                    return
                self._gate_opened = True
                self.get_logger().info(
                    f'covariance gate open at t={t:.2f} s: r={est.r_m:.4f} m '
                    f'(σ {math.sqrt(max(est.var_r_m2, 0.0)):.4f} m), θ='
                    f'{math.degrees(est.theta_horizontal_rad):.1f}° (σ '
                    f'{math.degrees(math.sqrt(max(est.var_theta_horizontal_rad2, 0.0))):.2f}°)')
            self._n_since_pub += 1
            if self._n_since_pub >= self.params.publish_every_n:
                self._n_since_pub = 0
                self.pub_odom.publish(self._odometry(msg, est))
                self.published += 1
        except Exception as exc:  # noqa: B902
            self._error(exc)

    def _bad(self, what: str) -> None:
        self.bad_inputs += 1
        self.get_logger().warn(what, throttle_duration_sec=5.0)

    def _error(self, exc: Exception) -> None:
        self.callback_errors += 1
        self.get_logger().error(f'tilt filter callback failed: {exc!r}', throttle_duration_sec=5.0)

    # ---------------------------------------------------------------- outputs
    def _odometry(self, imu: Imu, est) -> Odometry:
        p = self.params
        out = Odometry()
        out.header.stamp = imu.header.stamp
        if _stamp_s(imu.header.stamp) <= 0:
            out.header.stamp = self.get_clock().now().to_msg()
        out.header.frame_id = p.frame_id
        out.child_frame_id = p.child_frame_id
        membrane = self.core.membrane
        out.pose.pose.position.x = est.r_m
        out.pose.pose.position.y = 0.0
        out.pose.pose.position.z = float(membrane.z_m(est.r_m))
        # yaw = θ of physics.md: the heading in the horizontal plane from the outward radial
        th = est.theta_horizontal_rad
        out.pose.pose.orientation.z = math.sin(th / 2.0)
        out.pose.pose.orientation.w = math.cos(th / 2.0)
        cov = [0.0] * 36
        dz = float(membrane.dz_dr(est.r_m))
        cov[0] = est.var_r_m2                                   # x = r
        cov[5] = cov[30] = est.cov_r_theta_horizontal           # r–θ
        cov[35] = est.var_theta_horizontal_rad2                 # yaw = θ
        cov[14] = dz * dz * est.var_r_m2                        # z = z(r)
        cov[21] = cov[28] = p.sigma_gamma_rad ** 2              # roll, pitch: slope noise
        out.pose.covariance = cov
        out.twist.twist.linear.x = est.v_mps
        out.twist.twist.angular.z = est.omega_z_radps
        tcov = [0.0] * 36
        tcov[0] = (0.05 * est.v_mps) ** 2 + 1e-6                # speed input: ≈ 5 %
        tcov[35] = 1e-5                                         # bias-corrected gyro z
        out.twist.covariance = tcov
        return out

    def _publish_diag(self) -> None:
        try:
            c = self.core.counters
            now = self._now_s()
            span = max(now - self._last_diag_s, 1e-9)
            rate = (c.samples - self._imu_count_at_diag) / span
            self._imu_count_at_diag, self._last_diag_s = c.samples, now
            est = self.core.last
            st = DiagnosticStatus(name='tilt_filter', hardware_id='imu')
            if est is None or not est.initialized:
                st.level, st.message = DiagnosticStatus.WARN, 'no estimate yet'
            elif not self._gate_opened:
                st.level, st.message = DiagnosticStatus.WARN, (
                    'covariance gate closed: estimate not yet trustworthy (σ_r '
                    f'{math.sqrt(max(est.var_r_m2, 0)):.4f} > {self.params.gate_sigma_r_m:g} m '
                    f'or σ_θ > {self.params.gate_sigma_theta_rad:g} rad), tilt/odom withheld')
            elif rate < 0.5 * self.params.imu_rate_hz:
                st.level, st.message = DiagnosticStatus.WARN, f'IMU rate low ({rate:.0f} Hz)'
            elif c.samples and c.ahrs_rejected > 0.1 * c.samples:
                st.level, st.message = DiagnosticStatus.WARN, 'many accelerometer rejections'
            else:
                st.level, st.message = DiagnosticStatus.OK, 'tracking'
            vals = {'imu_rate_hz': f'{rate:.1f}', 'samples': c.samples,
                    'nonfinite': c.nonfinite, 'out_of_order': c.out_of_order, 'gaps': c.gaps,
                    'ahrs_rejected': c.ahrs_rejected, 'gated_2dof': c.gated_2dof,
                    'gated_1dof': c.gated_1dof, 'theta_row_dropped': c.theta_row_dropped,
                    'updates': c.updates, 'resets': c.resets, 'time_jumps': c.time_jumps,
                    'nis_mean': f'{c.nis_mean:.3f}',
                    'gyro_bias_radps': ' '.join(f'{b:.5f}' for b in self.core.gyro_bias_radps),
                    'bad_inputs': self.bad_inputs, 'callback_errors': self.callback_errors,
                    'published': self.published, 'speed_source': self.params.speed_source,
                    'compensate': self.params.compensate,
                    'gate': 'open' if self._gate_opened else 'closed',
                    'gate_sigma_r_m': self.params.gate_sigma_r_m,
                    'gate_sigma_theta_rad': self.params.gate_sigma_theta_rad}
            if est is not None:
                vals.update({'r_m': f'{est.r_m:.4f}',
                             'sigma_r_m': f'{math.sqrt(max(est.var_r_m2, 0)):.4f}',
                             'theta_deg': f'{math.degrees(est.theta_horizontal_rad):.2f}',
                             'theta_surface_deg': f'{math.degrees(est.theta_rad):.2f}',
                             'sigma_theta_deg':
                                 f'{math.degrees(math.sqrt(max(est.var_theta_rad2, 0))):.2f}',
                             'gamma_meas_deg': f'{math.degrees(est.gamma_meas_rad):.3f}',
                             'gamma_model_deg': f'{math.degrees(est.gamma_model_rad):.3f}',
                             'v_mps': f'{est.v_mps:.3f}'})
            st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
            arr = DiagnosticArray()
            arr.header.stamp = self.get_clock().now().to_msg()
            arr.status = [st]
            self.pub_diag.publish(arr)
        except Exception as exc:  # noqa: B902
            self._error(exc)


def main(args=None) -> int:
    return run_node(TiltFilter, args, 'tilt_filter')


if __name__ == '__main__':
    sys.exit(main())
