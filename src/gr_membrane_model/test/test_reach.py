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
