"""The calibration run as pure Python: play the calibration routine from where the robot stands.

`CalibrationRun(config, robot, membrane)` is driven by time and poses, as the controller's
core is: `note_state(t, x, y, yaw)`, `note_estop(t, engaged)`, `step(t)` → `RunCommand`. Its
phases (`Phase`): WAITING (no fresh state yet), HOLDING (state fresh: `start_delay_s` at rest,
commanding zero), RUNNING (the routine, `gr_tracking_bridge.core.calibration_routine.routine`,
from the first fresh pose: start_x/y/yaw are that pose), DONE (routine over: zero), STOPPED
(latched: e-stop, the geofence beyond r_hard_m, stale state during the run, or a routine that
cannot be driven from this start; zero until the node is restarted).

Tracking. The routine is a schedule of (v, ω) whose planned path returns to the start. Open
loop, a lab's true wheels drift off it (1 % of radius imbalance bends a straight at 0.16 /m),
and on the membrane the slope turns the robot by itself (ω_mem = k_mem sin θ / v: 3 rad/s at
0.1 m/s and r = 0.45 m on lab_spandex), which sent an open-loop routine off the membrane. So
the player follows the planned path (x_p, y_p, ψ_p, v_p, ω_p at routine time τ) with
  1. the membrane's own turning fed forward from the believed membrane file (the controller's
     law, `ControlLaw.turn_rate_radps`): wheels ω_w = (ψ̇ − g v_h) Ψ / D² − ω_mem, surface
     speed v_h D (D, Ψ, g as in gr_membrane_model.core.plant);
  2. pose feedback (Kanayama et al. 1990, with a heading term that also acts in spins):
     e = R(ψ)ᵀ (p_p − p), e_ψ = wrap(ψ_p − ψ),
     v_h = v_p cos e_ψ + k_x e_x,  ψ̇ = ω_p + v_p k_y e_y + (|v_p| k_ψv + k_ψ) sin e_ψ,
so the robot keeps within millimetres of the plan whatever its true geometry and membrane.
The fit (`gr-demo --calibrate`, gr_tracking_bridge.core.wheel_calibration) uses the commands
as recorded, so the feedback does not bias it: the commands the wheels got and the poses they
produced are what it compares.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
import math
from typing import Any, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields
from gr_membrane_model.core.membrane_profile import MembraneProfile
from gr_membrane_model.core.plant import membrane_turn_rate_radps
from gr_robot_control.core.robot import RobotParams, wheel_speeds_radps
from gr_tracking_bridge.core.calibration_routine import Routine, routine
from gr_tracking_bridge.core.wheel_calibration import DriveGeometry
import numpy as np


@dataclass(frozen=True)
class CalibrationRunConfig:
    """Parameters of the calibration_run node (declared with descriptors; read-only once the
    node runs: a routine half played with other numbers is no calibration)."""

    robot: str = param('lab_vehicle', '', 'robot file (bare name or path): the believed '
                       'geometry that turns the routine (v, ω) into wheel speeds, and its limits',
                       read_only=True)
    membrane: str = param('flat_floor', '', 'membrane file whose own turning is fed forward '
                          '(the believed one); flat_floor: none. Without it on a membrane the '
                          'feedback alone must fight the slope (3 rad/s at 0.1 m/s)',
                          read_only=True)
    repeats: int = param(1, '', 'repeats of the routine (precision ∝ 1/√repeats)', min=1,
                         max=100, read_only=True)
    speeds_mps: tuple = param((0.1, 0.2), 'm/s', 'speeds of the straight passes and circles',
                              read_only=True)
    straight_m: float = param(0.5, 'm', 'length of each straight pass', min=0.0, min_open=True,
                              read_only=True)
    spin_radps: tuple = param((1.5, 3.0), 'rad/s', 'yaw rates of the spins in place',
                              read_only=True)
    spin_turns: float = param(2.0, '', 'turns of each spin', min=0.0, min_open=True,
                              read_only=True)
    circle_radius_m: float = param(0.25, 'm', 'radius of the circles', min=0.0, min_open=True,
                                   read_only=True)
    circle_turns: float = param(1.0, '', 'turns of each circle (0: no circles)', min=0.0,
                                read_only=True)
    pause_s: float = param(0.5, 's', 'rest between segments', min=0.0, read_only=True)
    control_rate_hz: float = param(100.0, 'Hz', 'command rate on the node clock', min=1.0,
                                   max=1000.0, read_only=True)
    trigger: str = param('timer', '', 'timer: command at control_rate_hz on the node clock; '
                         'state: at the control instants the state stamps reach (the lockstep '
                         'sim), the timer covering a silent input', choices=('timer', 'state'),
                         read_only=True)
    start_delay_s: float = param(1.0, 's', 'rest after the first fresh state before the '
                                 'routine starts (node clock)', min=0.0, max=60.0,
                                 read_only=True)
    state_timeout_s: float = param(0.2, 's', 'state older than this during the run: stop and '
                                   'latch (the schedule cannot pause)', min=0.0, min_open=True,
                                   max=10.0, read_only=True)
    r_hard_m: float = param(1.1, 'm', 'hard geofence radius about the membrane centre (the '
                            'state frame origin): beyond it stop and latch', min=0.0,
                            min_open=True, read_only=True)
    margin_m: float = param(0.1, 'm', 'the planned path must keep within r_hard_m − margin_m, '
                            'else the run refuses to start', min=0.0, read_only=True)
    gain_x_per_s: float = param(2.0, '1/s', 'along-track feedback k_x (0: open loop)',
                                min=0.0, read_only=True)
    gain_y_per_m2: float = param(40.0, '1/m²', 'cross-track feedback k_y', min=0.0,
                                 read_only=True)
    gain_heading_per_m: float = param(8.0, '1/m', 'heading feedback per speed k_ψv', min=0.0,
                                      read_only=True)
    gain_heading_per_s: float = param(3.0, '1/s', 'heading feedback at any speed k_ψ (spins)',
                                      min=0.0, read_only=True)
    publish_wheel_speeds: bool = param(False, '', 'also publish wheel_speeds [left, right] '
                                       'rad/s (through the robot file)', read_only=True)
    frame_id: str = param('base_link', '', 'frame_id of cmd_vel', read_only=True)
    estop_settle_s: float = param(4.5, 's', 'wall-time hold before the first motion, so a '
                                  'latched e-stop published before this node started stops it '
                                  '(as the controller); none on a sim clock', min=0.0, max=10.0,
                                  read_only=True)
    status_period_s: float = param(0.5, 's', 'period of calibration/status while running '
                                   '(and of /diagnostics)', min=0.0, min_open=True,
                                   read_only=True)

    def __post_init__(self):
        validate_fields(self)
        for name in ('speeds_mps', 'spin_radps'):
            seq = getattr(self, name)
            if not seq or not all(math.isfinite(v) and v > 0 for v in seq):
                raise ValueError(f'{name} must be a non-empty list of positive numbers, '
                                 f'got {list(seq)!r}')
        if self.margin_m >= self.r_hard_m:
            raise ValueError(f'margin_m must be < r_hard_m ({self.r_hard_m}), '
                             f'got {self.margin_m}')

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'CalibrationRunConfig':
        return from_mapping(cls, mapping)

    def routine_arguments(self) -> dict:
        """Keyword arguments of `calibration_routine.routine` (without geometry and start)."""
        return {'repeats': self.repeats, 'speeds_mps': tuple(self.speeds_mps),
                'straight_m': self.straight_m, 'spin_radps': tuple(self.spin_radps),
                'spin_turns': self.spin_turns, 'circle_radius_m': self.circle_radius_m,
                'circle_turns': self.circle_turns, 'pause_s': self.pause_s,
                'fence_radius_m': self.r_hard_m, 'margin_m': self.margin_m}


class Phase(enum.Enum):
    WAITING = 'waiting'
    HOLDING = 'holding'
    RUNNING = 'running'
    DONE = 'done'
    STOPPED = 'stopped'


@dataclass(frozen=True)
class RunCommand:
    v_mps: float
    omega_radps: float
    left_radps: float
    right_radps: float
    phase: Phase
    reason: str = ''
    routine_t_s: float = 0.0


def drive_geometry(robot: RobotParams) -> DriveGeometry:
    return DriveGeometry(robot.radius_left_m, robot.radius_right_m, robot.wheel_separation_m,
                         robot.motor_time_constant_s)


def wrap_rad(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class PlannedPath:
    """The routine's planned path (x, y, ψ, v, ω) at any routine time, by interpolation of
    `Routine.planned_path` at `rate_hz` (exact arcs between samples)."""

    def __init__(self, rt: Routine, rate_hz: float = 500.0):
        self.t, self.x, self.y, yaw = rt.planned_path(rate_hz)
        self.yaw = yaw                       # continuous (not wrapped): interpolates cleanly
        self.routine = rt

    def at(self, t_s: float) -> tuple[float, float, float, float, float]:
        t = min(max(t_s, 0.0), float(self.t[-1]))
        x = float(np.interp(t, self.t, self.x))
        y = float(np.interp(t, self.t, self.y))
        yaw = float(np.interp(t, self.t, self.yaw))
        v, w = self.routine.twist_at(t_s)
        return x, y, yaw, v, w


class CalibrationRun:
    """The routine player's state machine and tracking law (module docstring)."""

    def __init__(self, config: CalibrationRunConfig, robot: RobotParams,
                 membrane: MembraneProfile | None = None):
        self.config = config
        self.robot = robot
        self.geometry = drive_geometry(robot)
        self.membrane = None if membrane is None or membrane.is_flat else membrane
        # the routine's own numbers are checked now (bad speeds: a config error at start-up)
        routine(self.geometry, **config.routine_arguments())
        self.phase = Phase.WAITING
        self.reason = ''
        self.pose: tuple[float, float, float] | None = None
        self.last_state_t: float | None = None
        self.fresh_since_t: float | None = None
        self.start_t: float | None = None
        self.start_pose: tuple[float, float, float] | None = None
        self.routine: Routine | None = None
        self.path: PlannedPath | None = None
        self.max_tracking_error_m = 0.0
        self.dropped_inputs = 0

    # --- inputs ---------------------------------------------------------------------------
    def note_state(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """A pose; False (dropped, counted) when not finite."""
        if not all(math.isfinite(v) for v in (t_s, x_m, y_m, yaw_rad)):
            self.dropped_inputs += 1
            return False
        self.pose = (x_m, y_m, yaw_rad)
        if self.fresh_since_t is None:
            self.fresh_since_t = t_s
        self.last_state_t = t_s
        r = math.hypot(x_m, y_m)
        if r > self.config.r_hard_m and self.phase is not Phase.STOPPED:
            self.stop(f'hard geofence: r={r:.3f} m > r_hard_m={self.config.r_hard_m} m')
        return True

    def note_estop(self, engaged: bool) -> None:
        if engaged:
            self.stop('e-stop engaged')

    def stop(self, reason: str) -> None:
        """Latch: zero from now on (the first reason is kept)."""
        if self.phase is not Phase.STOPPED:
            self.phase = Phase.STOPPED
            self.reason = reason

    @property
    def duration_s(self) -> float | None:
        return None if self.routine is None else self.routine.duration_s

    def progress(self, t_s: float) -> float:
        if self.routine is None or self.start_t is None:
            return 0.0
        if self.phase is Phase.DONE:
            return 1.0
        return min(max((t_s - self.start_t) / self.routine.duration_s, 0.0), 1.0)

    # --- the step -------------------------------------------------------------------------
    def _zero(self, t_s: float) -> RunCommand:
        return RunCommand(0.0, 0.0, 0.0, 0.0, self.phase, self.reason,
                          0.0 if self.start_t is None else t_s - self.start_t)

    def step(self, t_s: float) -> RunCommand:
        c = self.config
        if self.last_state_t is not None and self.last_state_t > t_s:
            self.last_state_t = t_s          # the clock jumped back: count the age from now
        age = None if self.last_state_t is None else t_s - self.last_state_t
        stale = age is None or age > c.state_timeout_s
        if self.phase is Phase.WAITING:
            if stale:
                self.fresh_since_t = None
                return self._zero(t_s)
            self.phase = Phase.HOLDING
        if self.phase is Phase.HOLDING:
            if stale:
                self.phase, self.fresh_since_t = Phase.WAITING, None
                return self._zero(t_s)
            if t_s - self.fresh_since_t >= c.start_delay_s:
                self._begin(t_s)
            if self.phase is not Phase.RUNNING:
                return self._zero(t_s)
        if self.phase is not Phase.RUNNING:
            return self._zero(t_s)
        if stale:
            self.stop(f'state stale during the run: age {age:.3f} s > state_timeout_s '
                      f'{c.state_timeout_s} s')
            return self._zero(t_s)
        tau = t_s - self.start_t
        if tau >= self.routine.duration_s:
            self.phase = Phase.DONE
            return self._zero(t_s)
        v, w = self._track(tau)
        left, right = wheel_speeds_radps(self.robot, v, w)
        peak = max(abs(left), abs(right))
        if peak > self.robot.max_wheel_speed_radps:       # keep κ, as `robot.saturate` does
            s = self.robot.max_wheel_speed_radps / peak
            v, w, left, right = v * s, w * s, left * s, right * s
        return RunCommand(v, w, left, right, Phase.RUNNING, '', tau)

    def _begin(self, t_s: float) -> None:
        x, y, yaw = self.pose
        try:
            self.routine = routine(self.geometry, **self.config.routine_arguments(),
                                   start_x_m=x, start_y_m=y, start_yaw_rad=yaw)
        except ValueError as exc:
            self.stop(f'the routine cannot start from ({x:.3f}, {y:.3f}) m, yaw {yaw:.3f} '
                      f'rad: {exc}')
            return
        self.path = PlannedPath(self.routine)
        self.start_t, self.start_pose = t_s, (x, y, yaw)
        self.phase = Phase.RUNNING

    def _track(self, tau: float) -> tuple[float, float]:
        """(surface speed, wheels' yaw rate) to follow the planned path at routine time tau."""
        c = self.config
        xp, yp, yawp, vp, wp = self.path.at(tau)
        x, y, yaw = self.pose
        cy, sy = math.cos(yaw), math.sin(yaw)
        ex = cy * (xp - x) + sy * (yp - y)                # the plan in the body frame
        ey = -sy * (xp - x) + cy * (yp - y)
        epsi = wrap_rad(yawp - yaw)
        self.max_tracking_error_m = max(self.max_tracking_error_m, math.hypot(ex, ey))
        v_h = vp * math.cos(epsi) + c.gain_x_per_s * ex
        yaw_rate = (wp + vp * c.gain_y_per_m2 * ey
                    + (abs(vp) * c.gain_heading_per_m + c.gain_heading_per_s) * math.sin(epsi))
        if self.membrane is None:
            return v_h, yaw_rate
        return surface_command(self.membrane, self.robot, x, y, yaw, v_h, yaw_rate)


def surface_command(membrane: MembraneProfile, robot: RobotParams, x_m: float, y_m: float,
                    yaw_rad: float, v_h_mps: float, yaw_rate_radps: float) -> tuple[float, float]:
    """(surface speed, wheels' yaw rate) for a horizontal speed and yaw rate seen from above,
    on the membrane: v = v_h D, ω_w = (ψ̇ − g v_h) Ψ / D² − ω_mem(k_mem sin θ / D, v) (the
    plant's equations inverted, as `ControlLaw.turn_rate_radps` does)."""
    r = math.hypot(x_m, y_m)
    if r < 1e-9:
        return v_h_mps, yaw_rate_radps
    theta = yaw_rad - math.atan2(y_m, x_m)
    c, s = math.cos(theta), math.sin(theta)
    dz = membrane.dz_at(r)
    zp2 = dz * dz
    d2 = 1.0 + zp2 * c * c
    psi = math.sqrt(1.0 + zp2)
    d = math.sqrt(d2)
    v = v_h_mps * d
    geo = s * (dz * membrane.d2z_at(r) * c * c + zp2 * s * s / r) / (psi * psi)
    w_mem = membrane_turn_rate_radps(membrane.k_at_mps2(r) * s / d, v,
                                     robot.slope_turn_max_radps)
    return v, (yaw_rate_radps - geo * v_h_mps) * psi / d2 - w_mem
