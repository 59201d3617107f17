"""gr-spacetime reach and core.reach (issue 11)."""
import json
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.cli.spacetime import main
from gr_membrane_model.core.membrane_profile import load_membrane
from gr_membrane_model.core.reach import orbit_reach, reach_map, RobotLimits
from gr_membrane_model.core.spacetime_file import load_spacetime
import pytest


def test_reach_of_the_emergent_metric_and_its_orbit_outside_the_actuator(capsys):
    assert main(['reach', 'membrane_emergent', '--membrane', 'lab_spandex', '--r0', '0.3',
                 '--heading-deg', '90', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    o = out['orbit']
    assert o['ok'] and not o['enters_actuator'] and not o['leaves_membrane']
    assert out['actuator_radius_m'] < o['periapsis_m'] < o['apoapsis_m'] <= 0.3 + 1e-6
    assert o['radial_period_s'] > 0 and math.isfinite(o['precession_rad_per_orbit'])


def test_a_start_that_falls_into_the_actuator_is_reported(capsys):
    # 0.1 m/s on lab_spandex from 0.3 m: far below the circular speed, it plunges
    tables = load_spacetime(resolve_config('spacetimes', 'membrane_emergent'))
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    plan = orbit_reach(tables, mem, RobotLimits(), 0.3, math.radians(10.0))
    assert plan.enters_actuator and not plan.ok
    assert 'enters the actuator' in plan.describe()
    assert main(['reach', 'membrane_emergent', '--membrane', 'lab_spandex', '--r0', '0.3',
                 '--heading-deg', '10']) == 1
    assert 'enters the actuator' in capsys.readouterr().out


def test_reach_map_flags_where_the_wheels_cannot_add_the_turning():
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))
    m = reach_map(tables, None, RobotLimits())
    assert m.short_intervals_m and m.short_intervals_m[0][1] < 0.05    # near the horizon
    assert m.contains(0.5) and not m.contains(0.002)


def test_reach_rejects_a_start_outside_the_table():
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))
    with pytest.raises(ValueError, match='r0_m must lie in the table'):
        orbit_reach(tables, None, RobotLimits(), 5.0, 0.0)


def test_a_start_beyond_the_robot_names_the_limit_that_binds(capsys):
    """Judged by its own orbit (issue 24 item 0): from 0.3 m at 30° the strong-field orbit
    plunges to the table's end and needs more wheel speed and yaw rate than the robot has;
    at 60° it needs 26 of 30 rad/s of wheel speed and is driven."""
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_strong'))
    robot = RobotLimits.from_file(resolve_config('robots', 'lab_vehicle'))
    bad = orbit_reach(tables, None, robot, 0.3, math.radians(30.0))
    assert not bad.ok and 'wheel speed' in bad.limits_exceeded
    assert 'the wheel speed limit binds' in bad.describe()
    good = orbit_reach(tables, None, robot, 0.3, math.radians(60.0))
    assert good.ok and not good.limits_exceeded
    assert good.binding_limit == 'wheel speed'
    assert 20.0 < good.peak_wheel_speed_radps < robot.max_wheel_speed_radps
    assert 0.09 < good.peak_wheel_r_m < 0.11                  # at the periapsis
    assert main(['reach', 'schwarzschild_strong', '--membrane', 'flat_floor', '--r0', '0.3',
                 '--heading-deg', '30', '--json']) == 1
    o = json.loads(capsys.readouterr().out)['orbit']
    assert o['limits_exceeded'] == ['wheel speed', 'yaw rate'] and not o['ok']
