"""Accuracy across the reach map, before any mismatch (issue 24 item 0).

The lockstep loop without ROS (`gr_robot_control.core.closed_loop`) over starts spread over the
reach map of `schwarzschild_strong` (eccentricity 0 to 0.6+, as deep as the law's one-energy
family reaches with the periapsis above 1.2× the reach limit; the paper's spacetime adds
e ≈ 0.7), mocap, on the flat floor and on the membrane designed for the spacetime (from rest):
every start within 3 % precession and 0.5 % radial period of the prediction from its own start.
12 starts per surface here; `benchmarks/bench_accuracy.py` runs the same sweep over 20 per
surface (its `nominal sweep` figures). And the loop is the graph's: the real lockstep graph
(`run_demo`) on one eccentric start gives the same error.
"""
import math

from gr_common.core.paths import resolve_config
from gr_membrane_model.core.membrane_profile import flat_floor, load_membrane
from gr_membrane_model.core.reach import reach_map, RobotLimits, spread_starts
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.closed_loop import duration_for, run_loop
from gr_robot_control.core.robot import load_robot
import numpy as np
import pytest

ROBOT = resolve_config('robots', 'lab_vehicle')

pytestmark = pytest.mark.accuracy     # make test-accuracy (tools/run_tests.py)


@pytest.fixture(scope='module')
def strong():
    return load_spacetime(resolve_config('spacetimes', 'schwarzschild_strong'))


def _designed(tables, tmp_path_factory):
    from gr_bringup.cli.demo_membrane import design_membrane
    return load_membrane(design_membrane(tables, tmp_path_factory.mktemp('design')))


def _sweep(tables, membrane, n=12):
    limits = RobotLimits.from_file(ROBOT)
    inner = reach_map(tables, membrane, limits).realizable_intervals_m[0][0]
    starts = spread_starts(tables, membrane, limits, n=n, periapsis_min_m=1.2 * inner,
                           r0_m=np.linspace(0.1, 0.4, 7),
                           headings_deg=np.linspace(40.0, 140.0, 11))
    return inner, starts


def _errors(tables, membrane, starts):
    robot = load_robot(ROBOT)
    rows = []
    for s in starts:
        d = duration_for(tables, s.r0_m, s.heading_rad, 3, standing=not membrane.is_flat)
        run = run_loop(tables, s.r0_m, s.heading_rad, d, membrane=membrane, robot=robot)
        rows.append((s, run.measured.n_orbits, run.precession_rel_error, run.period_rel_error))
    return rows


@pytest.mark.parametrize('surface', ['flat_floor', 'designed'])
def test_every_start_across_the_reach_map_within_3_percent(strong, surface, tmp_path_factory):
    membrane = flat_floor() if surface == 'flat_floor' else _designed(strong, tmp_path_factory)
    inner, starts = _sweep(strong, membrane)
    e = [s.eccentricity for s in starts]
    assert len(starts) >= 12
    assert min(e) < 0.1 and max(e) > 0.55                  # near-circular to eccentric
    # down to 1.5× the reach limit, or as deep as e ≤ 0.7 reaches (the designed membrane's
    # limit is its actuator disc, 0.05 m: 1.5× that is an orbit of e > 0.7)
    assert min(s.periapsis_m for s in starts) <= 1.5 * inner or max(e) > 0.65
    assert len({round(s.r0_m, 3) for s in starts}) >= 4    # spread over the map, in and out
    assert {s.heading_rad < math.pi / 2 for s in starts} == {True, False}
    rows = _errors(strong, membrane, starts)
    bad = [(round(s.r0_m, 3), round(math.degrees(s.heading_rad)), round(s.eccentricity, 2),
            f'{p:+.2%}', f'{t:+.3%}') for s, n, p, t in rows
           if n < 3 or abs(p) > 0.03 or abs(t) > 0.005]
    assert not bad, bad


def test_the_papers_spacetime_at_eccentricity_0_7():
    tables = load_spacetime(resolve_config('spacetimes', 'schwarzschild_isotropic'))
    robot = load_robot(ROBOT)
    for r0, heading_deg in ((0.232, 60.0), (0.808, 120.0)):
        h = math.radians(heading_deg)
        run = run_loop(tables, r0, h, duration_for(tables, r0, h, 3), robot=robot)
        assert run.predicted.eccentricity > 0.68
        assert run.measured.n_orbits >= 3
        assert abs(run.precession_rel_error) < 0.03, (r0, heading_deg, run.precession_rel_error)
        assert abs(run.period_rel_error) < 0.005


def test_the_loop_is_the_graphs_on_an_eccentric_start(strong, tmp_path, ros_domain_id):
    """The issue's own start (e 0.63, periapsis 0.10 m): the real lockstep graph and the loop
    miss their predictions by the same amount."""
    from gr_bringup.cli.demo import run_demo
    s = run_demo(tmp_path / 'run', spacetime='schwarzschild_strong', r0_m=0.3,
                 heading_deg=60.0, start_before_periapsis=0.0, orbits=3, quiet=True,
                 domain_id=ros_domain_id, timeout_s=300.0)
    graph_p = s['measured']['precession_rad_per_orbit'] / s['predicted'][
        'precession_rad_per_orbit'] - 1
    graph_t = s['measured']['radial_period_s'] / s['predicted']['radial_period_s'] - 1
    # the loop from the graph's own start (it engaged after the plant had run on a bit)
    r0, h = s['initial']['r0_m'], math.radians(s['initial']['heading_deg'])
    run = run_loop(strong, r0, h, duration_for(strong, r0, h, 3), robot=load_robot(ROBOT))
    assert abs(graph_p) < 0.03 and abs(graph_t) < 0.005           # the fix, in the graph
    assert run.precession_rel_error == pytest.approx(graph_p, abs=0.004)
    assert run.period_rel_error == pytest.approx(graph_t, abs=0.0005)
