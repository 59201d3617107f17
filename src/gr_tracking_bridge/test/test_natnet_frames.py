"""Y-up → Z-up and membrane calibration, checked against rotation matrices built independently."""
from __future__ import annotations

import math

from gr_tracking_bridge.core.natnet.frames import (MembraneCalibration, motive_to_membrane,
                                                   to_z_up, yaw_of)
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

R_X90 = Rotation.from_euler('x', 90, degrees=True)     # Motive Y-up world → ROS Z-up world


def test_z_up_stream_is_left_unchanged():
    pose = ((1.0, 2.0, 3.0), (0.1, 0.2, 0.3, 0.9))
    assert to_z_up(*pose, 'z') == pose


def test_unknown_up_axis_is_rejected():
    with pytest.raises(ValueError, match="up_axis must be 'z' or 'y', got 'x'"):
        to_z_up((0, 0, 0), (0, 0, 0, 1), 'x')


def test_motive_up_becomes_ros_up():
    (x, y, z), _ = to_z_up((0.0, 1.0, 0.0), (0, 0, 0, 1), 'y')
    assert (x, y, z) == (0.0, 0.0, 1.0)


def test_y_up_conversion_is_the_conjugation_by_plus_90_about_x():
    rng = np.random.default_rng(0)
    for _ in range(200):
        p = rng.normal(size=3)
        q = Rotation.random(random_state=rng)
        p_ros, q_ros = to_z_up(tuple(p), tuple(q.as_quat()), 'y')
        assert np.allclose(p_ros, R_X90.apply(p))
        want = R_X90 * q * R_X90.inv()      # rotates world and body axes
        assert np.allclose(Rotation.from_quat(q_ros).as_matrix(), want.as_matrix(), atol=1e-12)


def test_calibration_maps_the_calibration_body_to_identity_at_the_origin():
    rng = np.random.default_rng(1)
    for _ in range(50):
        origin = rng.normal(size=3)
        yaw = rng.uniform(-math.pi, math.pi)
        q = Rotation.from_euler('z', yaw).as_quat()
        cal = MembraneCalibration.from_body(tuple(origin), tuple(q))
        assert cal.yaw_rad == pytest.approx(yaw)
        pos, quat = cal.apply(tuple(origin), tuple(q))
        assert np.allclose(pos, 0.0, atol=1e-12)
        assert abs(abs(quat[3]) - 1.0) < 1e-12
        # a point 1 m along the body's x lands on membrane +x
        ahead = origin + Rotation.from_euler('z', yaw).apply([1.0, 0.0, 0.0])
        pos, _ = cal.apply(tuple(ahead), (0, 0, 0, 1))
        assert np.allclose(pos, (1.0, 0.0, 0.0), atol=1e-12)


def test_motive_to_membrane_preserves_distances_and_heading_differences():
    cal = MembraneCalibration((0.5, -0.2, 0.1), 0.7)
    a, qa = motive_to_membrane((0.1, 0.2, 0.3), (0, 0, 0, 1), 'y', cal)
    b, qb = motive_to_membrane((0.4, 0.2, -0.1), (0, math.sin(0.25), 0, math.cos(0.25)), 'y',
                               cal)
    assert math.dist(a, b) == pytest.approx(math.dist((0.1, 0.2, 0.3), (0.4, 0.2, -0.1)))
    assert yaw_of(qb) - yaw_of(qa) == pytest.approx(0.5)
