"""ControlLaw evaluates the spacetime file's own interpolant, on floats (issue 14, item 3)."""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_membrane_model.core.orbits import metric_of_tables
from gr_membrane_model.core.programming import Program
from gr_membrane_model.core.spacetime_file import load_spacetime, OutOfTableError
from gr_robot_control.core.controller import ControlLaw
import numpy as np
import pytest


@pytest.mark.parametrize('name', ['schwarzschild_paper', 'schwarzschild_isotropic',
                                  'membrane_emergent'])
def test_control_law_is_the_programmed_v_and_k_to_the_table_rtol(name):
    tables = load_spacetime(resolve_config('spacetimes', name))
    p = tables.params
    prog = Program(metric=metric_of_tables(tables), r0_m=p['spacetime.r0_m'],
                   v0_mps=p['spacetime.v0_mps'], energy=p['spacetime.energy'],
                   r_min_m=tables.r_min_m, r_max_m=tables.r_max_m)
    law = ControlLaw(tables, flat_floor())
    rng = np.random.default_rng(0)
    # the radii the lab drives at, where |k| is well above the 1e-4 max|k| floor
    for r in rng.uniform(max(0.01, tables.r_min_m), min(1.0, tables.r_max_m), 300):
        assert law.target_speed_mps(r) == pytest.approx(prog.v_mps(r), rel=1e-9)
        assert law.turn_accel_mps2(r, math.pi / 2) == pytest.approx(prog.k_mps2(r), rel=1e-9)


def test_control_law_equals_the_tables_numpy_interpolant_on_a_membrane():
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_paper'))
    mem = load_membrane(resolve_config('membranes', 'lab_spandex'))
    law = ControlLaw(tables, mem)
    rng = np.random.default_rng(1)
    for r, th in zip(rng.uniform(tables.r_min_m, tables.r_max_m, 200),
                     rng.uniform(-math.pi, math.pi, 200)):
        assert law.target_speed_mps(r) == pytest.approx(tables.v_mps(r), rel=1e-13)
        want = (tables.k_mps2(r) - mem.k_mps2(r)) * math.sin(th)
        assert law.turn_accel_mps2(r, th) == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_control_law_refuses_radii_outside_the_table():
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_paper'))
    law = ControlLaw(tables, flat_floor())
    for r in (tables.r_min_m, tables.r_max_m):
        assert law.contains(r) and law.target_speed_mps(r) > 0
    for r in (tables.r_min_m * 0.999, tables.r_max_m * 1.001, float('nan')):
        assert not law.contains(r)
        with pytest.raises(OutOfTableError, match='outside the table'):
            law.target_speed_mps(r)
        with pytest.raises(OutOfTableError, match='schwarzschild_paper'):
            law.turn_accel_mps2(r, 1.0)
