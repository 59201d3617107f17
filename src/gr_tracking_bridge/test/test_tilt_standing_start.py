"""Tilt filter at a standing start (issue 11): known start, covariance gate, no drift at rest."""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.imu_model import ImuNoise, ImuSimulator
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_tracking_bridge.core.tilt import TiltFilter, TiltFilterParams
import numpy as np
import pytest


def _still(filt, sim, r_m, seconds, rate_hz=100.0, t0=0.0):
    out = []
    for i in range(int(seconds * rate_hz)):
        s = sim.sample(r_m, 0.0, 1.0, 0.0, 0.0, 0.0)
        est = filt.update(t0 + i / rate_hz, s.linear_acceleration_mps2, s.angular_velocity_radps,
                          0.0, 0.0, True)
        out.append(est)
    return out


@pytest.fixture
def lab():
    return load_membrane(resolve_config('membranes', 'lab_spandex'))


def test_a_robot_held_still_keeps_its_radius_estimate(lab):
    """Unknown start: the filter converges at rest and then does not walk away (the issue's
    0 → 0.43 m drift of a robot sitting still)."""
    sim = ImuSimulator(lab, ImuNoise(accel_bias_mps2=(0.0, 0.0, 0.0)))
    filt = TiltFilter(lab, TiltFilterParams(imu_rate_hz=100.0))
    est = [e for e in _still(filt, sim, 0.4, 120.0) if e is not None and e.initialized]
    r = np.array([e.r_m for e in est])
    sig = np.array([math.sqrt(e.var_r_m2) for e in est])
    t = np.array([e.t_s for e in est])
    late = t > 20.0
    assert abs(r[late].mean() - 0.4) < 0.01
    assert np.ptp(r[late]) < 0.01                          # no drift while still
    assert sig[-1] <= sig[np.searchsorted(t, 20.0)] * 1.001  # σ_r does not grow at rest


def test_known_start_and_covariance_gate(lab):
    sim = ImuSimulator(lab, ImuNoise(accel_bias_mps2=(0.0, 0.0, 0.0)))
    p = TiltFilterParams(imu_rate_hz=100.0, initial_r_m=0.3, initial_theta_rad=1.2,
                         initial_sigma_r_m=0.003, initial_sigma_theta_rad=0.02,
                         gate_sigma_r_m=0.02, gate_sigma_theta_rad=0.1, startup_bias_s=2.0)
    filt = TiltFilter(lab, p)
    est = _still(filt, sim, 0.3, 1.0)
    assert not any(filt.gate_open(e) for e in est if e is not None)   # start-up window
    est = _still(filt, sim, 0.3, 2.0, t0=1.0)
    last = est[-1]
    assert filt.gate_open(last)
    assert last.r_m == pytest.approx(0.3, abs=0.005)
    assert last.theta_horizontal_rad == pytest.approx(1.2, abs=0.02)   # θ from the operator
    # an unknown start with a loose σ and a tight gate stays closed until it converged
    loose = TiltFilter(lab, TiltFilterParams(imu_rate_hz=100.0, gate_sigma_r_m=0.001,
                                             startup_bias_s=1.0))
    est = _still(loose, sim, 0.3, 1.5)
    assert not loose.gate_open(est[-1])


def test_gate_parameters_are_validated():
    with pytest.raises(ValueError, match='gate_sigma_r_m must be in'):
        TiltFilterParams(gate_sigma_r_m=-1.0)
    with pytest.raises(ValueError, match='initial_theta_rad must be in'):
        TiltFilterParams(initial_theta_rad=20.0)
