"""Controller node: state/odom (or tilt/odom) → cmd_vel by v = v(r̂), ω = (k − k_mem) sin θ̂ / v.

Safety (see gr_robot_control.core.controller): stale state ramps to zero, e-stop and the hard
geofence latch until ~/reset (std_srvs/Trigger), and while stopped the node keeps publishing a
zero TwistStamped at the control rate. With fallback_source tilt the node drives on tilt/odom
while state/odom is lost and says so in /diagnostics (active_source, WARN) and a log line.
The active spacetime (name, content hash, provenance) is published latched on `spacetime`;
setting the `spacetime` parameter switches it atomically after the new file validated.
"""
from __future__ import annotations

import json
import math

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from gr_common.core.paths import resolve_config
from gr_common.ros.params import ConfigError, quiet_pub, quiet_sub, run_node, \
    SchemaParameters
from gr_common.ros.qos_guard import EstopInput
from gr_membrane_model.core.membrane_profile import load_membrane_named
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.controller import (ControlLaw, Controller, ControllerConfig,
                                              LEAD_AUTO, Mode, turning_reach)
from gr_robot_control.core.robot import load_robot
from gr_tracking_bridge.core.state_estimator import yaw_from_quaternion
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger

CMD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def load_law(cfg: ControllerConfig) -> tuple[ControlLaw, object]:
    """Spacetime + membrane + robot of a config, all validated; errors name the file and field."""
    tables = load_spacetime(resolve_config('spacetimes', cfg.spacetime))
    membrane = load_membrane_named(cfg.membrane)
    robot = load_robot(resolve_config('robots', cfg.robot))
    return ControlLaw(tables, membrane), robot


def _jsonable(value):
    tolist = getattr(value, 'tolist', None)
    return tolist() if callable(tolist) else str(value)


def spacetime_fact(law: ControlLaw) -> str:
    t = law.tables
    prov = {k[len('spacetime.provenance.'):]: v for k, v in t.params.items()
            if k.startswith('spacetime.provenance.')}
    # The full parameters travel with the fact, so a bag holds the spacetime it was meant to
    # realise even where the file is not installed (gr-analyze rebuilds the tables from them).
    return json.dumps({'name': t.name, 'content_hash': t.content_hash(), 'provenance': prov,
                       'r_min_m': t.r_min_m, 'r_max_m': t.r_max_m,
                       'membrane': law.membrane.name, 'parameters': dict(t.params)},
                      sort_keys=True, default=_jsonable)


class ControllerNode(Node):
    """The k(r)/v(r) controller with its safety layer."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self.params = SchemaParameters(self, ControllerConfig, apply=self._apply,
                                       prepare=self._prepare)
        cfg = self.params.config
        try:
            law, robot = load_law(cfg)
        except (ValueError, OSError) as exc:
            raise ConfigError(str(exc)) from None
        self.core = Controller(cfg, law, robot)
        self.pub_cmd = self.create_publisher(TwistStamped, 'cmd_vel', CMD_QOS,
                                             event_callbacks=quiet_pub())
        self.pub_wheels = self.create_publisher(Float64MultiArray, 'wheel_speeds', CMD_QOS,
                                                event_callbacks=quiet_pub())
        self.pub_spacetime = self.create_publisher(String, 'spacetime', LATCHED_QOS)
        # true while latched (e-stop, geofence, e-stop heartbeat): zero until ~/reset. Latched,
        # so any tool confirms a stop by reading it (gr-estop waits for it; ros2 topic echo
        # --qos-durability transient_local --once estop/latched)
        self.pub_latched = self.create_publisher(Bool, 'estop/latched', LATCHED_QOS)
        self._latched_said: bool | None = None
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        state_qos = QoSProfile(depth=qos_profile_sensor_data.depth,
                               reliability=qos_profile_sensor_data.reliability,
                               durability=qos_profile_sensor_data.durability,
                               history=qos_profile_sensor_data.history)
        events = quiet_sub()
        if cfg.use_qos_deadline and cfg.state_source == 'mocap':
            state_qos.deadline = Duration(seconds=max(cfg.state_timeout_s, 0.1))
            events = quiet_sub(deadline=self._on_deadline)
        self.sub_state = self.create_subscription(
            Odometry, 'state/odom', lambda m: self._on_state(m, 'mocap'), state_qos,
            event_callbacks=events)
        self.sub_tilt = self.create_subscription(
            Odometry, 'tilt/odom', lambda m: self._on_state(m, 'tilt'), qos_profile_sensor_data,
            event_callbacks=quiet_sub())
        # every publisher kind reaches it: reliable or best effort, volatile or latched
        # (on a sim clock no settling hold: the simulated robot starts moving by itself, and a
        # wall-time hold would change an accelerated run's start; visible latched publishers
        # are still waited for)
        # (wall clock: estop_settle_s, and a visible latched publisher's history waited for up
        # to 1.5 s longer, EstopInput.MAX_HOLD_S - SETTLE_S)
        sim_time = bool(self.get_parameter('use_sim_time').value)
        self.estop_input = EstopInput(
            self, self._on_estop, settle_s=0.0 if sim_time else cfg.estop_settle_s,
            max_hold_s=None if sim_time else
            cfg.estop_settle_s + EstopInput.MAX_HOLD_S - EstopInput.SETTLE_S)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.timer = self.create_timer(1.0 / cfg.control_rate_hz, self._on_timer)
        self.diag_timer = self.create_timer(cfg.diagnostics_period_s, self._diagnostics)
        self.deadline_misses = 0
        self.commands = 0
        self.first_command_s: float | None = None
        self._next_due_ns = 0
        self._last_estimate_step_ns: int | None = None   # trigger event: watchdog reference
        self._last_estimate_rx_ns: int | None = None     # trigger state: watchdog reference
        self.estimate_steps = 0     # steps an estimate triggered (event/state), not the timer
        self._cmd_msg = TwistStamped()           # reused: publish() serialises it at once
        self._last_mode = None
        self._publish_spacetime()
        self._say_latched(False)
        self._check_reach()
        self.get_logger().info(
            f'controller: spacetime {law.tables.name} [{law.tables.r_min_m:g}, '
            f'{law.tables.r_max_m:g}] m, membrane {law.membrane.name}, robot {robot.name}, '
            f'{cfg.control_rate_hz:g} Hz, state from {cfg.state_source}'
            + (f' (fallback {cfg.fallback_source})' if cfg.fallback_source != 'none' else ''))

    # --- parameters -----------------------------------------------------------------------
    def _prepare(self, cfg: ControllerConfig, changed: set):
        if changed & {'spacetime', 'membrane', 'robot'}:
            return load_law(cfg)   # raises → change rejected, old spacetime kept
        return None

    def _apply(self, cfg: ControllerConfig, changed: set, prepared) -> None:
        self.core.set_config(cfg)
        if prepared is not None:
            law, robot = prepared
            self.core.robot = robot
            self.core.set_law(law)
            self._publish_spacetime()
            self._check_reach()
            self.get_logger().info(f'spacetime switched to {law.tables.name} '
                                   f'({law.tables.content_hash()[:12]})')
        if 'control_rate_hz' in changed:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / cfg.control_rate_hz, self._on_timer)

    def _check_reach(self) -> None:
        """Warn once per law where the robot cannot turn as the spacetime and membrane ask."""
        self.reach = turning_reach(self.core.law, self.core.robot)
        if not self.reach.ok:
            self.get_logger().warning(
                f'{self.core.law.tables.name} on {self.core.law.membrane.name} with robot '
                f'{self.core.robot.name}: {self.reach.describe()}; there the wheels saturate and '
                'orbits leave the programmed spacetime')

    def _publish_spacetime(self) -> None:
        self.pub_spacetime.publish(String(data=spacetime_fact(self.core.law)))

    # --- inputs ---------------------------------------------------------------------------
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_state(self, msg: Odometry, source: str) -> None:
        sel = self.core.selector
        was = sel.active
        now_ns = self.get_clock().now().nanoseconds    # one clock read per message
        now_s = now_ns * 1e-9
        var_r = msg.pose.covariance[0]
        if not sel.accept(source, now_s, math.sqrt(var_r) if var_r >= 0.0 else math.nan):
            return
        if sel.active != was:
            self._log_source_switch(was)
        try:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
            if source == 'mocap':
                r = math.hypot(p.x, p.y)
                theta = yaw - math.atan2(p.y, p.x)
            else:
                r, theta = p.x, yaw
            known = msg.twist.covariance[0] < 1e5   # the state node's "no velocity yet"
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            ok = self.core.update_state(now_s, r, theta,
                                        msg.twist.twist.linear.x if known else None,
                                        msg.twist.twist.angular.z if known else 0.0,
                                        stamp_s=stamp if stamp > 0.0 else None,
                                        pose=(p.x, p.y, yaw) if source == 'mocap' else None)
        except Exception as exc:  # noqa: B902 - never raise from a callback
            ok = False
            self.core.safety.dropped_inputs += 1
            self.get_logger().error(f'state handling failed: {exc!r}',
                                    throttle_duration_sec=1.0)
        if not ok:
            self.get_logger().warning('non-finite state dropped', throttle_duration_sec=1.0)
        elif self.params.config.trigger == 'event':
            self._control(now_ns)     # every fresh estimate: no timer phase in the delay
            self._last_estimate_step_ns = now_ns
            self.estimate_steps += 1
        elif self.params.config.trigger == 'state':
            period_ns = int(round(1e9 / self.params.config.control_rate_hz))
            self._last_estimate_rx_ns = now_ns
            # The estimate's own time (its stamp) decides which control instant it reaches: in
            # the lockstep sim the plant may have ticked on while an older estimate was still
            # in flight, and stepping that one at the clock's instant made two runs differ by
            # the executor's order. An estimate a control period or more behind the clock (a
            # replayed bag's clock, a stamp by another clock) or unstamped: the clock decides.
            st = msg.header.stamp
            t_ns = st.sec * 1_000_000_000 + st.nanosec
            if not 0 <= now_ns - t_ns < period_ns:
                t_ns = now_ns
            # (or the clock jumped backwards: without this the loop would stay silent until
            # the clock caught up with the old due time)
            if t_ns >= self._next_due_ns or t_ns < self._next_due_ns - 2 * period_ns:
                self._next_due_ns = (t_ns // period_ns + 1) * period_ns
                self._control(now_ns)
                self.estimate_steps += 1

    def _log_source_switch(self, was: str) -> None:
        sel = self.core.selector
        topic = {'mocap': 'state/odom', 'tilt': 'tilt/odom'}
        if sel.on_fallback:
            self.get_logger().warning(
                f'{sel.primary} state lost for > {sel.switch_after_s:g} s: driving on the '
                f'{sel.active} fallback ({topic[sel.active]}) until {sel.primary} returns',
                throttle_duration_sec=1.0)
        else:
            self.get_logger().warning(
                f'{sel.active} state back: driving on {topic[sel.active]} again (was {was})',
                throttle_duration_sec=1.0)

    def _on_deadline(self, _info) -> None:
        self.deadline_misses += 1
        if not self.core.selector.on_fallback:   # the fallback's freshness is checked by age
            self.core.safety.note_deadline_missed()

    def _on_estop(self, engaged: bool) -> None:
        was = self.core.safety.latched_reason
        self.core.safety.note_estop(self._now_s(), engaged)
        if engaged and not was:
            self.get_logger().warning('e-stop engaged: stopped until ~/reset')
            self._control()   # the zero command now, not at the next control instant

    def _on_reset(self, _req, resp):
        was = self.core.safety.latched_reason
        self.core.reset()
        resp.success = True
        resp.message = f'cleared: {was}' if was else 'nothing latched'
        self.get_logger().info(f'reset: {resp.message}')
        return resp

    # --- the loop -------------------------------------------------------------------------
    def _on_timer(self) -> None:
        if self.params.config.trigger == 'event':
            # a watchdog: step only when no estimate has stepped the loop for a control period
            # (a silent input then ramps to zero and keeps publishing zero at the control rate)
            period_ns = int(round(1e9 / self.params.config.control_rate_hz))
            now_ns = self.get_clock().now().nanoseconds
            last = self._last_estimate_step_ns
            if last is not None and 0 <= now_ns - last < period_ns:
                return
            self._control(now_ns)
            return
        if self.params.config.trigger == 'state':
            # the state trigger commands each control instant; the timer covers silence (no
            # estimate for two control periods, or the clock jumped back past the last one)
            period_ns = int(round(1e9 / self.params.config.control_rate_hz))
            now_ns = self.get_clock().now().nanoseconds
            last = self._last_estimate_rx_ns
            if last is not None and 0 <= now_ns - last < 2 * period_ns:
                return
        self._control()

    def _control(self, now_ns: int | None = None) -> None:
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
        try:
            cmd = self.core.step(now_ns * 1e-9)
            v, w = cmd.v_mps, cmd.omega_radps
            mode, reason = cmd.mode, cmd.reason
            left, right = cmd.left_radps, cmd.right_radps
        except Exception as exc:  # noqa: B902 - any failure commands zero
            v = w = left = right = 0.0
            mode, reason = Mode.LATCHED, f'controller step failed: {exc!r}'
            self.core.safety.latch(reason)
        if mode is not Mode.LATCHED and self.commands == 0 and not self.estop_input.ready():
            mode = Mode.WAITING   # a latched e-stop may still be on its way: do not move yet
        if mode is Mode.WAITING:
            self._last_mode = mode
            return   # nothing commanded yet: stay silent (the motor watchdog holds the robot)
        if mode != self._last_mode:
            if mode in (Mode.LATCHED, Mode.STALE, Mode.SOFT):
                self.get_logger().warning(f'{mode.value}: {reason}')
            else:
                self.get_logger().info(f'mode {mode.value}')
            self._last_mode = mode
        msg = self._cmd_msg
        msg.header.stamp = TimeMsg(sec=now_ns // 1_000_000_000, nanosec=now_ns % 1_000_000_000)
        msg.header.frame_id = self.params.config.frame_id
        msg.twist.linear.x = float(v)
        msg.twist.angular.z = float(w)
        self.pub_cmd.publish(msg)
        if self.commands == 0:
            self.first_command_s = now_ns * 1e-9
        self.commands += 1
        if self.params.config.publish_wheel_speeds:
            self.pub_wheels.publish(Float64MultiArray(data=[float(left), float(right)]))
        self._say_latched(mode is Mode.LATCHED)   # after the zero command it confirms

    def _say_latched(self, latched: bool) -> None:
        """Publish estop/latched when it changes (after the zero command that latched)."""
        if latched != self._latched_said:
            self._latched_said = latched
            self.pub_latched.publish(Bool(data=latched))

    def _lead_s(self) -> float:
        lead = self.core.config.lead_s
        return self.core.auto_lead_s() if lead == LEAD_AUTO else lead

    def _diagnostics(self) -> None:
        c = self.core
        mode, reason = c.safety.mode(self._now_s(), c.r_m)
        st = DiagnosticStatus(name='controller', hardware_id=c.law.tables.name)
        st.level = {Mode.RUN: DiagnosticStatus.OK, Mode.SOFT: DiagnosticStatus.WARN,
                    Mode.WAITING: DiagnosticStatus.WARN, Mode.STALE: DiagnosticStatus.WARN,
                    Mode.LATCHED: DiagnosticStatus.ERROR}[mode]
        st.message = f'{mode.value}{": " + reason if reason else ""}'
        sel = c.selector
        if sel.on_fallback:
            st.level = max(st.level, DiagnosticStatus.WARN)
            age = sel.primary_age_s(self._now_s())
            st.message += (f'{"; " if reason else ": "}on {sel.active} fallback, {sel.primary} '
                           f'state lost ({"never" if age is None else f"{age:.2f} s"})')
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('spacetime', c.law.tables.name), ('content_hash', c.law.tables.content_hash()),
            ('r_m', 'none' if c.r_m is None else f'{c.r_m:.4f}'),
            ('active_source', sel.active), ('fallback_source', c.config.fallback_source),
            ('source_switches', sel.switches), ('fallback_untrusted', sel.untrusted),
            ('dropped_inputs', c.safety.dropped_inputs),
            ('deadline_misses', self.deadline_misses), ('commands', self.commands),
            ('trigger', c.config.trigger), ('lead_s', f'{self._lead_s():.4f}'),
            ('estimate_steps', self.estimate_steps),
            ('turning_reach', 'ok' if self.reach.ok else self.reach.describe()))]
        st.values += [KeyValue(key=k, value=v) for k, v in realization_values(c.realization)]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [st]
        self.pub_diag.publish(msg)


def realization_values(est) -> list[tuple[str, str]]:
    """/diagnostics keys of the closed-loop realization estimate (core/realization.py)."""
    if est is None:
        return [('realization', 'off')]
    e, sig = est.estimate, est.sigmas()
    return [('realization', 'on' if est.updates else 'learning'),
            ('realization_updates', str(est.updates)),
            ('speed_scale', f'{e.speed_scale:.5f}'),
            ('speed_scale_sigma', f'{sig["speed_scale"]:.2g}'),
            ('yaw_scale', f'{e.yaw_scale:.5f}'), ('yaw_scale_sigma', f'{sig["yaw_scale"]:.2g}'),
            ('curvature_bias_per_m', f'{e.curvature_bias_per_m:+.5f}'),
            ('membrane_turn_scale', f'{e.membrane_turn_scale:.5f}'),
            ('membrane_turn_scale_sigma', f'{sig["membrane_turn_scale"]:.2g}'),
            ('extra_delay_s', f'{e.extra_delay_s:+.5f}'),
            ('speed_beta_mps_per_radps', f'{e.beta_mps_per_radps:+.2e}')]


def main(args=None) -> int:
    return run_node(ControllerNode, args, 'controller')


if __name__ == '__main__':
    raise SystemExit(main())
