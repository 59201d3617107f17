"""Host side of the vehicle link, ROS-free: parameters, clock sync, session, commands, odometry.

- `VehicleLinkConfig`: the vehicle_link node's parameter schema.
- `VehicleClock`: echo-based vehicle → host clock model with skew (docs/vehicle_link.md,
  "Clock sync"). Each ECHO_REQUEST/REPLY pair bounds the offset θ = vehicle − host:
  T2 − t3 ≤ θ ≤ T1 − t0 (t0, t3 host send/receive, T1, T2 vehicle receive/send). The upper
  bounds' minimum and the lower bounds' maximum over a window converge on θ from both sides
  however large the one-way jitter is, as long as some requests and some replies travel fast.
  The skew is the slope of those envelopes over the whole window (convex-hull edge at the mean
  time); the offset comes from the last few seconds of bounds, detrended by that skew.
- `CommandGate`: cmd_vel / wheel_speeds → wheel setpoints with the robot's limits; stale
  commands ramp to zero, e-stop and low battery latch a stop until reset().
- `WheelOdometry`: encoder counts → planar odometry.
- `VehicleSession`: handshake, heartbeats, echoes, sequence-gap loss and drop counters.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
import random
from typing import Any, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields
from gr_robot_control.core import vehicle_link as vl
from gr_robot_control.core.robot import RobotParams, saturate, wheel_speeds_radps


@dataclass(frozen=True)
class VehicleLinkConfig:
    """Parameters of the vehicle_link node."""

    robot: str = param('lab_vehicle', '', 'robot file (geometry and limits of the setpoints)')
    transport: str = param('udp', '', 'udp (WiFi) or serial (USB / Bluetooth SPP, COBS framed)',
                           choices=('udp', 'serial'))
    vehicle_address: str = param('127.0.0.1', '', 'IPv4 address of the vehicle (udp); frames '
                                 'from any other address are ignored')
    vehicle_port: int = param(8870, '', 'UDP port the vehicle listens on', min=1, max=65535)
    local_address: str = param('127.0.0.1', '', 'local address to bind (udp); the lab sets its '
                               'WiFi interface address or 0.0.0.0')
    local_port: int = param(8871, '', "local UDP port (the vehicle config's host_port); 0 = any",
                            min=0, max=65535)
    serial_port: str = param('/dev/ttyUSB0', '', 'serial device (serial transport)')
    baud_rate: int = param(921600, 'baud', 'serial line rate', min=1200)
    watchdog_ms: int = param(200, 'ms', 'vehicle motor watchdog requested in HELLO: no setpoint '
                             'for this long → the vehicle stops its motors', min=20, max=5000)
    cmd_timeout_s: float = param(0.25, 's', 'cmd_vel / wheel_speeds older than this (stamp age '
                                 'on arrival, receipt age after) → ramp to zero',
                                 min=0.0, min_open=True, max=10.0)
    stop_ramp_s: float = param(0.05, 's', 'ramp time to zero on a stale command', min=0.0,
                               max=5.0)
    setpoint_rate_hz: float = param(50.0, 'Hz', 'setpoints are re-sent at this rate (besides one '
                                    'per command); must beat the watchdog', min=1.0, max=1000.0)
    heartbeat_period_s: float = param(0.2, 's', 'host HEARTBEAT period', min=0.01, max=5.0)
    echo_rate_hz: float = param(10.0, 'Hz', 'clock-sync ECHO_REQUEST rate', min=0.1, max=200.0)
    link_timeout_s: float = param(0.5, 's', 'nothing from the vehicle for this long → link lost '
                                  '(diagnostics ERROR, HELLO again)', min=0.05, max=30.0)
    clock_window_s: float = param(20.0, 's', 'echo samples kept for the clock model', min=1.0,
                                  max=600.0)
    battery_low_v: float = param(3.3, 'V', 'below this the robot is stopped (latched until '
                                 '~/reset): 1S LiPo under load', min=0.0)
    battery_full_v: float = param(4.2, 'V', 'voltage reported as 100 %', min=0.0, min_open=True)
    imu_frame_id: str = param('base_link', '', 'frame_id of imu/data (IMU at the base_link '
                              'origin, axes aligned)')
    imu_accel_sigma_mps2: float = param(0.05, 'm/s²', 'accelerometer noise σ (covariance)',
                                        min=0.0)
    imu_gyro_sigma_radps: float = param(0.005, 'rad/s', 'gyro noise σ (covariance)', min=0.0)
    odom_frame_id: str = param('odom', '', 'frame of the encoder odometry (wheel/odom)')
    base_frame_id: str = param('base_link', '', 'child frame of the encoder odometry')
    left_joint: str = param('left_wheel_joint', '', 'JointState name of the left wheel')
    right_joint: str = param('right_wheel_joint', '', 'JointState name of the right wheel')
    estop_timeout_s: float = param(0.0, 's', 'e-stop heartbeat: silent e-stop publisher for this '
                                   'long → stop and latch; 0 disables', min=0.0)
    diagnostics_period_s: float = param(1.0, 's', 'period of /diagnostics',
                                        min=0.0, min_open=True)

    def __post_init__(self):
        validate_fields(self)
        if 1000.0 / self.setpoint_rate_hz >= self.watchdog_ms:
            raise ValueError(f'setpoint_rate_hz must re-send within watchdog_ms '
                             f'({self.watchdog_ms} ms), got {self.setpoint_rate_hz}')

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'VehicleLinkConfig':
        return from_mapping(cls, mapping)


class VehicleClock:
    """Vehicle µs → host ns, from echo bounds (module docstring)."""

    def __init__(self, window_s: float = 20.0, skew_span_s: float = 8.0,
                 max_rtt_ns: int = 500_000_000, max_skew: float = 200e-6,
                 offset_window_s: float = 4.0):
        self.window_ns = int(window_s * 1e9)
        self.skew_span_ns = int(min(skew_span_s, 0.8 * window_s) * 1e9)
        self.offset_window_ns = int(min(offset_window_s, window_s) * 1e9)
        self.max_rtt_ns = max_rtt_ns
        self.max_skew = max_skew
        self.samples: deque = deque(maxlen=4096)   # (host mid ns, upper ns, lower ns)
        self.skew = 0.0
        self.offset_ns: float | None = None        # θ at ref_ns
        self.ref_ns = 0
        self.half_width_ns = 0.0
        self.last_rtt_ns: int | None = None
        self.min_rtt_ns: int | None = None
        self.rejected = 0

    def reset(self) -> None:
        self.__init__(self.window_ns * 1e-9, self.skew_span_ns * 1e-9, self.max_rtt_ns,
                      self.max_skew, self.offset_window_ns * 1e-9)

    @property
    def synced(self) -> bool:
        return self.offset_ns is not None

    def add(self, t0_ns: int, t1_us: int, t2_us: int, t3_ns: int) -> bool:
        """One echo: host send t0, vehicle read T1 and reply T2, host receipt t3."""
        rtt = (t3_ns - t0_ns) - (t2_us - t1_us) * 1000
        if t3_ns < t0_ns or t2_us < t1_us or rtt < 0 or rtt > self.max_rtt_ns:
            self.rejected += 1
            return False
        self.last_rtt_ns = rtt
        self.min_rtt_ns = rtt if self.min_rtt_ns is None else min(self.min_rtt_ns, rtt)
        mid = (t0_ns + t3_ns) // 2
        self.samples.append((mid, t1_us * 1000 - t0_ns, t2_us * 1000 - t3_ns))
        while self.samples and mid - self.samples[0][0] > self.window_ns:
            self.samples.popleft()
        self._fit(mid)
        return True

    def _fit(self, ref_ns: int) -> None:
        # times relative to ref_ns: host stamps ~1.8e18 ns would lose 256 ns in a float
        s = [(h - ref_ns, u, lo) for h, u, lo in self.samples]
        if s[-1][0] - s[0][0] >= self.skew_span_ns and len(s) >= 8:
            # skew: the line under all upper bounds (over all lower bounds) that is highest
            # (lowest) at the mean sample time, i.e. the convex-hull edge there (the linear-
            # programming estimate of Moon, Skelly & Towsley 1999); mean of both
            x_mean = sum(x for x, _, _ in s) / len(s)
            k_up = _hull_slope([(x, u) for x, u, _ in s], x_mean)
            k_lo = -_hull_slope([(x, -lo) for x, _, lo in s], x_mean)
            ks = [k for k in (k_up, k_lo) if k is not None]
            if ks:
                self.skew = max(-self.max_skew, min(self.max_skew, sum(ks) / len(ks)))
        # offset: the bounds of the last offset_window_s only, detrended by the skew, so a
        # skew error δ costs at most δ · offset_window_s / 2 (40 µs for 20 ppm over 4 s)
        # ... unless no fast echo came back in that span (a loaded host): then the window
        # whose bounds are tighter
        k = self.skew
        best = None
        for span in (self.offset_window_ns, self.window_ns):
            part = [x for x in s if x[0] >= -span] or s[-1:]
            upper = min(u - k * x for x, u, _ in part)
            lower = max(lo - k * x for x, _, lo in part)
            if best is None or abs(upper - lower) < abs(best[0] - best[1]):
                best = (upper, lower)
        upper, lower = best
        self.offset_ns = 0.5 * (upper + lower)
        self.half_width_ns = 0.5 * abs(upper - lower)
        self.ref_ns = ref_ns

    def to_host_ns(self, vehicle_us: int) -> int | None:
        """Host time of a vehicle instant: v = h + θ_ref + skew (h − h_ref), solved for h."""
        if self.offset_ns is None:
            return None
        v = vehicle_us * 1000
        return int(round((v - self.offset_ns + self.skew * self.ref_ns) / (1.0 + self.skew)))

    def offset_at_ns(self, host_ns: int) -> float | None:
        """θ (vehicle − host, ns) at a host instant."""
        if self.offset_ns is None:
            return None
        return self.offset_ns + self.skew * (host_ns - self.ref_ns)


def _hull_slope(points: list[tuple[float, float]], x: float) -> float | None:
    """Slope of the lower convex hull of `points` (sorted by x) at x (monotone chain)."""
    hull: list[tuple[float, float]] = []
    for p in points:
        while len(hull) >= 2:
            (x1, y1), (x2, y2) = hull[-2], hull[-1]
            if (x2 - x1) * (p[1] - y1) - (y2 - y1) * (p[0] - x1) <= 0:
                hull.pop()
            else:
                break
        if not hull or p[0] > hull[-1][0]:
            hull.append(p)
        elif p[1] < hull[-1][1]:
            hull[-1] = p
    for (x1, y1), (x2, y2) in zip(hull, hull[1:]):
        if x1 <= x <= x2 and x2 > x1:
            return (y2 - y1) / (x2 - x1)
    return None


class CommandGate:
    """Commands → wheel setpoints with the robot's limits; stale, e-stop and battery handling.

    Same rules as the controller (gr_robot_control.core.controller): a command older than
    cmd_timeout_s ramps to zero over stop_ramp_s and recovers by itself with a fresh one; an
    e-stop (or a silent e-stop publisher with estop_timeout_s > 0) and a low battery latch a
    stop that only reset() clears, never a later `false`."""

    def __init__(self, config: VehicleLinkConfig, robot: RobotParams):
        self.config = config
        self.robot = robot
        self.target = (0.0, 0.0)
        self.cmd_rx_s: float | None = None
        self.cmd_stamp_ns = 0
        self.last_estop_s: float | None = None
        self.latched_reason = ''
        self.stale_since: tuple[float, float, float] | None = None
        self.dropped = 0
        self.last = (0.0, 0.0)

    def latch(self, reason: str) -> None:
        if not self.latched_reason:
            self.latched_reason = reason

    def reset(self) -> str:
        was, self.latched_reason = self.latched_reason, ''
        return was

    def note_estop(self, now_s: float, engaged: bool) -> None:
        self.last_estop_s = now_s
        if engaged:
            self.latch('e-stop engaged')

    def _accept(self, now_s: float, stamp_s: float | None, left: float, right: float) -> bool:
        if not (math.isfinite(left) and math.isfinite(right)):
            self.dropped += 1
            return False
        if stamp_s is not None and stamp_s > 0 and now_s - stamp_s > self.config.cmd_timeout_s:
            self.dropped += 1          # stale on arrival (diff_drive_controller does the same)
            return False
        peak = max(abs(left), abs(right))
        if peak > self.robot.max_wheel_speed_radps:
            s = self.robot.max_wheel_speed_radps / peak
            left, right = left * s, right * s
        self.target = (left, right)
        self.cmd_rx_s = now_s
        self.cmd_stamp_ns = int(round(stamp_s * 1e9)) if stamp_s and stamp_s > 0 else 0
        self.stale_since = None
        return True

    def command_twist(self, now_s: float, stamp_s: float | None, v_mps: float,
                      omega_radps: float) -> bool:
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps)):
            self.dropped += 1
            return False
        v, w, _ = saturate(self.robot, v_mps, omega_radps)
        return self._accept(now_s, stamp_s, *wheel_speeds_radps(self.robot, v, w))

    def command_wheels(self, now_s: float, left_radps: float, right_radps: float) -> bool:
        return self._accept(now_s, None, left_radps, right_radps)

    def mode(self, now_s: float) -> tuple[str, str]:
        c = self.config
        if self.last_estop_s is not None and self.last_estop_s > now_s:
            self.last_estop_s = now_s
        if (c.estop_timeout_s > 0 and self.last_estop_s is not None
                and now_s - self.last_estop_s > c.estop_timeout_s):
            self.latch(f'e-stop heartbeat silent for > {c.estop_timeout_s} s')
        if self.latched_reason:
            return 'latched', self.latched_reason
        if self.cmd_rx_s is None:
            return 'waiting', 'no command received yet'
        age = now_s - self.cmd_rx_s
        if age > c.cmd_timeout_s or age < -1.0:
            return 'stale', f'command stale: age {age:.3f} s > {c.cmd_timeout_s} s'
        return 'run', ''

    def setpoint(self, now_s: float) -> tuple[float, float, bool]:
        """(left, right, stop flag) to send now."""
        mode, _ = self.mode(now_s)
        if mode == 'run':
            self.last = self.target
            return self.target[0], self.target[1], False
        if mode == 'stale':
            if self.stale_since is None:
                self.stale_since = (now_s, *self.last)
            t0, l0, r0 = self.stale_since
            ramp = self.config.stop_ramp_s
            f = 0.0 if ramp <= 0 else max(0.0, 1.0 - (now_s - t0) / ramp)
            self.last = (l0 * f, r0 * f)
            return self.last[0], self.last[1], f == 0.0
        self.last = (0.0, 0.0)
        return 0.0, 0.0, True


class WheelOdometry:
    """Planar dead reckoning from encoder counts (arc length on the membrane surface)."""

    def __init__(self, robot: RobotParams, counts_per_rev: float):
        self.robot = robot
        self.counts_per_rev = counts_per_rev
        self.reset()

    def reset(self) -> None:
        self.x_m = self.y_m = self.yaw_rad = 0.0
        self.v_mps = self.omega_radps = 0.0
        self._last: tuple[int, int] | None = None

    def update(self, left_count: int, right_count: int, left_radps: float,
               right_radps: float) -> None:
        r, b = self.robot.wheel_radius_m, self.robot.wheel_separation_m
        rad_per_count = 2.0 * math.pi / self.counts_per_rev
        if self._last is not None:
            dl = (left_count - self._last[0]) * rad_per_count * r
            dr = (right_count - self._last[1]) * rad_per_count * r
            ds, dyaw = 0.5 * (dl + dr), (dr - dl) / b
            mid = self.yaw_rad + 0.5 * dyaw          # midpoint rule
            self.x_m += ds * math.cos(mid)
            self.y_m += ds * math.sin(mid)
            self.yaw_rad = math.atan2(math.sin(self.yaw_rad + dyaw), math.cos(self.yaw_rad + dyaw))
        self._last = (left_count, right_count)
        self.v_mps = 0.5 * r * (left_radps + right_radps)
        self.omega_radps = r * (right_radps - left_radps) / b


@dataclass
class LinkStats:
    frames_rx: int = 0
    frames_tx: int = 0
    lost: int = 0                  # sequence gaps in the vehicle's frames
    ignored_foreign: int = 0       # frames from another address
    reboots: int = 0
    connects: int = 0
    imu_samples: int = 0
    non_finite: int = 0

    def __post_init__(self):
        self.bad = dict.fromkeys(vl.FRAME_ERRORS, 0)

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())

    def loss_ratio(self) -> float:
        n = self.frames_rx + self.lost
        return self.lost / n if n else 0.0


class VehicleSession:
    """Protocol state of one vehicle link: what to send when, what a received frame means.

    `receive(data, now_ns)` returns the decoded message (or None if dropped); `due(now_ns)`
    returns the frames to send now. Times are host ns (the node clock)."""

    def __init__(self, config: VehicleLinkConfig, rng: random.Random | None = None):
        self.config = config
        self.rng = rng or random.Random()
        self.seq = 0
        self.stats = LinkStats()
        self.clock = VehicleClock(config.clock_window_s)
        self.identity: vl.Identity | None = None
        self.nonce = self.rng.getrandbits(32)
        self.last_rx_ns: int | None = None
        self.last_vehicle_seq: int | None = None
        self.telemetry: vl.Telemetry | None = None
        self.connected = False
        self._next = {'hello': 0, 'heartbeat': 0, 'echo': 0}
        self.events: list[str] = []

    def _frame(self, msg) -> bytes:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        self.stats.frames_tx += 1
        return vl.encode(msg, self.seq)

    # --- outgoing -------------------------------------------------------------------------
    def hello(self, now_ns: int) -> bytes:
        return self._frame(vl.Hello(now_ns, self.nonce, self.config.watchdog_ms,
                                    int(self.config.setpoint_rate_hz)))

    def setpoint(self, now_ns: int, left: float, right: float, stop: bool,
                 cmd_stamp_ns: int = 0) -> bytes:
        return self._frame(vl.Setpoint(now_ns, cmd_stamp_ns, left, right,
                                       vl.SETPOINT_STOP if stop else 0))

    def due(self, now_ns: int) -> list[bytes]:
        c = self.config
        out = []
        self.check_timeout(now_ns)
        if not self.connected:
            if now_ns >= self._next['hello']:
                self._next['hello'] = now_ns + 250_000_000
                out.append(self.hello(now_ns))
            return out
        if now_ns >= self._next['heartbeat']:
            self._next['heartbeat'] = now_ns + int(c.heartbeat_period_s * 1e9)
            out.append(self._frame(vl.Heartbeat(now_ns, 0, 0)))
        if now_ns >= self._next['echo']:
            # jittered period, so echoes never lock onto the vehicle's loop phase
            period = 1e9 / c.echo_rate_hz
            self._next['echo'] = now_ns + int(period * (0.75 + 0.5 * self.rng.random()))
            out.append(self._frame(vl.EchoRequest(now_ns)))
        return out

    def check_timeout(self, now_ns: int) -> None:
        if (self.connected and self.last_rx_ns is not None
                and now_ns - self.last_rx_ns > self.config.link_timeout_s * 1e9):
            self.connected = False
            self.events.append(f'link lost: nothing from the vehicle for '
                               f'{(now_ns - self.last_rx_ns) * 1e-9:.2f} s')

    # --- incoming -------------------------------------------------------------------------
    def receive(self, data: bytes, now_ns: int):
        try:
            frame = vl.decode(data)
        except vl.FrameError as exc:
            self.stats.bad[exc.reason] += 1
            return None
        msg = frame.msg
        if isinstance(msg, (vl.Hello, vl.Setpoint, vl.EchoRequest)):
            self.stats.bad['type'] += 1        # a host's frame: not for us
            return None
        self.stats.frames_rx += 1
        if isinstance(msg, vl.Identity):
            self._on_identity(msg, now_ns)
        elif not self.connected:
            return None             # no handshake (or lost): HELLO first, then interpret
        if self.last_vehicle_seq is not None:
            gap = (frame.seq - self.last_vehicle_seq) & 0xFFFFFFFF
            if 1 < gap < 1000:
                self.stats.lost += gap - 1
        self.last_vehicle_seq = frame.seq
        self.last_rx_ns = now_ns
        if isinstance(msg, vl.EchoReply):
            self.clock.add(msg.t0_ns, msg.t1_us, msg.t2_us, now_ns)
        elif isinstance(msg, vl.Telemetry):
            self.telemetry = msg
        return msg

    def _on_identity(self, msg: vl.Identity, now_ns: int) -> None:
        """HELLO's answer (our nonce) connects; an unsolicited announce (a vehicle that booted)
        is answered by HELLO at once. A new boot id is a reboot: clock model and counters
        restart."""
        if self.identity is not None and msg.boot_id != self.identity.boot_id:
            self.stats.reboots += 1
            self.clock.reset()
            self.last_vehicle_seq = None
            self.telemetry = None
            self.connected = False
            self.events.append(f'vehicle rebooted (boot id {self.identity.boot_id:08x} -> '
                               f'{msg.boot_id:08x})')
        self.identity = msg
        if msg.nonce == self.nonce:
            if not self.connected:
                self.stats.connects += 1
                self.events.append(f'connected to {msg.name!r} firmware {msg.firmware}, boot id '
                                   f'{msg.boot_id:08x}, watchdog {msg.watchdog_ms} ms')
            self.connected = True
        elif not self.connected:
            self._next['hello'] = 0
