"""`gr-spacetime budget` against the closed loop (issue 24 item 4): each row's sensitivity, the
offline law with one error switched on, against lockstep closed-loop runs of the graph's loop
(`gr_robot_control.core.closed_loop`, realization off: the budget is the feed-forward law's)
with that perturbation alone, ± its size (central differences, as the budget's): within 20 %
of the effect. On the strong-field eccentric start (e 0.62), flat floor and designed membrane.
"""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.budget import budget
from gr_membrane_model.core.membrane_profile import flat_floor
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_membrane_model.core.truth import Truth
from gr_robot_control.core.closed_loop import duration_for, LawPerturbation, run_loop
from gr_robot_control.core.robot import load_robot
import pytest

R0, HEADING = 0.3, math.radians(60.0)
ROBOT = load_robot(resolve_config('robots', 'lab_vehicle'))

pytestmark = pytest.mark.accuracy     # make test-accuracy (tools/run_tests.py)


@pytest.fixture(scope='module')
def strong():
    return load_spacetime(resolve_config('spacetimes', 'schwarzschild_strong'))


def _closed(tables, membrane, lead_s=0.04, **kw):
    run = run_loop(tables, R0, HEADING, duration_for(tables, R0, HEADING, 3),
                   membrane=membrane, robot=ROBOT, standing_start=False, settle_s=0.0,
                   controller={'realization': 'off', 'lead_s': lead_s}, **kw)
    return run.measured.precession_rad_per_orbit, run.measured.radial_period_s


def _check(name, b, plus, minus, base, size):
    p_rel = (plus[0] - minus[0]) / (2 * size * base[0])
    t_rel = (plus[1] - minus[1]) / (2 * size * base[1])
    s = b.sensitivity[name]
    assert p_rel == pytest.approx(s.precession_rel, rel=0.2), (name, p_rel, s.precession_rel)
    assert t_rel == pytest.approx(s.period_rel, rel=0.2), (name, t_rel, s.period_rel)
    return p_rel, t_rel


def test_each_row_on_the_flat_floor(strong):
    b = budget(strong, None, R0, HEADING)
    base = _closed(strong, flat_floor())
    rows = {'speed_scale': 1e-3, 'turn_scale': 1e-3, 'radius_bias_m': 1e-3,
            'heading_bias_rad': 5e-3}
    for name, h in rows.items():
        plus = _closed(strong, flat_floor(), perturbation=LawPerturbation(**{name: h}))
        minus = _closed(strong, flat_floor(), perturbation=LawPerturbation(**{name: -h}))
        _check(name, b, plus, minus, base, h)
    # latency: 4 ms of unmodelled mocap latency (one-sided: a latency is never negative; the
    # effect is not symmetric about the nominal loop, whose lead is ~1.5 ms off its optimum)
    late = _closed(strong, flat_floor(), truth=Truth(mocap_latency_s=0.004))
    s = b.sensitivity['latency_s']
    assert (late[0] / base[0] - 1) / 0.004 == pytest.approx(s.precession_rel, rel=0.2)
    assert (late[1] / base[1] - 1) / 0.004 == pytest.approx(s.period_rel, rel=0.2)


def test_the_membranes_rows_on_the_designed_membrane(strong, tmp_path):
    from gr_bringup.cli.demo_membrane import design_membrane
    from gr_membrane_model.core.membrane_profile import load_membrane
    mem = load_membrane(design_membrane(strong, tmp_path))
    b = budget(strong, mem, R0, HEADING)
    base = _closed(strong, mem)
    for name in ('k_coefficient_scale', 'membrane_depth_scale'):
        plus = _closed(strong, mem, truth=Truth(**{name: 1.01}))
        minus = _closed(strong, mem, truth=Truth(**{name: 0.99}))
        _check(name, b, plus, minus, base, 0.01)
    plus = _closed(strong, mem, perturbation=LawPerturbation(speed_scale=1e-3))
    minus = _closed(strong, mem, perturbation=LawPerturbation(speed_scale=-1e-3))
    _check('speed_scale', b, plus, minus, base, 1e-3)
    late = _closed(strong, mem, truth=Truth(mocap_latency_s=0.004))
    s = b.sensitivity['latency_s']
    assert (late[0] / base[0] - 1) / 0.004 == pytest.approx(s.precession_rel, rel=0.2)
    # the membrane does the turning: the wheels' share of it hardly matters, in both
    plus = _closed(strong, mem, perturbation=LawPerturbation(turn_scale=0.01))
    assert abs(plus[0] / base[0] - 1) < 0.002
    assert abs(b.sensitivity['wheel_turn_scale'].precession_rel * 0.01) < 0.002
