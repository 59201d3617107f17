"""The emulated vehicle is the robot file × the truth: its encoders count the true wheels, which
move it with the true radii; its IMU sits at the true mount; its NatNet poses are late.

Run on the emulator's virtual clock (lockstep, no host) with the motor duties set directly, as
the firmware's PI would hold them."""
from __future__ import annotations

import math

from gr_membrane_model.core.imu_model import mount_rotation
from gr_membrane_model.core.truth import Truth
from gr_robot_control.core.vehicle_emulator import EmulatedVehicle
import numpy as np
import pytest

R_FILE_M, B_FILE_M = 0.016, 0.08        # config/robots/lab_vehicle.yaml


def _vehicle(truth: Truth) -> EmulatedVehicle:
    return EmulatedVehicle('udp', port=0, initial_x_m=0.3, initial_y_m=0.0,
                           initial_yaw_rad=0.0, lockstep_rate_hz=50.0, truth=truth)


def _advance(emu: EmulatedVehicle, seconds: float, step_s: float = 0.002) -> list:
    """Advance the virtual clock; returns (t, x, y, encoder angles) after each step."""
    rows = []
    for _ in range(int(round(seconds / step_s))):
        emu._virtual_ns += int(round(step_s * 1e9))
        emu._advance_plant(0.0)
        tr = emu.plant.truth()
        rows.append((tr.t_s, tr.x_m, tr.y_m, *emu.wheel_angle_rad))
    return rows


@pytest.mark.parametrize('scale', [1.02, 0.97])
def test_ground_speed_differs_from_the_encoder_speed_by_the_true_radius(scale):
    emu = _vehicle(Truth(wheel_radius_scale=(scale, scale)))
    try:
        emu.duty = [0.5, 0.5]                       # 20 rad/s at no load 40 rad/s
        _advance(emu, 0.5)                          # past the motor lag
        (t0, x0, y0, l0, r0), *_, (t1, x1, y1, l1, r1) = _advance(emu, 1.0)
    finally:
        emu.stop()
    ground_mps = math.hypot(x1 - x0, y1 - y0) / (t1 - t0)
    # what the host's wheel odometry infers from the counts, with the robot file's radius
    encoder_mps = R_FILE_M * 0.5 * ((l1 - l0) + (r1 - r0)) / (t1 - t0)
    assert encoder_mps == pytest.approx(20.0 * R_FILE_M, rel=1e-6)     # the wheels' own rate
    assert ground_mps / encoder_mps == pytest.approx(scale, rel=1e-6)
    counts = [emu.hal.encoder(side) for side in (0, 1)]
    assert counts[0] == counts[1] == math.floor(l1 * 1400.0 / (2 * math.pi))


def test_unequal_true_wheels_turn_the_vehicle_while_the_encoders_read_straight():
    sl, sr, sb = 1.01, 0.99, 1.02
    emu = _vehicle(Truth(wheel_radius_scale=(sl, sr), wheel_separation_scale=sb))
    try:
        emu.duty = [0.5, 0.5]
        _advance(emu, 0.5)
        rows = _advance(emu, 1.0)
        yaw_rate = emu.plant.y[4]
    finally:
        emu.stop()
    (_, _, _, l0, r0), (_, _, _, l1, r1) = rows[0], rows[-1]
    assert (l1 - l0) == pytest.approx(r1 - r0, rel=1e-9)    # encoders: equal wheel rotation
    # ω = (φ̇ R s_r − φ̇ R s_l) / (s_b b): the truth's turn, which encoders with the file miss
    assert yaw_rate == pytest.approx(20.0 * R_FILE_M * (sr - sl) / (sb * B_FILE_M), rel=1e-6)
    assert emu.wheel_speeds_radps() == pytest.approx((20.0, 20.0), rel=1e-6)


def test_the_imu_reads_at_the_true_mount_and_natnet_shows_the_latency():
    mount = (0.01, -0.008, 0.0)
    emu = _vehicle(Truth(imu_mount_rpy_rad=mount, mocap_latency_s=0.004))
    try:
        accel, gyro = emu._imu_sample()             # at rest on the flat floor
        want = mount_rotation(mount).T @ np.array([0.0, 0.0, 9.80665])
        np.testing.assert_allclose(accel, want, atol=1e-9)
        np.testing.assert_allclose(gyro, 0.0, atol=1e-12)
        emu.duty = [0.5, 0.6]                       # driving and turning
        rows = _advance(emu, 1.0)
        body, = emu._natnet_bodies(emu.plant.t_s)
    finally:
        emu.stop()
    # 4 ms = two of the emulator's 2 ms plant ticks: the pose shows the truth two rows back
    t, x, y = rows[-3][:3]
    assert emu.plant.t_s - t == pytest.approx(0.004, abs=1e-9)
    assert body.position[:2] == pytest.approx((x, y), abs=1e-12)
    now = emu.plant.truth()
    assert math.hypot(body.position[0] - now.x_m, body.position[1] - now.y_m) > 1e-4
