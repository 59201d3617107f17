"""Calibration run node: plays the calibration routine as cmd_vel, in place of the controller.

The graph's driver while calibrating (`gr-bringup sim|hardware --calibration-run`, `gr-demo
--calibrate`): from the first fresh state/odom pose it holds still for start_delay_s, then
drives the routine of `gr_tracking_bridge.core.calibration_routine` from where the robot stands,
following its planned path (core/calibration_run.py), and stops at its end. E-stop (any
publisher, latched), the hard geofence on state/odom and a stale state during the run stop it
and latch until the node is restarted (a half-played routine is no calibration).

Topics (relative to the namespace): in state/odom (Odometry, sensor QoS: any publisher),
estop (Bool, every QoS: `gr_common.ros.qos_guard.EstopInput`); out cmd_vel (TwistStamped,
reliable depth 1, as the controller), wheel_speeds (Float64MultiArray [left, right] rad/s,
with publish_wheel_speeds), estop/latched (Bool, latched: gr-estop confirms on it),
calibration/status (String JSON, latched: phase, reason, progress, routine time and
duration, start pose, the routine's arguments) and /diagnostics.
"""
from __future__ import annotations

import json

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_common.ros.params import ConfigError, quiet_pub, quiet_sub, run_node, \
    SchemaParameters
from gr_common.ros.qos_guard import EstopInput
from gr_membrane_model.core.membrane_profile import load_membrane_named
from gr_robot_control.core.calibration_run import CalibrationRun, CalibrationRunConfig, Phase
from gr_robot_control.core.robot import load_robot
from gr_tracking_bridge.core.state_estimator import yaw_from_quaternion
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64MultiArray, String

CMD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CalibrationRunNode(Node):
    """The routine player (module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('calibration_run', **kwargs)
        self.params = SchemaParameters(self, CalibrationRunConfig)
        cfg = self.params.config
        try:
            robot = load_robot(resolve_config('robots', cfg.robot))
            membrane = load_membrane_named(cfg.membrane)
            self.core = CalibrationRun(cfg, robot, membrane)
        except (ValueError, OSError) as exc:
            raise ConfigError(str(exc)) from None
        self.pub_cmd = self.create_publisher(TwistStamped, 'cmd_vel', CMD_QOS,
                                             event_callbacks=quiet_pub())
        self.pub_wheels = self.create_publisher(Float64MultiArray, 'wheel_speeds', CMD_QOS,
                                                event_callbacks=quiet_pub())
        self.pub_latched = self.create_publisher(Bool, 'estop/latched', LATCHED_QOS)
        self.pub_status = self.create_publisher(String, 'calibration/status', LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        state_qos = QoSProfile(depth=qos_profile_sensor_data.depth,
                               reliability=qos_profile_sensor_data.reliability,
                               durability=qos_profile_sensor_data.durability,
                               history=qos_profile_sensor_data.history)
        self.create_subscription(Odometry, 'state/odom', self._on_state, state_qos,
                                 event_callbacks=quiet_sub())
        sim_time = bool(self.get_parameter('use_sim_time').value)
        self.estop_input = EstopInput(
            self, self._on_estop, settle_s=0.0 if sim_time else cfg.estop_settle_s,
            max_hold_s=None if sim_time else
            cfg.estop_settle_s + EstopInput.MAX_HOLD_S - EstopInput.SETTLE_S)
        self._period_ns = int(round(1e9 / cfg.control_rate_hz))
        self._next_due_ns = 0
        self._last_rx_ns: int | None = None
        self.commands = 0
        self.first_command_s: float | None = None
        self.done_at_s: float | None = None
        self._cmd_msg = TwistStamped()
        self._last_phase: Phase | None = None
        self._latched_said: bool | None = None
        self._status_due_ns = 0
        self.timer = self.create_timer(1.0 / cfg.control_rate_hz, self._on_timer)
        self.create_timer(cfg.status_period_s, self._diagnostics)
        self._say_latched(False)
        self._publish_status(0)
        self.get_logger().info(
            f'calibration_run: robot {robot.name}, membrane {cfg.membrane}, '
            f'{cfg.repeats} repeat(s), speeds {list(cfg.speeds_mps)} m/s, spins '
            f'{list(cfg.spin_radps)} rad/s, {cfg.control_rate_hz:g} Hz ({cfg.trigger}); '
            'starts once state/odom is fresh')

    # --- inputs ---------------------------------------------------------------------------
    def _on_state(self, msg: Odometry) -> None:
        now_ns = self.get_clock().now().nanoseconds
        try:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            ok = self.core.note_state(now_ns * 1e-9, float(p.x), float(p.y),
                                      yaw_from_quaternion(q.x, q.y, q.z, q.w))
        except Exception as exc:  # noqa: B902 - never raise from a callback
            ok = False
            self.core.dropped_inputs += 1
            self.get_logger().error(f'state handling failed: {exc!r}',
                                    throttle_duration_sec=1.0)
        if not ok:
            self.get_logger().warning('non-finite state dropped', throttle_duration_sec=1.0)
            return
        if self.core.phase is Phase.STOPPED and self._last_phase is not Phase.STOPPED:
            self._command(now_ns)          # the geofence latched: zero now
            return
        if self.params.config.trigger == 'state':
            self._last_rx_ns = now_ns
            st = msg.header.stamp
            t_ns = st.sec * 1_000_000_000 + st.nanosec
            if not 0 <= now_ns - t_ns < self._period_ns:
                t_ns = now_ns
            if t_ns >= self._next_due_ns or t_ns < self._next_due_ns - 2 * self._period_ns:
                self._next_due_ns = (t_ns // self._period_ns + 1) * self._period_ns
                self._command(now_ns)

    def _on_estop(self, engaged: bool) -> None:
        if engaged and self.core.phase is not Phase.STOPPED:
            self.core.note_estop(True)
            self.get_logger().warning('e-stop engaged: calibration run stopped (latched; '
                                      'restart the node to run it again)')
            self._command(self.get_clock().now().nanoseconds)

    # --- the loop -------------------------------------------------------------------------
    def _on_timer(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self.params.config.trigger == 'state':
            last = self._last_rx_ns
            if last is not None and 0 <= now_ns - last < 2 * self._period_ns:
                return        # the state trigger commands; the timer covers silence
        self._command(now_ns)

    def _command(self, now_ns: int) -> None:
        t_s = now_ns * 1e-9
        try:
            cmd = self.core.step(t_s)
            v, w, left, right = cmd.v_mps, cmd.omega_radps, cmd.left_radps, cmd.right_radps
        except Exception as exc:  # noqa: B902 - any failure commands zero and latches
            v = w = left = right = 0.0
            self.core.stop(f'calibration step failed: {exc!r}')
        phase = self.core.phase
        if phase is not Phase.STOPPED and self.commands == 0 and (
                phase is Phase.WAITING or not self.estop_input.ready()):
            if phase is not Phase.WAITING:     # hold the start until the e-stop is known
                self.core.phase, self.core.fresh_since_t = Phase.WAITING, None
            self._note_phase(t_s)
            return     # nothing commanded yet: silent (the motor watchdog holds the robot)
        msg = self._cmd_msg
        msg.header.stamp = TimeMsg(sec=now_ns // 1_000_000_000, nanosec=now_ns % 1_000_000_000)
        msg.header.frame_id = self.params.config.frame_id
        msg.twist.linear.x = float(v)
        msg.twist.angular.z = float(w)
        self.pub_cmd.publish(msg)
        if self.params.config.publish_wheel_speeds:
            self.pub_wheels.publish(Float64MultiArray(data=[float(left), float(right)]))
        if self.commands == 0:
            self.first_command_s = t_s
        self.commands += 1
        self._say_latched(phase is Phase.STOPPED)     # after the zero command that latched
        self._note_phase(t_s)
        if phase is Phase.RUNNING and now_ns >= self._status_due_ns:
            self._status_due_ns = now_ns + int(self.params.config.status_period_s * 1e9)
            self._publish_status(t_s)

    def _note_phase(self, t_s: float) -> None:
        phase = self.core.phase
        if phase is self._last_phase:
            return
        self._last_phase = phase
        c = self.core
        if phase is Phase.RUNNING:
            x, y, yaw = c.start_pose
            self.get_logger().info(f'routine started at ({x:.3f}, {y:.3f}) m, yaw {yaw:.3f} '
                                   f'rad: {c.routine.duration_s:.1f} s')
        elif phase is Phase.DONE:
            self.done_at_s = t_s
            self.get_logger().info(f'routine done ({c.routine.duration_s:.1f} s, largest '
                                   f'tracking error {c.max_tracking_error_m * 1e3:.1f} mm): '
                                   'commanding zero')
        elif phase is Phase.STOPPED:
            self.get_logger().warning(f'calibration run stopped: {c.reason}')
        else:
            self.get_logger().info(f'phase {phase.value}')
        self._publish_status(t_s)

    def status(self, t_s: float) -> dict:
        c = self.core
        return {'phase': c.phase.value, 'reason': c.reason,
                'progress': round(c.progress(t_s), 4),
                'routine_t_s': round(t_s - c.start_t, 3) if c.start_t is not None else 0.0,
                'duration_s': c.duration_s, 'start_time_s': c.start_t,
                'start_pose': list(c.start_pose) if c.start_pose else None,
                'max_tracking_error_m': round(c.max_tracking_error_m, 5),
                'routine': {k: (list(v) if isinstance(v, tuple) else v)
                            for k, v in self.params.config.routine_arguments().items()}}

    def _publish_status(self, t_s: float) -> None:
        self.pub_status.publish(String(data=json.dumps(self.status(t_s), sort_keys=True)))

    def _say_latched(self, latched: bool) -> None:
        if latched != self._latched_said:
            self._latched_said = latched
            self.pub_latched.publish(Bool(data=latched))

    def _diagnostics(self) -> None:
        c = self.core
        t_s = self.get_clock().now().nanoseconds * 1e-9
        st = DiagnosticStatus(name='calibration_run', hardware_id=c.robot.name)
        st.level = {Phase.WAITING: DiagnosticStatus.WARN, Phase.HOLDING: DiagnosticStatus.OK,
                    Phase.RUNNING: DiagnosticStatus.OK, Phase.DONE: DiagnosticStatus.OK,
                    Phase.STOPPED: DiagnosticStatus.ERROR}[c.phase]
        st.message = c.phase.value + (f': {c.reason}' if c.reason else '')
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('progress', f'{c.progress(t_s):.3f}'), ('commands', self.commands),
            ('dropped_inputs', c.dropped_inputs),
            ('max_tracking_error_m', f'{c.max_tracking_error_m:.4f}'),
            ('duration_s', 'none' if c.duration_s is None else f'{c.duration_s:.2f}'))]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [st]
        self.pub_diag.publish(msg)


def main(args=None) -> int:
    return run_node(CalibrationRunNode, args, 'calibration_run')


if __name__ == '__main__':
    raise SystemExit(main())
