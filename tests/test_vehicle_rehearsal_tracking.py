"""The rehearsal's commanded-vs-realised analysis (vehicle_rehearsal.command_tracking).

A truth log built by integrating the vehicle law itself (no ROS, no emulator): the wheels
realise their setpoints exactly, so every ratio is 1 and the heading error against the law is
0; an injected turn-rate error inside an emulator stall (a gap of the log) and a held setpoint
(a host stall) are attributed to their own class, not to the running loop.
"""
import math

from gr_bringup.cli.vehicle_rehearsal import command_tracking
from gr_common.core.paths import resolve_config
from gr_membrane_model.core.plant import read_wheel_geometry
from gr_membrane_model.core.spacetime_file import load_spacetime
import numpy as np
import pytest


@pytest.fixture(scope='module')
def tables():
    return load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))


def _law_log(tables, t_end_s=30.0, dt=0.02):
    wheels = read_wheel_geometry(resolve_config('robots', 'lab_vehicle'))
    rw, b = wheels.wheel_radius_m, wheels.wheel_separation_m
    x, y, yaw = 0.5, 0.0, math.radians(116.0)
    rows = []
    for i in range(int(t_end_s / dt)):
        r = math.hypot(x, y)
        th = yaw - math.atan2(y, x)
        v = float(tables.v_mps(r))
        w = float(tables.k_mps2(r)) * math.sin(th) / v
        left, right = (v - w * b / 2) / rw, (v + w * b / 2) / rw
        rows.append([i * dt, x, y, 0.0, yaw, v, left, right, w])
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw += w * dt
    return np.asarray(rows)


def test_the_law_itself_is_tracked_exactly(tables):
    got = command_tracking(_law_log(tables), tables, 'lab_vehicle')
    for key in ('v_cmd_over_law', 'omega_cmd_over_law', 'v_real_over_cmd',
                'omega_real_over_cmd'):
        assert got[key] == pytest.approx(1.0, abs=1e-9), key
    for part in got['heading_error_vs_law'].values():
        assert abs(part['heading_error_mrad_per_orbit']) < 1e-6
    assert got['emulator_log_gaps_over_0p1_s'] == 0
    assert got['heading_error_vs_law']['host_stalls']['time_s'] == 0.0


def test_stalls_are_attributed_to_their_class(tables):
    data = _law_log(tables)
    # an emulator stall: 1 s of the log missing, the turn 0.01 rad/s off through it
    gap = (data[:, 0] > 10.0) & (data[:, 0] < 11.0)
    data[np.argmax(gap) - 1, 8] += 0.01
    # a host stall: the setpoints held for 0.5 s (the realised turn follows them)
    held = (data[:, 0] >= 20.0) & (data[:, 0] < 20.5)
    data[held, 6:8] = data[np.argmax(held), 6:8]
    data = data[~gap]
    got = command_tracking(data, tables, 'lab_vehicle')['heading_error_vs_law']
    periods = 30.0 / 59.155
    assert got['emulator_stalls']['time_s'] == pytest.approx(1.0, abs=1e-6)
    assert (got['emulator_stalls']['heading_error_mrad_per_orbit'] * periods
            == pytest.approx(10.0, rel=0.02))
    assert got['host_stalls']['time_s'] == pytest.approx(0.5, abs=0.03)
    assert abs(got['running']['heading_error_mrad_per_orbit']) < 1e-6
