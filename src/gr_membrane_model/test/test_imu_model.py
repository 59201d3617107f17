"""ImuSimulator against independent references: rest on a flat floor, the steady-orbit formulas
of imu_tilt_and_control.md §1, and finite differences of the 3-D path and of the attitude."""
import math

from gr_membrane_model.core.imu_model import body_frame, ImuNoise, ImuSimulator
from gr_membrane_model.core.membrane_profile import flat_floor, MembraneProfile
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

G = 9.80665


def parabolic_membrane(depth_m=0.25, radius_m=1.2):
    """z = depth (r/R)²: an analytic sag whose slope γ grows outward (≈ 20°/m)."""
    r = np.linspace(0.0, radius_m, 241)
    return MembraneProfile(name='parabolic_test', r_table_m=r,
                           z_table_m=depth_m * (r / radius_m) ** 2, radius_m=radius_m)


def test_flat_floor_at_rest_reads_plus_g_on_z():
    sim = ImuSimulator(flat_floor(), ImuNoise.none())
    s = sim.sample(0.3, -0.2, 0.7, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(s.linear_acceleration_mps2, [0.0, 0.0, G], atol=1e-12)
    np.testing.assert_allclose(s.angular_velocity_radps, [0.0, 0.0, 0.0], atol=1e-12)
    yaw = Rotation.from_quat(s.orientation_xyzw).as_euler('ZYX')
    np.testing.assert_allclose(yaw, [0.7, 0.0, 0.0], atol=1e-12)


def test_flat_floor_turn_in_place_reads_yaw_rate_only():
    sim = ImuSimulator(flat_floor(), ImuNoise.none())
    s = sim.sample(0.0, 0.0, 0.0, 0.0, 0.0, 0.8)
    np.testing.assert_allclose(s.angular_velocity_radps, [0.0, 0.0, 0.8], atol=1e-12)


@pytest.mark.parametrize('r_m,v_mps', [(0.3, 0.6), (0.5, 0.3), (0.9, 0.5)])
def test_steady_tangential_orbit_matches_the_closed_form(r_m, v_mps):
    """§1: body y downslope, f = (0, a_c cos γ − g sin γ, a_c sin γ + g cos γ),
    ω = (0, −Ω sin γ, Ω cos γ) with a_c = v²/r, Ω = v/r."""
    mem = parabolic_membrane()
    sim = ImuSimulator(mem, ImuNoise.none())
    phi = 0.4
    x, y = r_m * math.cos(phi), r_m * math.sin(phi)
    omega = v_mps / r_m
    s = sim.sample(x, y, phi + math.pi / 2, v_mps, 0.0, omega)
    gam = mem.gamma_rad(r_m)    # PCHIP of the table: within 2e-5 rad of the analytic slope
    assert gam == pytest.approx(math.atan(2 * 0.25 * r_m / 1.2 ** 2), abs=2e-5)
    a_c = v_mps ** 2 / r_m
    np.testing.assert_allclose(
        s.linear_acceleration_mps2,
        [0.0, a_c * math.cos(gam) - G * math.sin(gam), a_c * math.sin(gam) + G * math.cos(gam)],
        atol=1e-9)
    np.testing.assert_allclose(s.angular_velocity_radps,
                               [0.0, -omega * math.sin(gam), omega * math.cos(gam)], atol=1e-9)
    assert s.gamma_rad == pytest.approx(gam, abs=1e-12)


def test_attitude_z_axis_is_the_surface_normal_and_x_projects_on_the_heading():
    mem = parabolic_membrane()
    sim = ImuSimulator(mem, ImuNoise.none())
    x, y, psi = 0.5, -0.4, 2.1
    s = sim.sample(x, y, psi, 0.0, 0.0, 0.0)
    rot = Rotation.from_quat(s.orientation_xyzw).as_matrix()
    r = math.hypot(x, y)
    dz = mem.dz_dr(r)
    normal = np.array([-dz * x / r, -dz * y / r, 1.0])
    np.testing.assert_allclose(rot[:, 2], normal / np.linalg.norm(normal), atol=1e-6)
    assert math.atan2(rot[1, 0], rot[0, 0]) == pytest.approx(psi, abs=1e-12)


def _path(mem, t, x0=0.7, y0=0.1, psi0=1.9):
    """A wandering path with varying speed and turn rate: (x, y, ψ, v, v̇, ψ̇) at times t."""
    dt = t[1] - t[0]
    v = 0.35 + 0.15 * np.sin(0.9 * t)
    dv = 0.15 * 0.9 * np.cos(0.9 * t)
    dpsi = 0.8 * np.sin(0.5 * t) + 0.3
    xs, ys, ps = [x0], [y0], [psi0]
    for i in range(len(t) - 1):
        # classical RK4 on ẋ = v cos ψ / |X|, ẏ = v sin ψ / |X|, ψ̇ = u(t)
        def f(tt, st):
            x, y, p = st
            vv = 0.35 + 0.15 * math.sin(0.9 * tt)
            uu = 0.8 * math.sin(0.5 * tt) + 0.3
            r = math.hypot(x, y)
            s = float(mem.dz_dr(r))
            proj = s * (x * math.cos(p) + y * math.sin(p)) / r
            nx = math.sqrt(1 + proj ** 2)
            return np.array([vv * math.cos(p) / nx, vv * math.sin(p) / nx, uu])
        st = np.array([xs[-1], ys[-1], ps[-1]])
        k1 = f(t[i], st)
        k2 = f(t[i] + dt / 2, st + dt / 2 * k1)
        k3 = f(t[i] + dt / 2, st + dt / 2 * k2)
        k4 = f(t[i] + dt, st + dt * k3)
        st = st + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(st[0])
        ys.append(st[1])
        ps.append(st[2])
    return np.array(xs), np.array(ys), np.array(ps), v, dv, dpsi


def test_specific_force_equals_second_derivative_of_the_3d_path_plus_gravity():
    """Independent check of the kinematic part: central differences of (x, y, z(r))."""
    r = np.linspace(0.0, 1.2, 241)
    # a smooth analytic profile with curvature of both signs (no PCHIP kinks at these radii)
    z = 0.2 * (r / 1.2) ** 2 - 0.05 * np.exp(-(r / 0.3) ** 2)
    mem = MembraneProfile(name='mixed', r_table_m=r, z_table_m=z, radius_m=1.2)
    sim = ImuSimulator(mem, ImuNoise.none())
    dt = 1e-3
    t = np.arange(0.0, 3.0, dt)
    xs, ys, ps, v, dv, dpsi = _path(mem, t)
    zs = np.array([mem.z_m(math.hypot(a, b)) for a, b in zip(xs, ys)])
    pos = np.column_stack([xs, ys, zs])
    errs, werrs = [], []
    for i in range(200, len(t) - 200, 97):
        acc = (pos[i + 5] - 2 * pos[i] + pos[i - 5]) / (5 * dt) ** 2
        f_b, w_b, rot = sim.true_body(xs[i], ys[i], ps[i], v[i], dv[i], dpsi[i])
        ref = rot.T @ (acc + np.array([0.0, 0.0, G]))
        errs.append(np.abs(ref - f_b).max())
        r_plus, _ = body_frame(mem, xs[i + 1], ys[i + 1], ps[i + 1])
        r_minus, _ = body_frame(mem, xs[i - 1], ys[i - 1], ps[i - 1])
        skew = rot.T @ (r_plus - r_minus) / (2 * dt)
        w_ref = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        werrs.append(np.abs(w_ref - w_b).max())
        # the speed along the surface matches the path's own 3-D speed
        vel = (pos[i + 1] - pos[i - 1]) / (2 * dt)
        assert np.linalg.norm(vel) == pytest.approx(v[i], rel=2e-3)
    # PCHIP's z'' is piecewise, so the finite differences see small kinks: mm/s² level
    assert max(errs) < 0.01, max(errs)
    assert max(werrs) < 1e-3, max(werrs)


def test_mount_rotation_rotates_readings_into_the_sensor_axes():
    mem = parabolic_membrane()
    base = ImuSimulator(mem, ImuNoise.none())
    tilted = ImuSimulator(mem, ImuNoise.none(), mount_rpy_rad=(0.02, -0.03, 0.5))
    a = base.sample(0.6, 0.2, 1.0, 0.4, 0.1, 0.3)
    b = tilted.sample(0.6, 0.2, 1.0, 0.4, 0.1, 0.3)
    r_m = Rotation.from_euler('ZYX', [0.5, -0.03, 0.02]).as_matrix()
    np.testing.assert_allclose(b.linear_acceleration_mps2, r_m.T @ a.linear_acceleration_mps2,
                               atol=1e-12)
    np.testing.assert_allclose(b.angular_velocity_radps, r_m.T @ a.angular_velocity_radps,
                               atol=1e-12)
    assert np.linalg.norm(b.linear_acceleration_mps2) == pytest.approx(
        np.linalg.norm(a.linear_acceleration_mps2))


def test_noise_has_the_documented_bias_and_spread_and_is_seeded():
    noise = ImuNoise(seed=3)
    sims = [ImuSimulator(flat_floor(), noise) for _ in range(2)]
    zeros = np.zeros(4000)
    reads = [s.sample_batch(zeros + 0.1, zeros, zeros, zeros, zeros, zeros)
             .linear_acceleration_mps2 for s in sims]
    np.testing.assert_array_equal(reads[0], reads[1])
    err = reads[0] - np.array([0.0, 0.0, G])
    np.testing.assert_allclose(err.mean(axis=0), noise.accel_bias_mps2, atol=4 * 0.02 / 60)
    np.testing.assert_allclose(err.std(axis=0), noise.accel_noise_mps2, rtol=0.06)


def test_readings_saturate_at_the_range():
    noise = ImuNoise(accel_noise_mps2=0.0, gyro_noise_radps=0.0, accel_bias_mps2=(0, 0, 0),
                     gyro_bias_radps=(0, 0, 0), accel_range_mps2=2 * G, gyro_range_radps=1.0)
    sim = ImuSimulator(flat_floor(), noise)
    s = sim.sample(0.5, 0.0, math.pi / 2, 2.0, 0.0, 4.0)   # a_c = 8 m/s², ω = 4 rad/s
    assert s.angular_velocity_radps[2] == 1.0
    assert s.true_angular_velocity_radps[2] == pytest.approx(4.0)


def test_noise_rejects_a_negative_sigma():
    with pytest.raises(ValueError, match='accel_noise_mps2 must be a finite number >= 0'):
        ImuNoise(accel_noise_mps2=-1.0)


def test_batch_sampling_equals_one_at_a_time():
    mem = parabolic_membrane()
    sim = ImuSimulator(mem, ImuNoise.none(), mount_rpy_rad=(0.01, 0.02, 0.3))
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.8, 0.8, 20), rng.uniform(-0.8, 0.8, 20)
    psi, v = rng.uniform(-3, 3, 20), rng.uniform(0, 0.6, 20)
    dv, dpsi = rng.uniform(-0.2, 0.2, 20), rng.uniform(-1, 1, 20)
    batch = sim.sample_batch(x, y, psi, v, dv, dpsi)
    for i in range(20):
        one = sim.sample(x[i], y[i], psi[i], v[i], dv[i], dpsi[i])
        np.testing.assert_allclose(batch.linear_acceleration_mps2[i],
                                   one.linear_acceleration_mps2, atol=1e-12)
        np.testing.assert_allclose(batch.angular_velocity_radps[i], one.angular_velocity_radps,
                                   atol=1e-12)
        assert abs(abs(batch.orientation_xyzw[i] @ one.orientation_xyzw) - 1) < 1e-12
