"""The k(r)/v(r) controller as pure Python: law, rate/jerk limiter, safety state machine.

Law (paper Methods E; reference imu_tilt_and_control.md §7):
    v = v(r̂) (rate and jerk limited),   ω = (k(r̂) − k_mem(r̂)) sin θ̂ / max(v, v_min)
so the normal acceleration a_n = v ω + k_mem sin θ = k sin θ and a_t = dv/dt = v'(r) ṙ.
θ is the angle from the outward radial direction to the heading, CCW positive; k > 0 at
θ = +π/2 gives ω > 0, i.e. a turn toward the centre on the left. k_mem is the turning the real
membrane already causes (0 on a flat floor). Wheel saturation scales v and ω together.

Safety (a pure class driven by time, `SafetyMonitor`):
- stale state (age > state_timeout_s on the node clock, or a QoS deadline miss) → ramp v, ω to 0
  over stop_ramp_s, recover by itself when fresh state arrives;
- non-finite state → dropped and counted (so it ages out as stale);
- r outside the spacetime table or beyond r_hard_m → stop now and latch;
- beyond r_soft_m → steer toward the centre and cap the speed;
- e-stop true (or, with estop_timeout_s > 0, a silent e-stop publisher) → stop now and latch;
- a latch clears only by `reset()` (the node's ~/reset service), never by a later `false`.

Source fallback (`SourceSelector`): with fallback_source tilt, a mocap state that has not been
renewed for state_timeout_s / 2 (before the stale stop would start) hands the controller to the
tilt estimate; the first new mocap pose hands it back. The same holds the other way round
(state_source tilt, fallback_source mocap: mocap drives while the tilt estimate is silent, e.g.
while the tilt filter restarts). The fallback drives only on estimates it trusts, σ_r (pose
covariance[0]) ≤ fallback_max_sigma_r_m: a tilt filter that has not converged (it starts at
σ_r = 0.3 m) would steer on a wrong r, or latch the geofence on it. With no fresh, trusted
fallback either, the state ages out and the stale stop above applies unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
import math
from typing import Any, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields
from gr_membrane_model.core.membrane_profile import MembraneProfile
from gr_membrane_model.core.plant import membrane_turn_rate_radps
from gr_membrane_model.core.spacetime_file import OutOfTableError, SpacetimeTables
from gr_robot_control.core.realization import RealizationEstimator
from gr_robot_control.core.robot import RobotParams, saturate, wheel_speeds_radps


LEAD_AUTO = -1.0   # lead_s: the measured loop delay (motor lag + half the command interval)
_DERIVATIVE_STEP_S = 0.01   # the law's rate along the predicted path, by a forward difference


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the controller node (all declared with descriptors, validated on change)."""

    spacetime: str = param('flat', '', 'spacetime file: bare name in config/spacetimes/ or a '
                           'path; switching at run time is validated and atomic')
    robot: str = param('lab_vehicle', '', 'robot file: bare name in config/robots/ or a path')
    membrane: str = param('flat_floor', '', 'membrane file whose own turning k_mem(r) is '
                          'subtracted; flat_floor (built in) for a level floor')
    control_rate_hz: float = param(100.0, 'Hz', 'control loop rate on the node clock',
                                   min=1.0, max=1000.0)
    state_source: str = param('mocap', '', 'state input: mocap (state/odom, r=|p|, θ=yaw−φ) or '
                              'tilt (tilt/odom, r=pose.position.x, θ=yaw)',
                              choices=('mocap', 'tilt'))
    fallback_source: str = param('none', '', 'the other state input drives while the primary '
                                 '(state_source) is older than state_timeout_s / 2, and the '
                                 "primary's first new estimate takes over again: tilt behind a "
                                 "mocap controller, or mocap behind a tilt one (the paper's "
                                 'experiment, mocap as the safety net); none stops on a stale '
                                 'primary',
                                 choices=('none', 'tilt', 'mocap'))
    fallback_max_sigma_r_m: float = param(0.05, 'm', 'the fallback takes over (and goes on '
                                          'feeding) only with an estimate whose σ_r (its pose '
                                          'covariance[0]) is at most this: a tilt filter not '
                                          'yet converged (σ_r 0.3 m at its start) would steer '
                                          'on, or latch the geofence on, a wrong r; the stale '
                                          'stop acts instead until it converges. 0 = any σ',
                                          min=0.0, max=10.0)
    state_timeout_s: float = param(0.2, 's', 'state older than this (receipt time, node clock) '
                                   '→ ramp to zero', min=0.0, min_open=True, max=10.0)
    use_qos_deadline: bool = param(False, '', 'opt in: also request a QoS deadline of '
                                   'state_timeout_s on state/odom; a publisher offering none or a '
                                   'longer one (any standard driver) then delivers nothing (a '
                                   'loud QoS ERROR); the age check applies either way')
    stop_ramp_s: float = param(0.05, 's', 'ramp time to zero when the state goes stale',
                               min=0.0, max=5.0)
    r_soft_m: float = param(1.0, 'm', 'soft geofence radius: beyond it steer inward, cap speed',
                            min=0.0, min_open=True)
    r_hard_m: float = param(1.1, 'm', 'hard geofence radius: beyond it stop and latch',
                            min=0.0, min_open=True)
    v_soft_cap_mps: float = param(0.1, 'm/s', 'speed cap beyond r_soft_m', min=0.0)
    soft_steer_gain_per_s: float = param(2.0, '1/s', 'yaw-rate gain toward θ = π beyond r_soft_m',
                                         min=0.0)
    estop_timeout_s: float = param(0.0, 's', 'e-stop heartbeat: silent e-stop publisher for '
                                   'this long → stop and latch; 0 disables', min=0.0)
    publish_wheel_speeds: bool = param(False, '', 'also publish wheel_speeds [left, right] rad/s')
    frame_id: str = param('base_link', '', 'frame_id of cmd_vel')
    diagnostics_period_s: float = param(1.0, 's', 'period of /diagnostics',
                                        min=0.0, min_open=True)
    trigger: str = param('timer', '', 'timer: step at control_rate_hz on the node clock; state: '
                         'step when a state estimate reaches the next control instant (the '
                         'accelerated sim in lockstep: deterministic, no timer phase), the '
                         'timer still covers a silent input; event: step on every fresh state '
                         'estimate (hardware: no timer phase), the timer at control_rate_hz '
                         'only a watchdog for a silent input', choices=('timer', 'state', 'event'))
    lead_s: float = param(0.0, 's', 'latency compensation: evaluate the law at the state '
                          'predicted this far ahead of now, plus the estimate age since its '
                          'stamp (≈ motor lag + half a control period; gr-demo: 0.04); '
                          '0 = none; -1 = auto, the measured loop delay: motor lag of the '
                          'robot file + half the measured command interval (default of the '
                          'hardware graph)', min=-1.0, max=0.5)
    lag_compensation: str = param('inverse', '', 'how lead_s compensates the loop delay: '
                                  'inverse = the law on the state predicted (lead_s minus the '
                                  "robot file's motor lag) ahead, plus that lag times the law's "
                                  'rate (the exact inverse of a first-order motor lag); '
                                  'prediction = the law on the state predicted lead_s ahead',
                                  choices=('inverse', 'prediction'))
    realization: str = param('auto', '', 'closed-loop realization of the law '
                             '(core/realization.py): auto = estimate online how the robot '
                             'realizes the commands (speed and yaw scale, left/right curvature, '
                             "the membrane's turning, extra delay) from the state estimate and "
                             'correct the commands for it (speed and yaw on mocap, yaw only on '
                             'tilt); off = the feed-forward law alone',
                             choices=('auto', 'off'))
    realization_time_constant_s: float = param(3600.0, 's', 'how fast the realization '
                                               'estimate may follow a drift (a random walk '
                                               'of its prior σ over this time: a battery '
                                               'running down); short makes it follow the '
                                               "model's small errors along each orbit",
                                               min=0.5, max=86400.0)
    estop_settle_s: float = param(4.5, 's', 'wall-time hold before the first motion command, so '
                                  'a latched e-stop published before this controller started '
                                  "stops it before it moves (longer than Fast DDS's 3 s "
                                  'participant announcement period); a visible latched e-stop '
                                  'publisher whose history has not arrived holds up to 1.5 s '
                                  'longer; none on a sim clock. Lower it only where no standing '
                                  'e-stop can precede the controller (tests): too low drives past '
                                  'one', min=0.0, max=10.0, read_only=True)

    def __post_init__(self):
        validate_fields(self)
        if self.fallback_source != 'none' and self.fallback_source == self.state_source:
            raise ValueError(f'fallback_source must differ from state_source '
                             f'({self.state_source}), got {self.fallback_source}')
        if not (self.lead_s == LEAD_AUTO or 0.0 <= self.lead_s <= 0.5):
            raise ValueError(f'lead_s must be -1 (auto) or in [0, 0.5] s, got {self.lead_s}')
        if self.r_soft_m >= self.r_hard_m:
            raise ValueError(f'r_soft_m must be < r_hard_m ({self.r_hard_m}), '
                             f'got {self.r_soft_m}')

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'ControllerConfig':
        return from_mapping(cls, mapping)


def wrap_rad(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return math.atan2(math.sin(a), math.cos(a))


class ControlLaw:
    """v(r), k(r) of one spacetime minus the membrane's own turning; immutable once built."""

    def __init__(self, tables: SpacetimeTables, membrane: MembraneProfile):
        self.tables = tables
        self.membrane = membrane
        self._flat = membrane.is_flat
        # the tables' own interpolant (the file's spline), as pure-float callables: the same
        # polynomials as tables.v_mps/k_mps2 without numpy on scalars (runs at 100+ Hz)
        self._v, self._k, _d = tables.scalar_functions()
        self._r_lo, self._r_hi = tables.r_min_m, tables.r_max_m

    def contains(self, r_m: float) -> bool:
        return self._r_lo <= r_m <= self._r_hi

    def _checked(self, r_m: float) -> float:
        if not self._r_lo <= r_m <= self._r_hi:
            raise OutOfTableError(f'r_m={r_m!r} outside the table [{self._r_lo}, '
                                  f'{self._r_hi}] m of spacetime {self.tables.name!r}')
        return r_m

    def slope(self, r_m: float, theta_rad: float) -> tuple[float, float, float]:
        """(D, D²/Ψ, g) of the membrane file at (r, θ): horizontal speed v_h = v / D, yaw
        rate from above ψ̇ = (D²/Ψ) ω_surface + g v_h (`plant` equations); (1, 1, 0) flat."""
        if self._flat:
            return 1.0, 1.0, 0.0
        mem = self.membrane
        dz = mem.dz_at(r_m)
        cs, sn = math.cos(theta_rad), math.sin(theta_rad)
        zp2 = dz * dz
        d2 = 1.0 + zp2 * cs * cs
        psi = math.sqrt(1.0 + zp2)
        g = 0.0
        if r_m > 1e-9 and zp2 > 0.0:
            g = sn * (dz * mem.d2z_at(r_m) * cs * cs + zp2 * sn * sn / r_m) / (psi * psi)
        return math.sqrt(d2), d2 / psi, g

    def membrane_rate_radps(self, r_m: float, theta_rad: float, v_mps: float,
                            robot: RobotParams) -> float:
        """The membrane file's own yaw rate (on the surface) at surface speed v_mps."""
        if self._flat:
            return 0.0
        d = self.slope(r_m, theta_rad)[0]
        return membrane_turn_rate_radps(self.membrane.k_at_mps2(r_m) * math.sin(theta_rad) / d,
                                        v_mps, robot.slope_turn_max_radps)

    def target_speed_mps(self, r_m: float, theta_rad: float | None = None) -> float:
        """The speed to command: v(r) on a flat floor. On a membrane, with the heading, the
        surface speed whose horizontal projection is v(r): v(r) D, D = sqrt(1 + z'² cos² θ)
        (the tables' law is the horizontal one, what mocap and the prediction see)."""
        v = self._v(self._checked(r_m))
        if self._flat or theta_rad is None:
            return v
        dz = self.membrane.dz_at(r_m)
        c = math.cos(theta_rad)
        return v * math.sqrt(1.0 + dz * dz * c * c)

    def turn_accel_mps2(self, r_m: float, theta_rad: float) -> float:
        """Normal acceleration the wheels must add: (k(r) − k_mem(r)) sin θ."""
        k = self._k(self._checked(r_m))
        if not self._flat:
            k -= self.membrane.k_at_mps2(r_m)
        return k * math.sin(theta_rad)

    def turn_rate_radps(self, r_m: float, theta_rad: float, v_mps: float,
                        robot: RobotParams, v_law_mps: float | None = None) -> float:
        """ω the wheels must add: k sin θ / max(v, v_min) minus the membrane's own turning
        at this speed (`plant.membrane_turn_rate_radps`: k_mem sin θ / v at cruise, falling to
        0 at rest), so a starting robot is not over-compensated. Equals
        (k − k_mem) sin θ / v wherever v ≥ v_min and the slope's rate is within its limit.

        With v_law_mps (a start from rest, still below the law's speed v(r)): the path
        curvature of the law, κ = k sin θ / v(r)², at the present speed, ω = κ v − ω_mem: the
        robot traces the programmed orbit's path while it speeds up and reaches v(r₀) on it
        (the slope alone would swing a slow robot downhill, κ_mem = k_mem sin θ / v²).

        On a membrane v_mps is the surface speed and the law holds for the horizontal path
        (`plant` equations): with D² = 1 + z'² cos² θ, Ψ = sqrt(1 + z'²), v_h = v / D, the
        yaw rate seen from above is (D²/Ψ)(ω + ω_mem) + g v_h, g = sin θ (z' z'' cos² θ +
        z'² sin² θ / r) / Ψ² (a straight line on the surface, projected), so
        ω = (ψ̇ − g v_h) Ψ / D² − ω_mem(k_mem sin θ / D, v) for the law's ψ̇ = k sin θ / v_h.
        Leaving the slope's geometry out (D = Ψ = 1, g = 0) cost +5 % precession on the
        designed strong-field membrane's eccentric orbits (z' = 0.11 at r = 0.1 m)."""
        sn = math.sin(theta_rad)
        k = self._k(r_m)
        if self._flat:
            if v_law_mps is not None and v_mps < v_law_mps:
                return k * sn * v_mps / max(v_law_mps, robot.v_min_mps) ** 2
            return k * sn / max(v_mps, robot.v_min_mps)
        dd, d2_psi, g = self.slope(r_m, theta_rad)
        v_h = v_mps / dd
        if v_law_mps is not None and v_mps < v_law_mps:
            v_law_h = max(self._v(r_m), robot.v_min_mps)     # the law's horizontal speed
            yaw_rate = k * sn * v_h / (v_law_h * v_law_h)
        else:
            yaw_rate = k * sn / max(v_h, robot.v_min_mps)
        return ((yaw_rate - g * v_h) / d2_psi
                - self.membrane_rate_radps(r_m, theta_rad, v_mps, robot))


@dataclass(frozen=True)
class TurningReach:
    """Where a robot can realise a law at full speed: the worst case is a tangential heading.

    `short_intervals_m` lists the radius intervals where |k − k_mem| / max(v, v_min) exceeds the
    yaw-rate limit, or the outer wheel would exceed its speed limit. There the saturation keeps
    the curvature but lowers the speed, so the vehicle no longer follows the programmed law.
    """

    max_omega_required_radps: float
    max_wheel_speed_required_radps: float
    short_intervals_m: tuple[tuple[float, float], ...]

    @property
    def ok(self) -> bool:
        return not self.short_intervals_m

    def describe(self) -> str:
        spans = ', '.join(f'[{a:.3f}, {b:.3f}]' for a, b in self.short_intervals_m)
        return (f'needs up to {self.max_omega_required_radps:.3g} rad/s yaw rate and '
                f'{self.max_wheel_speed_required_radps:.3g} rad/s wheel speed'
                + (f'; beyond the robot at r in {spans} m' if spans else ''))


def turning_reach(law: ControlLaw, robot: RobotParams, n: int = 600) -> TurningReach:
    """Check `law` against the robot's yaw-rate and wheel-speed limits over the whole table
    (`gr_membrane_model.core.reach.reach_map`, the same function as `gr-spacetime reach`)."""
    from gr_membrane_model.core.reach import reach_map
    m = reach_map(law.tables, law.membrane, robot, n)
    return TurningReach(float(m.omega_required_radps.max()),
                        float(m.wheel_required_radps.max()), m.short_intervals_m)


class RateLimiter:
    """v limited in acceleration and jerk; arrives at a step target without overshoot, and
    follows a target that moves within the limits exactly.

    The target's own rate (its change since the last step) is fed forward: the law's speed
    v(r(t)) changes along every eccentric orbit (up to 0.1 m/s² on the strong-field demo's),
    and a limiter that treated each step as a new fixed target lagged it by a²/(2 j) (1e-3 m/s
    there: the speed ran 0.5 % off the law, and the precession +5 % per orbit, growing). A
    change faster than max_accel (a step, a mode switch) gets no feed-forward: it is approached
    with the no-overshoot profile."""

    def __init__(self, max_accel: float, max_jerk: float, v0: float = 0.0):
        self.max_accel = max_accel
        self.max_jerk = max_jerk
        self.v = v0
        self.a = 0.0
        self._target: float | None = None

    def reset(self, v0: float = 0.0) -> None:
        self.v, self.a = v0, 0.0
        self._target = None

    def step(self, target: float, dt: float) -> float:
        a_ff = 0.0
        if self._target is not None:
            a_ff = (target - self._target) / dt
            if abs(a_ff) > self.max_accel:
                a_ff = 0.0
        self._target = target
        # the error left once the feed-forward has moved v with the target
        dv = target - self.v - a_ff * dt
        # a must be able to ramp to 0 (at jerk j, in steps of dt) before v passes the target:
        # a²/(2j) + a dt ≤ |dv|  ⇒  a ≤ j (sqrt(dt² + 2|dv|/j) − dt)
        j = self.max_jerk
        a_cap = j * (math.sqrt(dt * dt + 2.0 * abs(dv) / j) - dt)
        a_corr = max(-a_cap, min(a_cap, dv / dt))
        a_des = max(-self.max_accel, min(self.max_accel, a_ff + a_corr))
        da = self.max_jerk * dt
        self.a = max(self.a - da, min(self.a + da, a_des))
        self.v += self.a * dt
        return self.v


class Mode(enum.Enum):
    WAITING = 'waiting'      # no state (with velocity) yet: the node publishes nothing
    RUN = 'run'
    SOFT = 'soft_geofence'   # steering inward, capped speed
    STALE = 'stale'          # ramping to zero, recovers by itself
    LATCHED = 'latched'      # zero until reset()


@dataclass
class Command:
    v_mps: float
    omega_radps: float
    left_radps: float
    right_radps: float
    mode: Mode
    reason: str = ''
    scale: float = 1.0


class SafetyMonitor:
    """Time-driven safety state: stale input, e-stop latch, radial geofence latch."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.last_state_t: float | None = None
        self.last_estop_t: float | None = None
        self.deadline_missed = False
        self.latched_reason = ''
        self.dropped_inputs = 0

    def note_state(self, t_s: float) -> None:
        self.last_state_t = t_s
        self.deadline_missed = False

    def note_deadline_missed(self) -> None:
        self.deadline_missed = True

    def note_estop(self, t_s: float, engaged: bool) -> None:
        self.last_estop_t = t_s
        if engaged:
            self.latch('e-stop engaged')

    def latch(self, reason: str) -> None:
        if not self.latched_reason:
            self.latched_reason = reason

    def reset(self) -> None:
        self.latched_reason = ''

    def check_position(self, r_m: float, in_table: bool) -> None:
        if r_m > self.config.r_hard_m:
            self.latch(f'hard geofence: r={r_m:.3f} m > r_hard_m={self.config.r_hard_m} m')
        elif not in_table:
            self.latch(f'r={r_m:.4f} m outside the spacetime table')

    def mode(self, t_s: float, r_m: float | None) -> tuple[Mode, str]:
        c = self.config
        # the clock jumped backwards (sim restart, a bag looped with --clock): an input stamped
        # in the future would look fresh until the clock caught up; count its age from now
        if self.last_state_t is not None and self.last_state_t > t_s:
            self.last_state_t = t_s
        if self.last_estop_t is not None and self.last_estop_t > t_s:
            self.last_estop_t = t_s
        if (c.estop_timeout_s > 0 and self.last_estop_t is not None
                and t_s - self.last_estop_t > c.estop_timeout_s):
            self.latch(f'e-stop heartbeat silent for > {c.estop_timeout_s} s')
        if self.latched_reason:
            return Mode.LATCHED, self.latched_reason
        if self.last_state_t is None:
            return Mode.WAITING, 'no state received yet'
        age = t_s - self.last_state_t
        if self.deadline_missed or age > c.state_timeout_s:
            return Mode.STALE, (f'state stale: age {age:.3f} s > {c.state_timeout_s} s'
                                if age > c.state_timeout_s else 'state QoS deadline missed')
        if r_m is not None and r_m > c.r_soft_m:
            return Mode.SOFT, f'soft geofence: r={r_m:.3f} m > r_soft_m={c.r_soft_m} m'
        return Mode.RUN, ''


class SourceSelector:
    """Which state input feeds the controller: the primary, or the fallback while it is lost.

    The primary (state_source) always feeds when it arrives, and takes the controller back at
    once. The fallback feeds only after the primary was seen once and then went silent for more
    than switch_after_s = state_timeout_s / 2, so the hand-over happens before the stale stop,
    and only with an estimate it trusts (σ_r ≤ fallback_max_sigma_r_m): an untrusted one feeds
    nothing, so the stale stop applies until the fallback has converged.
    """

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.last_t: dict[str, float] = {}
        self.active = config.state_source
        self.switches = 0
        self.untrusted = 0       # fallback estimates refused for their σ_r

    @property
    def primary(self) -> str:
        return self.config.state_source

    @property
    def fallback(self) -> str | None:
        fb = self.config.fallback_source
        return None if fb == 'none' or fb == self.primary else fb

    @property
    def switch_after_s(self) -> float:
        return 0.5 * self.config.state_timeout_s

    @property
    def on_fallback(self) -> bool:
        return self.active != self.primary

    def trusts(self, sigma_r_m: float | None) -> bool:
        """A fallback estimate with this σ_r (None: not reported) may feed the controller."""
        limit = self.config.fallback_max_sigma_r_m
        return limit <= 0.0 or sigma_r_m is None or sigma_r_m <= limit

    def accept(self, source: str, t_s: float, sigma_r_m: float | None = None) -> bool:
        """Note an estimate of `source` received at t_s, of radial σ sigma_r_m (None: not
        reported); True if it should feed the controller."""
        self.last_t[source] = t_s
        if source == self.primary:
            if self.active != source:
                self.active = source
                self.switches += 1
            return True
        if source != self.fallback:
            if self.active not in (self.primary, self.fallback):   # fallback switched off
                self.active = self.primary
            return False
        if not self.trusts(sigma_r_m):     # NaN fails the comparison: not trusted either
            self.untrusted += 1
            return False
        if self.active == source:
            return True
        t_primary = self.last_t.get(self.primary)
        # (a clock that jumped back makes the age negative: the primary counts as fresh)
        if t_primary is not None and t_s - t_primary > self.switch_after_s:
            self.active = source
            self.switches += 1
            return True
        return False

    def primary_age_s(self, t_s: float) -> float | None:
        t = self.last_t.get(self.primary)
        return None if t is None else max(0.0, t_s - t)


class Controller:
    """One control step from the latest (r̂, θ̂) and the clock; no ROS inside."""

    def __init__(self, config: ControllerConfig, law: ControlLaw, robot: RobotParams):
        self.config = config
        self.law = law
        self.robot = robot
        self.safety = SafetyMonitor(config)
        self.selector = SourceSelector(config)
        self.limiter = RateLimiter(robot.max_accel_mps2, robot.max_jerk_mps3)
        self.r_m: float | None = None
        self.theta_rad: float | None = None
        self._initialised = False
        self._last_t: float | None = None
        self._rates = (0.0, 0.0, 0.0)
        self._ramp_from: tuple[float, float, float] | None = None  # (t0, v0, ω0)
        self._on_law = False       # the speed has reached v(r) since the last start from rest
        self._last = Command(0.0, 0.0, 0.0, 0.0, Mode.WAITING)
        self.command_interval_s: float | None = None   # EMA of the measured step interval
        self.realization: RealizationEstimator | None = None
        self._make_realization()

    def _make_realization(self) -> None:
        c = self.config
        if c.realization == 'off':
            self.realization = None
            return
        old = self.realization
        self.realization = RealizationEstimator(
            self.robot.motor_time_constant_s, c.realization_time_constant_s,
            speed=c.state_source == 'mocap')
        if old is not None and old.speed_channel == self.realization.speed_channel:
            self.realization._yaw, self.realization._spd = old._yaw, old._spd

    def set_law(self, law: ControlLaw) -> None:
        """Swap the spacetime atomically (one reference assignment)."""
        self.law = law

    def set_config(self, config: ControllerConfig) -> None:
        rebuild = any(getattr(config, k) != getattr(self.config, k) for k in (
            'realization', 'realization_time_constant_s', 'state_source'))
        self.config = config
        self.safety.config = config
        self.selector.config = config
        if rebuild:
            self._make_realization()
        if self.selector.fallback is None:
            self.selector.active = config.state_source

    def update_state(self, t_s: float, r_m: float, theta_rad: float,
                     speed_mps: float | None = None, yaw_rate_radps: float = 0.0,
                     stamp_s: float | None = None,
                     pose: tuple[float, float, float] | None = None) -> bool:
        """Accept a state estimate received at t_s; non-finite input is dropped (False).

        stamp_s, the time the estimate is of (its header stamp, same clock), lets lead_s
        predict from the estimate's own time: its age at receipt (clamped to
        [0, state_timeout_s] against clock offsets) is added to the horizon. Staleness is always
        judged by the receipt time t_s."""
        vals = (t_s, r_m, theta_rad, yaw_rate_radps) + (() if speed_mps is None
                                                        else (speed_mps,))
        if not all(math.isfinite(x) for x in vals) or r_m < 0:
            self.safety.dropped_inputs += 1
            return False
        self.r_m, self.theta_rad = r_m, theta_rad
        t_of = t_s
        if stamp_s is not None and math.isfinite(stamp_s) and stamp_s > 0.0:
            t_of = t_s - min(max(t_s - stamp_s, 0.0), self.config.state_timeout_s)
        self._rates = (t_of, speed_mps or 0.0, yaw_rate_radps)
        if self.realization is not None and speed_mps is not None:
            self._observe(t_of, r_m, theta_rad, speed_mps, yaw_rate_radps, pose)
        self.safety.note_state(t_s)
        self.safety.check_position(r_m, self.law.contains(r_m))
        if not self._initialised and speed_mps is not None:
            # start from the measured speed (a robot released moving keeps moving)
            self.limiter.reset(max(0.0, speed_mps))
            self._initialised = True
        return True

    def step(self, t_s: float) -> Command:
        dt = 1.0 / self.config.control_rate_hz
        if self._last_t is not None and 0.0 < t_s - self._last_t < 5.0 * dt:
            dt = t_s - self._last_t
            ema = self.command_interval_s
            # EMA over ~20 steps of the interval actually commanded (lead_s auto)
            self.command_interval_s = dt if ema is None else ema + 0.05 * (dt - ema)
        self._last_t = t_s
        mode, reason = self.safety.mode(t_s, self.r_m)
        if mode is not Mode.LATCHED and not self._initialised:
            mode, reason = Mode.WAITING, 'no state with a velocity estimate yet'
        if mode in (Mode.LATCHED, Mode.WAITING):
            return self._zero(mode, reason)
        if mode is Mode.STALE:
            if self._ramp_from is None:
                self._ramp_from = (t_s, self._last.v_mps, self._last.omega_radps)
            t0, v0, w0 = self._ramp_from
            ramp = self.config.stop_ramp_s
            f = 0.0 if ramp <= 0 else max(0.0, 1.0 - (t_s - t0) / ramp)
            self.limiter.reset(v0 * f)
            self._on_law = False
            return self._out(v0 * f, w0 * f, mode, reason)
        self._ramp_from = None
        learnt = self.realization.estimate if self.realization is not None else None
        h, tau = self._horizon(t_s, learnt)
        r, theta = self._advance(h)
        v_now = self.law.target_speed_mps(r, theta)
        v_target = v_now
        # the motors' lag inverted, u = y + τ ẏ (y the law along the predicted path): exact for
        # a first-order lag, where evaluating the law τ further ahead left ½ τ² ÿ
        ahead = None
        if tau > 0.0:
            r2, theta2 = self._advance(h + _DERIVATIVE_STEP_S)
            if (r2, theta2) != (r, theta):
                ahead = (r2, theta2, self.law.target_speed_mps(r2, theta2))
                v_target += tau * (ahead[2] - v_now) / _DERIVATIVE_STEP_S
        if mode is Mode.SOFT:
            v_target = min(v_target, self.config.v_soft_cap_mps)
        v = max(0.0, self.limiter.step(v_target, dt))
        if mode is Mode.SOFT:
            omega = self.config.soft_steer_gain_per_s * wrap_rad(math.pi - theta)
        else:
            if not self._on_law and v >= (1.0 - 1e-3) * v_target:
                self._on_law = True
            # the yaw rate for the speed the motors will have realized then (v(r) on the law:
            # the command v carries the lag's τ v̇ on top)
            v_eval = v * v_now / v_target if v_target > 0.0 else v
            v_law = None if self._on_law else v_now
            est = learnt if self._on_law else None

            def wheels(rr, th, vv, vl):
                """(v, ω) the wheels must be told at this state and speed: the law's, and
                with the realization estimate, what this robot needs for it."""
                w = self.law.turn_rate_radps(rr, th, vv, self.robot, vl)
                if est is None:
                    return vv, w
                return est.command(vv, w, self.law.membrane_rate_radps(rr, th, vv, self.robot))
            v_c, omega = wheels(r, theta, v_eval, v_law)
            if ahead is not None:
                # the whole command leads by the lag: the wheels' share of the turning and
                # what the realization adds (the membrane's deficit (1 − s_C) ω_mem, κ v)
                r2, theta2, v2 = ahead
                f = v2 / v_now
                omega2 = wheels(r2, theta2, v_eval * f, None if v_law is None else v2)[1]
                omega += tau * (omega2 - omega) / _DERIVATIVE_STEP_S
            # the speed: the limiter's v (with the lag's τ v̇) scaled as the estimate scales it
            v = v * v_c / v_eval if v_eval > 0.0 else v_c
        return self._out(v, omega, mode, reason)

    def _observe(self, t_s: float, r_m: float, theta_rad: float, speed_mps: float,
                 yaw_rate_radps: float, pose) -> None:
        """Feed the realization estimate: the command held since the last estimate, the
        membrane file's turning and slope at the measured state, the pose."""
        if not self.law.contains(r_m):
            return
        slope = self.law.slope(r_m, theta_rad)
        last = self._last
        learn = (last.mode is Mode.RUN and last.scale >= 1.0 and self._on_law
                 and last.v_mps > 2.0 * self.robot.v_min_mps)
        x, y, yaw = pose if pose is not None else (None, None, None)
        self.realization.observe(
            t_s, last.v_mps, last.omega_radps,
            lambda v_s: self.law.membrane_rate_radps(r_m, theta_rad, v_s, self.robot),
            slope, learn, x, y, yaw, yaw_rate_radps)

    def _horizon(self, t_s: float, est=None) -> tuple[float, float]:
        """(h, τ): the law is evaluated on the state predicted h ahead of the estimate, and
        the motors' lag τ is inverted on top (lag_compensation inverse): h + τ is lead_s plus
        the estimate's age (its stamp) plus the realization's delays; τ the robot file's motor
        lag plus the realization's motor delay. With lag_compensation prediction (or lead_s 0)
        τ = 0 and h is all of it."""
        lead = self.config.lead_s
        if lead == LEAD_AUTO:
            lead = self.auto_lead_s()
        if lead <= 0.0:
            return 0.0, 0.0
        if est is not None:
            lead = max(0.0, lead + est.extra_delay_s)
        h = lead + max(0.0, t_s - self._rates[0])
        if self.config.lag_compensation != 'inverse':
            return h, 0.0
        tau = self.robot.motor_time_constant_s + (est.motor_delay_s if est is not None else 0.0)
        tau = min(max(tau, 0.0), h)
        return h - tau, tau

    def _advance(self, h: float) -> tuple[float, float]:
        """(r, θ) advanced by h with the measured rates:
        ṙ = v cos θ,  θ̇ = ω − v sin θ / r   (θ = ψ − φ, φ̇ = v sin θ / r)."""
        r, theta = self.r_m, self.theta_rad
        if h <= 0.0:
            return r, theta
        _t0, v, w = self._rates
        r_new = r + v * math.cos(theta) * h
        theta_new = theta + (w - v * math.sin(theta) / max(r, 1e-3)) * h
        if not self.law.contains(r_new):
            return r, theta
        return r_new, theta_new

    def auto_lead_s(self) -> float:
        """lead_s auto: what of the loop delay the estimate's age does not hold: the motor lag
        of the robot file plus the mean hold of a command, half the measured command interval
        (half a control period until one was measured)."""
        interval = self.command_interval_s or 1.0 / self.config.control_rate_hz
        return self.robot.motor_time_constant_s + 0.5 * interval

    def _zero(self, mode: Mode, reason: str) -> Command:
        if self.realization is not None:
            self.realization.reset_dynamics()
        self.limiter.reset(0.0)
        self._on_law = False
        self._ramp_from = None
        return self._out(0.0, 0.0, mode, reason)

    def _out(self, v: float, omega: float, mode: Mode, reason: str) -> Command:
        v, omega, s = saturate(self.robot, v, omega)
        left, right = wheel_speeds_radps(self.robot, v, omega)
        self._last = Command(v, omega, left, right, mode, reason, s)
        return self._last

    def reset(self) -> None:
        self.safety.reset()
