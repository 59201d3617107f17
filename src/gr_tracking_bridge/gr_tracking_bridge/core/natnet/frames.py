"""Motive world → ROS Z-up → the `membrane` frame (origin at the membrane centre, z up).

`to_z_up` is the ONE place where Motive's Y-up is converted (reference natnet.md §7): a rotation
r of +90° about x applied to world *and* body axes, i.e. position r·p and quaternion r·q·r⁻¹:
(x, y, z) → (x, −z, y), (qx, qy, qz, qw) → (qx, −qz, qy, qw). With Motive streaming Up Axis = Z
it is the identity.

`MembraneCalibration` then moves the Z-up world into the membrane frame: subtract the membrane
origin (expressed in the Z-up world) and rotate by −yaw about z. It can be built from parameters
or from a calibration rigid body placed at the membrane centre with its x axis along the wanted
membrane x.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

UP_AXES = ('z', 'y')

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]    # qx, qy, qz, qw


def to_z_up(position: Sequence[float], orientation: Sequence[float], up_axis: str
            ) -> tuple[Vec3, Quat]:
    """Motive world pose → REP 103 Z-up pose. `up_axis` is Motive's streaming Up Axis."""
    x, y, z = position
    qx, qy, qz, qw = orientation
    if up_axis == 'z':
        return (x, y, z), (qx, qy, qz, qw)
    if up_axis == 'y':
        return (x, -z, y), (qx, -qz, qy, qw)
    raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")


def from_z_up(position: Sequence[float], orientation: Sequence[float], up_axis: str
              ) -> tuple[Vec3, Quat]:
    """The inverse of `to_z_up` (r⁻¹ about x), for the emulator that serves a Y-up stream."""
    x, y, z = position
    qx, qy, qz, qw = orientation
    if up_axis == 'z':
        return (x, y, z), (qx, qy, qz, qw)
    if up_axis == 'y':
        return (x, z, -y), (qx, qz, -qy, qw)
    raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a·b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def yaw_of(q: Sequence[float]) -> float:
    """Yaw (rad) about z of an (x, y, z, w) quaternion, ZYX convention."""
    qx, qy, qz, qw = q
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def yaw_quat(yaw_rad: float) -> Quat:
    return (0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad))


@dataclass(frozen=True)
class MembraneCalibration:
    """Z-up world → membrane: p_m = Rz(−yaw)(p − origin), q_m = qz(−yaw)·q."""

    origin_m: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    @classmethod
    def from_body(cls, position_z_up: Sequence[float], orientation_z_up: Sequence[float]
                  ) -> 'MembraneCalibration':
        """From a calibration body (already Z-up) at the membrane centre, x along membrane x."""
        return cls(tuple(float(v) for v in position_z_up), yaw_of(orientation_z_up))

    def apply(self, position_z_up: Sequence[float], orientation_z_up: Sequence[float]
              ) -> tuple[Vec3, Quat]:
        dx = position_z_up[0] - self.origin_m[0]
        dy = position_z_up[1] - self.origin_m[1]
        dz = position_z_up[2] - self.origin_m[2]
        if self.yaw_rad == 0.0:
            return (dx, dy, dz), tuple(orientation_z_up)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        pos = (c * dx + s * dy, -s * dx + c * dy, dz)
        return pos, quat_multiply(yaw_quat(-self.yaw_rad), orientation_z_up)


def motive_to_membrane(position: Sequence[float], orientation: Sequence[float], up_axis: str,
                       calibration: MembraneCalibration) -> tuple[Vec3, Quat]:
    """As streamed → membrane frame: `to_z_up`, then the calibration."""
    p, q = to_z_up(position, orientation, up_axis)
    return calibration.apply(p, q)
