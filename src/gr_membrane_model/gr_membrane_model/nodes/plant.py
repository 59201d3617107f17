"""Simulated plant node: the robot on the membrane, driven by cmd_vel (or wheel_speeds).

Publishes mocap/pose (PoseStamped, frame `membrane`, sensor QoS), imu/data (sensor_msgs/Imu,
REP 145), sim/ground_truth (Odometry) and, when `use_sim_time` is true, /clock: then the plant
owns time, advancing one tick of 1/mocap_rate_hz sim seconds every 1/(mocap_rate_hz ·
real_time_factor) wall seconds, and stamps everything with the sim time.
"""
from __future__ import annotations

import math
import time

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from gr_common.core.paths import resolve_config
from gr_common.ros.params import ConfigError, quiet_pub, quiet_sub, run_node, \
    SchemaParameters
from gr_membrane_model.core.membrane_profile import load_membrane_named
from gr_membrane_model.core.plant import PlantConfig, PlantSim, read_wheel_geometry
from gr_membrane_model.core.truth import load_truth_named
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray

CMD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def _stamp(t_s: float):
    ns = int(round(t_s * 1e9))
    if ns < 0:
        return Time(nanoseconds=ns).to_msg()   # raises as rclpy does
    # the same message as rclpy's Time(...).to_msg(), without its objects (a hot path)
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Plant(Node):
    """The simulated robot: cmd_vel in, mocap/pose, imu/data, sim/ground_truth, /clock out."""

    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        self.params = SchemaParameters(self, PlantConfig)
        cfg = self.params.config
        try:
            membrane = load_membrane_named(cfg.membrane)
            wheels = read_wheel_geometry(resolve_config('robots', cfg.robot))
            driver = (read_wheel_geometry(resolve_config('robots', cfg.driver_robot))
                      if cfg.driver_robot else None)
            truth = load_truth_named(cfg.truth)
        except (ValueError, OSError) as exc:
            raise ConfigError(str(exc)) from None
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        self.sim = PlantSim(cfg, membrane, wheels, truth, driver)
        self._imu = None
        if cfg.imu_rate_hz > 0:
            try:
                from gr_membrane_model.core.imu_model import ImuNoise, ImuSimulator
                noise = ImuNoise(accel_noise_mps2=cfg.imu_accel_noise_mps2,
                                 gyro_noise_radps=cfg.imu_gyro_noise_radps,
                                 accel_bias_mps2=(cfg.imu_accel_bias_mps2,) * 3,
                                 gyro_bias_radps=(cfg.imu_gyro_bias_radps,) * 3,
                                 accel_range_mps2=math.inf, gyro_range_radps=math.inf,
                                 seed=cfg.seed)
                # the true IMU on the true membrane (PlantSim.imu, the fallback, does the same)
                self._imu = ImuSimulator(self.sim.membrane, noise,
                                         mount_rpy_rad=truth.imu_mount_rpy_rad)
            except ImportError:   # fallback: the plant's own finite-difference IMU
                self._imu = None
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._driven_clocks = []
        self._started = False
        self._commanded = False
        self._precommand_released = False
        self._blocked = False
        self._last_tick_wall = 0.0
        self._tick_wall_s = 1.0 / (cfg.mocap_rate_hz * cfg.real_time_factor)
        self._wait_since = None
        self.lockstep_timeouts = 0
        self._t0_wall_s = None
        self.pub_pose = self.create_publisher(PoseStamped, 'mocap/pose', qos_profile_sensor_data,
                                              event_callbacks=quiet_pub())
        self.pub_imu = self.create_publisher(Imu, 'imu/data', qos_profile_sensor_data,
                                             event_callbacks=quiet_pub())
        self.pub_truth = self.create_publisher(Odometry, 'sim/ground_truth', 10,
                                               event_callbacks=quiet_pub())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_clock = (self.create_publisher(ClockMsg, '/clock', 10,
                                                event_callbacks=quiet_pub())
                          if self.sim_time else None)
        self.sub_cmd = self.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd, CMD_QOS,
                                                event_callbacks=quiet_sub())
        self.create_subscription(Float64MultiArray, 'wheel_speeds', self._on_wheels, CMD_QOS,
                                 event_callbacks=quiet_sub())
        self.rejected_commands = 0
        self._ticks = 0
        self._pose_msg = PoseStamped()    # reused: publish() serialises it at once
        self._truth_msg = Odometry()
        self._imu_msg = Imu()
        self._imu_cov = None
        self._imu_next_s = 0.0
        self._truth_next_s = 0.0
        self._prev_v = self.sim.y[3]
        period = 1.0 / cfg.mocap_rate_hz
        if self.sim_time:
            self.sim.t_s = 0.0
            self._publish_clock()
            self.timer = self.create_timer(period / cfg.real_time_factor, self._tick,
                                           clock=self._wall)
        else:
            self.sim.t_s = self._now_s()
            if self.sim.cmd_stamp_s is not None:
                self.sim.cmd_stamp_s = self.sim.t_s
            self.timer = self.create_timer(period, self._tick)
        self.diag_timer = self.create_timer(1.0, self._diagnostics, clock=self._wall)
        self.get_logger().info(
            f'plant: membrane {membrane.name}, mocap {cfg.mocap_rate_hz:g} Hz, imu '
            f'{cfg.imu_rate_hz:g} Hz, start ({cfg.initial_x_m:g}, {cfg.initial_y_m:g}) m yaw '
            f'{cfg.initial_yaw_rad:.3f} rad v {cfg.initial_v_mps:g} m/s, '
            + (f'sim time x{cfg.real_time_factor:g}' if self.sim_time else 'wall time')
            + ('' if truth.is_nominal else f', truth {truth.source} (not the files)')
            + (f', driver robot {cfg.driver_robot}' if cfg.driver_robot else ''))

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # --- inputs ---------------------------------------------------------------------------
    def _cmd_stamp_s(self, msg) -> float:
        s = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        return s if s > 0 else self.sim.t_s     # unstamped: treat as fresh (diff_drive does)

    def _on_cmd(self, msg: TwistStamped) -> None:
        self._commanded = True
        if not self.sim.set_command(msg.twist.linear.x, msg.twist.angular.z,
                                    self._cmd_stamp_s(msg)):
            self._reject('non-finite cmd_vel dropped')
        if self._blocked and time.monotonic() - self._last_tick_wall >= self._tick_wall_s:
            self._tick()    # lockstep: the awaited command is here, do not wait for the timer

    def _on_wheels(self, msg: Float64MultiArray) -> None:
        data = list(msg.data)
        if len(data) != 2 or not self.sim.set_wheel_command(data[0], data[1], self.sim.t_s):
            self._reject(f'wheel_speeds must be 2 finite numbers, got {data!r:.60}')

    def _reject(self, why: str) -> None:
        self.rejected_commands += 1
        self.get_logger().warning(why, throttle_duration_sec=1.0)

    # --- the tick -------------------------------------------------------------------------
    def drive_clocks(self, nodes) -> None:
        """In-process: set these nodes' sim clocks directly at each tick (their /clock
        subscriptions are dropped). Same time values as /clock, without a DDS round trip per
        node; this is what lets the in-process sim run several times faster than real time."""
        for node in nodes:
            # (the plant's own clock too: otherwise it takes its own /clock through the executor
            # on every tick; /clock is still published whenever something outside listens)
            if node.get_clock() in self._driven_clocks or \
                    not node.get_clock().ros_time_is_active:
                continue
            node._time_source.detach_node()
            clock = node.get_clock()
            clock.set_ros_time_override(Time(nanoseconds=self.sim.t_ns,
                                             clock_type=clock.clock_type))
            self._driven_clocks.append(clock)

    def _publish_clock(self) -> None:
        if self._driven_clocks:
            t = Time(nanoseconds=self.sim.t_ns, clock_type=ClockType.ROS_TIME)
            for clock in self._driven_clocks:
                clock.set_ros_time_override(t)
        if self.pub_clock.get_subscription_count() > 0:
            msg = ClockMsg()
            msg.clock = _stamp(self.sim.t_s)
            self.pub_clock.publish(msg)

    def _tick(self) -> None:
        try:
            self._step()
        except Exception as exc:  # noqa: B902 - a callback never raises; stop the robot
            self.sim.cmd = (0.0, 0.0)
            self.get_logger().error(f'plant step failed: {exc!r}', throttle_duration_sec=1.0)

    def _connected(self) -> bool:
        """Sim time starts once mocap/pose has a reader and cmd_vel a writer (at most 10 s
        wall after start), so DDS discovery does not eat the first sim seconds open loop."""
        if self._started:
            return True
        if self._t0_wall_s is None:
            self._t0_wall_s = time.monotonic()
        if (self.pub_pose.get_subscription_count() > 0
                and self.sub_cmd.get_publisher_count() > 0) \
                or time.monotonic() - self._t0_wall_s > 10.0:
            self._started = True
        return self._started

    def _waiting_for_command(self, cfg) -> bool:
        """Lockstep: hold the tick until the command of the latest control instant arrived.

        Also before the first command, so the controller engages at the same tick in every run
        (how far the plant had run ahead while the first estimates were in flight depended on
        the executor); a controller that stays silent for lockstep_timeout_s (no velocity
        estimate yet, or none at all) releases the plant until its first command."""
        if not self._commanded and self._precommand_released:
            return False
        period_ns = int(round(1e9 / cfg.lockstep_rate_hz))
        # the latest control instant the published poses' stamps (capture time, mocap_latency_s
        # behind) have reached: the controller commands it when its estimate arrives
        due_ns = ((self.sim.t_ns - int(round(cfg.mocap_latency_s * 1e9))) // period_ns) \
            * period_ns
        stamp_ns = int(round((self.sim.cmd_stamp_s or 0.0) * 1e9))
        if stamp_ns >= due_ns:
            self._wait_since = None
            return False
        now = time.monotonic()
        if self._wait_since is None:
            self._wait_since = now
        if now - self._wait_since > cfg.lockstep_timeout_s:
            if not self._commanded:
                self._precommand_released = True
            else:
                self.lockstep_timeouts += 1
            self._wait_since = None
            return False
        return True

    def _step(self) -> None:
        cfg = self.params.config
        if self.sim_time and not self._connected():
            return
        self._blocked = bool(self.sim_time and cfg.lockstep_rate_hz > 0
                             and self._waiting_for_command(cfg))
        if self._blocked:
            return
        self._last_tick_wall = time.monotonic()
        if not self.sim_time:
            # wall mode: keep sim time on the node clock (ticks may jitter; integrate nominal dt)
            self.sim.t_s = max(self.sim.t_s, self._now_s() - self.sim.dt_s)
        self.sim.tick()
        self._ticks += 1
        t = self.sim.t_s
        if self.sim_time:
            self._publish_clock()
        msg = self._pose_msg
        for t_cap, x, y, z, q in self.sim.mocap():
            msg.header.stamp = _stamp(t_cap)
            msg.header.frame_id = cfg.frame_id
            p = msg.pose.position
            p.x, p.y, p.z = x, y, z
            o = msg.pose.orientation
            o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
            self.pub_pose.publish(msg)
        if t + 1e-9 >= self._truth_next_s:
            self._truth_next_s = max(self._truth_next_s + 1.0 / cfg.ground_truth_rate_hz, t)
            if self.pub_truth.get_subscription_count() > 0:
                self._publish_truth()
        if cfg.imu_rate_hz > 0 and t + 1e-9 >= self._imu_next_s:
            dt = 1.0 / cfg.imu_rate_hz
            self._imu_next_s = max(self._imu_next_s + dt, t)
            if self.pub_imu.get_subscription_count() > 0:
                self._publish_imu(dt)
            else:
                self._prev_v = float(self.sim.y[3])

    def _publish_truth(self) -> None:
        cfg = self.params.config
        tr = self.sim.truth()
        msg = self._truth_msg
        msg.header.stamp = _stamp(tr.t_s)
        msg.header.frame_id = cfg.frame_id
        msg.child_frame_id = cfg.child_frame_id
        p = msg.pose.pose.position
        p.x, p.y, p.z = tr.x_m, tr.y_m, tr.z_m
        o = msg.pose.pose.orientation
        q = tr.quat_xyzw
        o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        msg.twist.twist.linear.x = tr.v_mps
        msg.twist.twist.angular.z = tr.omega_radps
        self.pub_truth.publish(msg)

    def _publish_imu(self, dt: float) -> None:
        cfg = self.params.config
        x, y, yaw, v, _w = (float(a) for a in self.sim.y)
        dv_dt = (v - self._prev_v) / dt
        self._prev_v = v
        if self._imu is not None:
            s = self._imu.sample(x, y, yaw, v, dv_dt, self.sim.truth().omega_radps)
            f, g, q = s.linear_acceleration_mps2, s.angular_velocity_radps, s.orientation_xyzw
        else:
            f, g, q = self.sim.imu(dt)
        msg = self._imu_msg
        msg.header.stamp = _stamp(self.sim.t_s)
        msg.header.frame_id = cfg.child_frame_id
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (
            float(a) for a in f)
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (
            float(a) for a in g)
        o = msg.orientation
        o.x, o.y, o.z, o.w = (float(a) for a in q)
        av = max(cfg.imu_accel_noise_mps2 ** 2, 1e-6)
        gv = max(cfg.imu_gyro_noise_radps ** 2, 1e-8)
        if self._imu_cov != (av, gv):     # set once per noise setting, not per message
            self._imu_cov = (av, gv)
            msg.linear_acceleration_covariance = [av, 0.0, 0.0, 0.0, av, 0.0, 0.0, 0.0, av]
            msg.angular_velocity_covariance = [gv, 0.0, 0.0, 0.0, gv, 0.0, 0.0, 0.0, gv]
        self.pub_imu.publish(msg)

    def _diagnostics(self) -> None:
        st = DiagnosticStatus(name='plant', hardware_id='sim')
        x, y = float(self.sim.y[0]), float(self.sim.y[1])
        wd = self.sim.cmd_stamp_s is None or (
            self.sim.t_s - self.sim.cmd_stamp_s > self.params.config.cmd_timeout_s)
        st.level = DiagnosticStatus.WARN if wd else DiagnosticStatus.OK
        st.message = 'motor watchdog: no fresh command, braking' if wd else 'running'
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('sim_time_s', f'{self.sim.t_s:.3f}'), ('ticks', self._ticks),
            ('r_m', f'{math.hypot(x, y):.4f}'), ('rejected_commands', self.rejected_commands),
            ('watchdog_trips', self.sim.watchdog_trips),
            ('lockstep_timeouts', self.lockstep_timeouts))]
        msg = DiagnosticArray()
        msg.header.stamp = _stamp(self.sim.t_s) if self.sim_time else self.get_clock().now(
        ).to_msg()
        msg.status = [st]
        self.pub_diag.publish(msg)


def main(args=None) -> int:
    return run_node(Plant, args, 'plant')


if __name__ == '__main__':
    raise SystemExit(main())
