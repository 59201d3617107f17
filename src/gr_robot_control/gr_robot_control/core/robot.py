"""Robot files (`config/robots/*.yaml`) and differential-drive kinematics.

Format (ROS 2 parameter YAML)::

    /**:
      ros__parameters:
        robot:
          name: lab_vehicle
          wheel_separation_m: 0.08
          wheel_radius_m: 0.016
          max_wheel_speed_radps: 30.0
          max_accel_mps2: 0.5
          max_jerk_mps3: 5.0
          max_omega_radps: 6.0
          v_min_mps: 0.02
          motor_time_constant_s: 0.03
          slope_turn_max_radps: 6.0

Wheel saturation scales v and ω together, so the curvature κ = ω/v of the commanded path is
preserved (diff_drive_controller clamps v and ω separately, which bends the path).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Mapping

from gr_common.core.param_schema import from_mapping, param, validate_fields
from gr_membrane_model.core.spacetime_file import read_ros_parameters


class RobotFileError(ValueError):
    """A robot file is malformed; the message names the field and value."""


@dataclass(frozen=True)
class RobotParams:
    """Geometry and limits of the differential-drive vehicle."""

    name: str = param('lab_vehicle', '', 'robot name')
    wheel_separation_m: float = param(
        0.08, 'm', 'distance between the wheel contact points; wrong → wrong turn rate',
        min=0.0, min_open=True, max=2.0)
    wheel_radius_m: float = param(0.016, 'm', 'wheel radius; wrong → wrong speed',
                                  min=0.0, min_open=True, max=0.5)
    max_wheel_speed_radps: float = param(
        30.0, 'rad/s', 'wheel speed limit; both wheels are scaled together above it',
        min=0.0, min_open=True)
    max_accel_mps2: float = param(0.5, 'm/s²', 'limit on the commanded dv/dt',
                                  min=0.0, min_open=True)
    max_jerk_mps3: float = param(5.0, 'm/s³', 'limit on the change of the commanded dv/dt',
                                 min=0.0, min_open=True)
    max_omega_radps: float = param(6.0, 'rad/s', 'yaw-rate limit (applied preserving curvature)',
                                   min=0.0, min_open=True)
    v_min_mps: float = param(0.02, 'm/s', 'floor of v in ω = a_n / max(v, v_min)',
                             min=0.0, min_open=True)
    motor_time_constant_s: float = param(
        0.03, 's', 'first-order motor lag of the wheels (used by the simulated plant)', min=0.0)
    slope_turn_max_radps: float = param(
        6.0, 'rad/s', 'most the membrane slope can yaw the vehicle through its speed-controlled '
        'wheels and their friction; below the speed where k_mem sin θ / v would exceed it the '
        "slope's turn falls to 0 at rest (plant model, controller compensation)",
        min=0.0, min_open=True)

    wheel_radius_left_m: float = param(
        0.0, 'm', 'left wheel radius where calibrated (gr-calibrate wheels); 0 = wheel_radius_m',
        min=0.0, max=0.5)
    wheel_radius_right_m: float = param(
        0.0, 'm', 'right wheel radius where calibrated; 0 = wheel_radius_m', min=0.0, max=0.5)
    wheel_radius_left_sigma_m: float = param(
        0.0, 'm', "1σ of the left radius (a calibration's; 0 = not calibrated)", min=0.0)
    wheel_radius_right_sigma_m: float = param(
        0.0, 'm', '1σ of the right radius (0 = not calibrated)', min=0.0)
    wheel_separation_sigma_m: float = param(
        0.0, 'm', '1σ of wheel_separation_m (0 = not calibrated)', min=0.0)

    def __post_init__(self):
        validate_fields(self)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> 'RobotParams':
        return from_mapping(cls, mapping)

    @property
    def radius_left_m(self) -> float:
        return self.wheel_radius_left_m or self.wheel_radius_m

    @property
    def radius_right_m(self) -> float:
        return self.wheel_radius_right_m or self.wheel_radius_m

    @property
    def max_speed_mps(self) -> float:
        return self.max_wheel_speed_radps * min(self.radius_left_m, self.radius_right_m)


def load_robot(path: str | Path) -> RobotParams:
    """Load a robot file; RobotFileError names the file and the field."""
    params = read_ros_parameters(path, RobotFileError).get('robot')
    if not isinstance(params, Mapping):
        raise RobotFileError(f'{path}: expected /**: ros__parameters: robot: {{...}}')
    try:
        return RobotParams.from_mapping(params)
    except (TypeError, ValueError) as exc:
        raise RobotFileError(f'{path}: robot.{exc}') from None


def wheel_speeds_radps(robot: RobotParams, v_mps: float,
                       omega_radps: float) -> tuple[float, float]:
    """(left, right) wheel speeds: v_L,R = v ∓ ω b/2, φ̇ = v_wheel / R_L,R (each wheel's own
    radius where the robot file has them)."""
    half = 0.5 * robot.wheel_separation_m
    return ((v_mps - omega_radps * half) / robot.radius_left_m,
            (v_mps + omega_radps * half) / robot.radius_right_m)


def body_twist(robot: RobotParams, left_radps: float, right_radps: float) -> tuple[float, float]:
    """(v, ω) from wheel speeds (inverse of `wheel_speeds_radps`)."""
    vl, vr = left_radps * robot.radius_left_m, right_radps * robot.radius_right_m
    return 0.5 * (vl + vr), (vr - vl) / robot.wheel_separation_m


def saturate(robot: RobotParams, v_mps: float, omega_radps: float) -> tuple[float, float, float]:
    """(v, ω, s): both scaled by one s ≤ 1 so wheel and yaw-rate limits hold; κ = ω/v kept."""
    left, right = wheel_speeds_radps(robot, v_mps, omega_radps)
    s = 1.0
    peak = max(abs(left), abs(right))
    if peak > robot.max_wheel_speed_radps:
        s = robot.max_wheel_speed_radps / peak
    if abs(omega_radps) * s > robot.max_omega_radps:
        s = robot.max_omega_radps / abs(omega_radps)
    if not math.isfinite(s):
        return 0.0, 0.0, 0.0
    return v_mps * s, omega_radps * s, s
