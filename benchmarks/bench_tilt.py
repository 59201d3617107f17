"""Tilt filter cost per sample, beside bare baselines measured in the same run.

Figures:
- the full pipeline (`TiltFilter.update`: mount, bias, compensation, imufusion AHRS, γ/θ, EKF
  predict + gated update) per IMU sample, vs imufusion `update_no_magnetometer` alone;
- the EKF step alone (`RThetaEkf` predict + 2-row update) vs filterpy 2.0.0
  `ExtendedKalmanFilter` predict + update on the same model;
- the plant's `ImuSimulator.sample` per call (what the simulated plant pays per IMU tick);
- accuracy on one Schwarzschild orbit (r RMS, θ RMS, γ bias) vs the same filter without the
  kinematic compensation.

    python benchmarks/bench_tilt.py [--quick]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402, I100
import numpy as np  # noqa: E402


def _per_call_us(fn, n: int, repeat: int = 5) -> tuple[float, list[float]]:
    best, times = benchlib.best_of(lambda: [fn(i) for i in range(n)], repeat)
    return best / n * 1e6, [t / n * 1e6 for t in times]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true')
    args = ap.parse_args(argv)
    import imufusion
    from filterpy.kalman import ExtendedKalmanFilter
    from gr_membrane_model.core.imu_model import ImuNoise, ImuSimulator
    from gr_membrane_model.core.membrane_profile import load_membrane
    from gr_common.core.paths import resolve_config
    from gr_tracking_bridge.core.tilt import RThetaEkf, SlopeTable, TiltFilter, TiltFilterParams
    from gr_tracking_bridge.core.tilt import offline as off

    n = 2000 if args.quick else 10000
    repeat = 3 if args.quick else 5
    rate = 200.0
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    circ = off.circle(mem, 0.5, 0.3, n / rate, rate)
    imu = off.simulate_imu(mem, circ, ImuNoise(seed=0))
    acc, gyr = imu.linear_acceleration_mps2, imu.angular_velocity_radps
    acc_l, gyr_l = acc.tolist(), gyr.tolist()
    v = circ.v_mps.tolist()

    # --- full pipeline vs imufusion alone
    state = {}

    def fresh_filter():
        f = TiltFilter(mem, TiltFilterParams(initial_r_m=0.5, startup_bias_s=0.0))
        for i in range(700):      # past the AHRS start-up ramp, EKF initialised
            f.update(i / rate, acc_l[i % n], gyr_l[i % n], v[i % n], 0.0, False)
        state['f'] = f
        state['t0'] = 700 / rate

    fresh_filter()

    def pipeline(i):
        state['f'].update(state['t0'] + i / rate, acc_l[i], gyr_l[i], v[i], 0.0, False)

    def run_pipeline():
        fresh_filter()
        for i in range(n):
            pipeline(i)

    best, times = benchlib.best_of(run_pipeline, repeat)
    # subtract the warm-up (700 samples) measured separately
    warm, _ = benchlib.best_of(fresh_filter, repeat)
    pipe_us = max(best - warm, 1e-9) / n * 1e6

    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=200, convention=imufusion.CONVENTION_NWU,
                                             gain=0.5, gyroscope_range=2000.0,
                                             acceleration_rejection=10.0,
                                             magnetic_rejection=0.0, rejection_timeout=1000))
    g_deg = np.degrees(gyr)
    a_g = acc / 9.80665
    rows_g = [g_deg[i] for i in range(n)]
    rows_a = [a_g[i] for i in range(n)]

    def fusion(i):
        ahrs.set_sample_period(0.005)
        ahrs.update_no_magnetometer(rows_g[i], rows_a[i])

    fusion_us, _ = _per_call_us(fusion, n, repeat)

    # --- EKF step alone vs filterpy EKF on the same model
    params = TiltFilterParams()
    table = SlopeTable(mem)
    ekf = RThetaEkf(table, params)
    ekf.initialize(0.5, math.pi / 2, 1e-4, 1e-3)
    g05 = table.lookup(0.5)[0]

    def ours(i):
        ekf.predict(0.005, 0.3, 0.6)
        ekf.update(g05, math.pi / 2, params.sigma_gamma_rad ** 2, 1e-3)

    ours_us, _ = _per_call_us(ours, n, repeat)

    fp = ExtendedKalmanFilter(dim_x=2, dim_z=2)
    fp.x = np.array([0.5, math.pi / 2])
    fp.P = np.diag([1e-4, 1e-3])
    fp.R = np.diag([params.sigma_gamma_rad ** 2, 1e-3])
    fp.Q = np.diag([params.q_r_mps ** 2, params.q_theta_radps ** 2]) * 0.005
    z = np.array([g05, math.pi / 2])

    def hx(x):
        return np.array([table.lookup(float(x[0]))[0], x[1]])

    def hj(x):
        return np.array([[table.lookup(float(x[0]))[1], 0.0], [0.0, 1.0]])

    def fp_step(i):
        r, th = float(fp.x[0]), float(fp.x[1])
        c = math.cos(table.lookup(r)[0])
        fp.F = np.array([[1.0, -0.005 * 0.3 * c * math.sin(th)],
                         [0.005 * 0.3 * c * math.sin(th) / r ** 2,
                          1.0 - 0.005 * 0.3 * c * math.cos(th) / r]])
        fp.predict()
        fp.x = np.array([r + 0.005 * 0.3 * math.cos(th) * c,
                         th + 0.005 * (0.6 - 0.3 * math.sin(th) * c / r)])
        fp.update(z, hj, hx)

    fp_us, _ = _per_call_us(fp_step, n, repeat)

    # --- the plant's IMU model per call
    sim = ImuSimulator(mem, ImuNoise(seed=0))
    xs, ys, hs = circ.x_m.tolist(), circ.y_m.tolist(), circ.heading_rad.tolist()
    w = circ.heading_rate_radps.tolist()
    m_sim = min(n, 2000)

    def sim_one(i):
        sim.sample(xs[i], ys[i], hs[i], v[i], 0.0, w[i])

    sim_us, _ = _per_call_us(sim_one, m_sim, repeat)
    t0 = time.perf_counter()
    off.simulate_imu(mem, circ, ImuNoise(seed=0))
    batch_us = (time.perf_counter() - t0) / n * 1e6

    # --- accuracy on a Schwarzschild orbit, with vs without compensation
    from gr_membrane_model.core.metrics import SchwarzschildIsotropic
    from gr_membrane_model.core.programming import program_metric
    from gr_tracking_bridge.core.tilt.calibration import fit_imu_mount
    mount_true = (0.012, -0.015, 0.0)
    spin = off.spin_in_place(1.0, 0.0, 1.0, 4 * 2 * math.pi + 0.5, rate)
    simu = off.simulate_imu(mem, spin, ImuNoise(seed=11), mount_true)
    mount = fit_imu_mount(simu.linear_acceleration_mps2, simu.angular_velocity_radps,
                          1 / rate).mount_rpy_rad
    prog = program_metric(SchwarzschildIsotropic(0.0031), 0.05, 0.225, r_max_m=1.2)
    t_orbit = 40.0 if args.quick else 80.0
    orb = off.vehicle_trajectory(prog, mem, 0.15, 1.2, t_orbit, rate)
    traj = off.rest(orb.x_m[0], orb.y_m[0], orb.heading_rad[0], 2.0, rate).then(orb)
    oimu = off.simulate_imu(mem, traj, ImuNoise(seed=1), mount_true)
    res = {}
    for comp in (True, False):
        f = TiltFilter(mem, TiltFilterParams(mount_rpy_rad=mount, compensate=comp))
        run = off.run_filter(f, traj, oimu.linear_acceleration_mps2, oimu.angular_velocity_radps)
        m = run.mask(t_min_s=7.0, r_lo_m=0.15, r_hi_m=1.0)
        res[comp] = (run.r_rms_m(m), math.degrees(run.theta_rms_rad(m)),
                     math.degrees(run.gamma_bias_rad(m)))
    circ_fast = off.circle(mem, 0.5, 0.5, 20.0, rate)
    ctraj = off.rest(circ_fast.x_m[0], circ_fast.y_m[0], circ_fast.heading_rad[0], 2.0,
                     rate).then(circ_fast)
    cimu = off.simulate_imu(mem, ctraj, ImuNoise(seed=2), mount_true)
    cres = {}
    for comp in (True, False):
        f = TiltFilter(mem, TiltFilterParams(mount_rpy_rad=mount, compensate=comp,
                                             initial_r_m=0.5))
        run = off.run_filter(f, ctraj, cimu.linear_acceleration_mps2, cimu.angular_velocity_radps)
        m = run.mask(t_min_s=7.0)
        cres[comp] = (run.r_rms_m(m), math.degrees(run.theta_rms_rad(m)),
                      math.degrees(run.gamma_bias_rad(m)))

    budget_us = 1e6 / rate
    figures = [
        benchlib.figure('tilt filter cost per IMU sample (full pipeline)', pipe_us, 'us',
                        baseline='imufusion update_no_magnetometer alone',
                        baseline_value=fusion_us,
                        ratio_meaning='pipeline / bare AHRS',
                        goal='< 5 % of the 200 Hz period (250 us)', met=pipe_us < 0.05 * budget_us,
                        samples=n),
        benchlib.figure('EKF [r, theta] predict + 2-row update', ours_us, 'us',
                        baseline='filterpy 2.0.0 ExtendedKalmanFilter predict + update, '
                                 'same model',
                        baseline_value=fp_us, ratio_meaning='ours / filterpy (lower is faster)'),
        benchlib.figure('ImuSimulator.sample per call (plant IMU tick)', sim_us, 'us',
                        baseline='ImuSimulator.sample_batch per sample', baseline_value=batch_us,
                        ratio_meaning='single / batched'),
        benchlib.figure('r RMS on a Schwarzschild orbit, r in [0.15, 1.0] m', res[True][0] * 1e3,
                        'mm', baseline='same filter, compensation off',
                        baseline_value=res[False][0] * 1e3, goal='<= 10 mm',
                        met=res[True][0] <= 0.01, orbit_s=t_orbit),
        benchlib.figure('theta RMS on a Schwarzschild orbit', res[True][1], 'deg',
                        baseline='same filter, compensation off', baseline_value=res[False][1],
                        goal='<= 2 deg', met=res[True][1] <= 2.0),
        benchlib.figure('gamma bias on a Schwarzschild orbit', abs(res[True][2]), 'deg',
                        baseline='same filter, compensation off',
                        baseline_value=abs(res[False][2]), goal='<= 0.2 deg',
                        met=abs(res[True][2]) <= 0.2),
        benchlib.figure('gamma bias on a steady 0.5 m/s orbit at r = 0.5 m', abs(cres[True][2]),
                        'deg', baseline='same filter, compensation off',
                        baseline_value=abs(cres[False][2]), goal='<= 0.2 deg',
                        met=abs(cres[True][2]) <= 0.2),
        benchlib.figure('r RMS on a steady 0.5 m/s orbit at r = 0.5 m', cres[True][0] * 1e3, 'mm',
                        baseline='same filter, compensation off',
                        baseline_value=cres[False][0] * 1e3, goal='<= 10 mm',
                        met=cres[True][0] <= 0.01),
    ]
    benchlib.write_result('tilt', figures, quick=args.quick, pipeline_times_us=[
        (t - warm) / n * 1e6 for t in times], schwarzschild=res, circle=cres)
    return 0


if __name__ == '__main__':
    sys.exit(main())
