"""The sim graph's lockstep loop without ROS: plant → mocap → state estimate → controller.

The same core objects the nodes wrap (`PlantSim`, `PoseDifferentiator`, `Controller`), called in
the order the lockstep graph (`gr-demo`, plant `lockstep_rate_hz`, controller `trigger: state`)
calls them:

    tick k: the plant integrates [t_k−1, t_k] with the command it holds, then emits the mocap
    pose of t_k (stamped at capture) → the state estimate of t_k → the controller, which steps
    when the estimate reaches a control instant; its command is the plant's for the next tick.

So a run here is the graph's run minus DDS, thousands of times faster: sweeps over the reach
map, error budgets and calibration routines run in seconds. `tests/test_closed_loop_sweep.py`
checks it against the real graph on the same start.

The truth (`gr_membrane_model.core.truth`) goes to the plant only: the state estimate and the
controller keep the files' beliefs. `LawPerturbation` injects the error sources of the budget
(`gr_membrane_model.core.budget`) one at a time, where no file mismatch produces one alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Mapping

from gr_membrane_model.core.membrane_profile import flat_floor, MembraneProfile
from gr_membrane_model.core.orbits import analyze_orbit, OrbitStats, predict_orbit
from gr_membrane_model.core.plant import PlantConfig, PlantSim, WheelGeometry
from gr_membrane_model.core.spacetime_file import SpacetimeTables
from gr_membrane_model.core.truth import NOMINAL, Truth
from gr_robot_control.core.controller import ControlLaw, Controller, ControllerConfig
from gr_robot_control.core.robot import RobotParams
from gr_tracking_bridge.core.state_estimator import (PoseDifferentiator, StateConfig,
                                                     yaw_from_quaternion)
import numpy as np


@dataclass(frozen=True)
class LawPerturbation:
    """Errors injected between the controller and the plant (all 0: none).

    speed_scale: the wheels realise (1 + s) v of the command with the normal acceleration kept
    (ω / (1 + s)); turn_scale: ω × (1 + s) (the wheels' share of the normal acceleration);
    radius_bias_m / heading_bias_rad: added to the controller's r̂ / θ̂."""

    speed_scale: float = 0.0
    turn_scale: float = 0.0
    radius_bias_m: float = 0.0
    heading_bias_rad: float = 0.0


@dataclass
class LoopRun:
    """A closed-loop run: ground truth at every tick and the orbit against its prediction."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    t_start_s: float                 # the analysed window starts here (on the law, settled)
    measured: OrbitStats | None = None
    predicted: OrbitStats | None = None
    initial: dict = field(default_factory=dict)
    controller: Controller | None = None
    realization: list = field(default_factory=list)    # (t, Realization) once a second

    @property
    def precession_rel_error(self) -> float:
        return (self.measured.precession_rad_per_orbit
                / self.predicted.precession_rad_per_orbit - 1.0)

    @property
    def period_rel_error(self) -> float:
        return self.measured.radial_period_s / self.predicted.radial_period_s - 1.0


def run_loop(tables: SpacetimeTables, r0_m: float, heading_rad: float, duration_s: float,
             membrane: MembraneProfile | None = None, robot: RobotParams = RobotParams(),
             wheels: WheelGeometry | None = None, truth: Truth = NOMINAL,
             believed_membrane: MembraneProfile | None = None,
             controller: Mapping[str, Any] | None = None, mocap_rate_hz: float = 50.0,
             substeps: int = 2, standing_start: bool | None = None,
             perturbation: LawPerturbation = LawPerturbation(),
             state: StateConfig = StateConfig(), settle_s: float = 0.25) -> LoopRun:
    """Drive `duration_s` from (r0, θ0 = heading) on `membrane` (None: flat floor).

    `controller`: ControllerConfig fields (default: gr-demo's, control at the mocap rate,
    lead_s 0.04, trigger state). The controller reads `believed_membrane` (default: the
    membrane) and `robot`, and the plant's driver turns (v, ω) into wheel speeds with the
    robot's geometry; the plant drives on `truth` applied to `membrane` and `wheels` (the
    physical robot's file; default: the robot's geometry)."""
    membrane = membrane if membrane is not None else flat_floor()
    believed = believed_membrane if believed_membrane is not None else membrane
    standing = (not membrane.is_flat) if standing_start is None else standing_start
    driver = robot_wheels(robot)
    wheels = wheels or driver
    v0 = 0.0 if standing else float(tables.v_mps(r0_m))
    plant = PlantSim(PlantConfig(mocap_rate_hz=mocap_rate_hz, substeps=substeps,
                                 imu_rate_hz=0.0, initial_x_m=r0_m, initial_y_m=0.0,
                                 initial_yaw_rad=heading_rad, initial_v_mps=v0,
                                 cmd_timeout_s=10.0), membrane, wheels, truth, driver)
    ccfg = {'control_rate_hz': mocap_rate_hz, 'lead_s': 0.04, 'trigger': 'state',
            'estop_settle_s': 0.0, **(controller or {})}
    ctrl = Controller(ControllerConfig(**ccfg), ControlLaw(tables, believed), robot)
    est = PoseDifferentiator(state)
    p = perturbation
    period_ns = int(round(1e9 / ctrl.config.control_rate_hz))
    next_due = 0
    n = int(math.ceil(duration_s * mocap_rate_hz))
    rows = np.empty((n, 5))
    t_engaged = None
    trace = []
    for i in range(n):
        plant.tick()
        t = plant.t_s
        tr = plant.truth()
        rows[i] = (t, tr.x_m, tr.y_m, tr.yaw_rad, tr.v_mps)
        for t_cap, x, y, z, q in plant.mocap():
            s = est.update(t_cap, x, y, z, yaw_from_quaternion(*q))
            if s is None:
                continue
            known = s.twist_var[0] < 1e5
            r = math.hypot(s.x_m, s.y_m) + p.radius_bias_m
            theta = s.yaw_rad - math.atan2(s.y_m, s.x_m) + p.heading_bias_rad
            ctrl.update_state(t, r, theta, s.v_forward_mps if known else None,
                              s.yaw_rate_radps if known else 0.0, stamp_s=t_cap,
                              pose=(s.x_m, s.y_m, s.yaw_rad))
            t_ns = int(round(t_cap * 1e9))
            if t_ns >= next_due:
                next_due = (t_ns // period_ns + 1) * period_ns
                cmd = ctrl.step(t)
                if cmd.mode.value not in ('waiting',) and t_engaged is None:
                    t_engaged = t
                v, w = cmd.v_mps, cmd.omega_radps
                if p.speed_scale or p.turn_scale:
                    v, w = v * (1 + p.speed_scale), w * (1 + p.turn_scale) / (1 + p.speed_scale)
                plant.set_command(v, w, t)
        if ctrl.realization is not None and i % int(mocap_rate_hz) == 0:
            trace.append((t, ctrl.realization.estimate))
    t_all = rows[:, 0]
    t_start = _start_on_law(rows, tables, t_engaged, settle_s, standing)
    keep = t_all >= t_start - 1e-9
    run = LoopRun(t_all, rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], t_start,
                  controller=ctrl, realization=trace)
    _compare(run, tables, keep)
    return run


def robot_wheels(robot: RobotParams) -> WheelGeometry:
    """The plant's geometry of a robot file (per-wheel radii where it has them)."""
    return WheelGeometry(robot.wheel_separation_m, robot.wheel_radius_m,
                         robot.motor_time_constant_s, robot.slope_turn_max_radps,
                         robot.wheel_radius_left_m, robot.wheel_radius_right_m)


def _start_on_law(rows: np.ndarray, tables, t_engaged, settle_s: float, standing: bool) -> float:
    """gr-demo's experiment start: the controller's first command + settle_s; from rest, the
    first sample on the law's speed (|v − v(r)| ≤ 1 %) + settle_s."""
    t0 = rows[0, 0] if t_engaged is None else t_engaged
    if not standing:
        return t0 + settle_s
    after = rows[rows[:, 0] >= t0]
    r = np.hypot(after[:, 1], after[:, 2])
    inside = (r >= tables.r_min_m) & (r <= tables.r_max_m)
    v_law = np.full(r.shape, np.nan)
    v_law[inside] = tables.v_mps(r[inside])
    ok = np.flatnonzero(np.abs(after[:, 4] - v_law) <= 0.01 * v_law)
    return float((after[ok[0], 0] if ok.size else t0) + settle_s)


def _compare(run: LoopRun, tables, keep: np.ndarray) -> None:
    """The measured orbit over the window against the prediction from its own first state
    (gr-demo's comparison: same functions, no smoothing on the noise-free truth)."""
    t, x, y = run.t_s[keep], run.x_m[keep], run.y_m[keep]
    phi0 = math.atan2(y[0], x[0])
    r0 = math.hypot(x[0], y[0])
    heading = (run.yaw_rad[keep][0] - phi0 + math.pi) % (2 * math.pi) - math.pi
    run.initial = {'r0_m': r0, 'heading_deg': math.degrees(heading)}
    run.measured = analyze_orbit(t - t[0], x, y, smooth=False)
    pred = predict_orbit(tables, r0, heading_rad=heading, t_end_s=float(t[-1] - t[0]),
                         n_samples=max(2000, t.size))
    run.predicted = analyze_orbit(pred.t, pred.x_m, pred.y_m, smooth=False)


def duration_for(tables, r0_m: float, heading_rad: float, orbits: float = 3.0,
                 settle_s: float = 0.25, standing: bool = False) -> float:
    """Sim time that holds `orbits` whole radial periods between measured periapses (the
    first comes up to a period after the start), plus the start-up from rest."""
    probe = predict_orbit(tables, r0_m, heading_rad=heading_rad, t_end_s=400.0, n_samples=8000)
    st = analyze_orbit(probe.t, probe.x_m, probe.y_m, smooth=False)
    extra = 2.0 if standing else 0.0
    return settle_s + extra + (orbits + 1.15) * st.radial_period_s
