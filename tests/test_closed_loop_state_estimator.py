"""The state estimator core: finite-difference velocity, rejection, re-initialisation."""
import math

from gr_membrane_model.core.plant import quaternion_xyzw
from gr_tracking_bridge.core.state_estimator import PoseDifferentiator, StateConfig, \
    yaw_from_quaternion
import numpy as np
import pytest


def _line(f, n=50, v=(0.1, 0.05), yaw=0.3, dt=1 / 240, t0=0.0):
    out = None
    for i in range(n):
        t = t0 + i * dt
        out = f.update(t, v[0] * t, v[1] * t, 0.0, yaw)
    return out


def test_constant_velocity_line_gives_the_exact_body_velocity():
    f = PoseDifferentiator(StateConfig())
    st = _line(f)
    speed = math.hypot(0.1, 0.05)
    heading = math.atan2(0.05, 0.1)
    assert st.v_forward_mps == pytest.approx(speed * math.cos(heading - 0.3), abs=1e-9)
    assert st.v_left_mps == pytest.approx(speed * math.sin(heading - 0.3), abs=1e-9)
    assert st.yaw_rate_radps == pytest.approx(0.0, abs=1e-12)
    assert all(v > 0 for v in st.pose_var + st.twist_var)


def test_first_sample_has_no_velocity_information():
    f = PoseDifferentiator(StateConfig())
    st = f.update(0.0, 0.1, 0.2, 0.0, 0.0)
    assert st.twist_var[0] >= 1e5


def test_yaw_rate_unwraps_across_pi():
    f = PoseDifferentiator(StateConfig())
    st = None
    for i in range(40):
        yaw = math.pi - 0.2 + 0.5 * i / 240
        st = f.update(i / 240, 0.0, 0.0, 0.0, math.atan2(math.sin(yaw), math.cos(yaw)))
    assert st.yaw_rate_radps == pytest.approx(0.5, rel=1e-6)


@pytest.mark.parametrize('bad', [float('nan'), float('inf')])
def test_non_finite_pose_is_rejected(bad):
    f = PoseDifferentiator(StateConfig())
    _line(f, n=5)
    assert f.update(1.0, bad, 0.0, 0.0, 0.0) is None
    assert f.rejected == 1


def test_out_of_order_and_jumping_poses_are_rejected_then_reinitialised():
    cfg = StateConfig(max_speed_mps=3.0, max_rejections_in_row=3)
    f = PoseDifferentiator(cfg)
    _line(f, n=10)
    t = 9 / 240
    assert f.update(t - 0.01, 0.0, 0.0, 0.0, 0.3) is None         # out of order
    assert f.update(t + 1 / 240, 1.0, 1.0, 0.0, 0.3) is None      # 1.4 m in 4 ms
    assert f.update(t + 2 / 240, 1.0, 1.0, 0.0, 0.3) is None
    st = f.update(t + 3 / 240, 1.0, 1.0, 0.0, 0.3)                # third in a row: relocate
    assert st is not None and (st.x_m, st.y_m) == (1.0, 1.0)
    assert f.rejected == 4


def test_missing_sample_is_counted():
    f = PoseDifferentiator(StateConfig())
    assert f.update(0.0) is None
    assert f.missing == 1


def test_velocity_noise_is_filtered():
    rng = np.random.default_rng(0)
    cfg = StateConfig(position_sigma_m=0.0005, velocity_cutoff_hz=5.0)
    f = PoseDifferentiator(cfg)
    vs = []
    for i in range(2400):
        t = i / 240
        st = f.update(t, 0.1 * t + 0.0005 * rng.standard_normal(),
                      0.0005 * rng.standard_normal(), 0.0, 0.0)
        if i > 240:
            vs.append(st.v_forward_mps)
    raw_sigma = math.sqrt(2) * 0.0005 * 240
    assert np.mean(vs) == pytest.approx(0.1, abs=0.005)
    assert np.std(vs) < 0.25 * raw_sigma
    # the reported variance is the right order of magnitude
    assert st.twist_var[0] == pytest.approx(np.var(vs), rel=0.5)


def test_yaw_of_a_tilted_quaternion_is_the_horizontal_heading():
    c, s = math.cos(0.2), math.sin(0.2)
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])          # roll 0.2 rad
    for yaw in (-3.0, -1.0, 0.5, 2.9):
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                       [0, 0, 1]])
        assert yaw_from_quaternion(*quaternion_xyzw(rz @ tilt)) == pytest.approx(yaw, abs=1e-12)
