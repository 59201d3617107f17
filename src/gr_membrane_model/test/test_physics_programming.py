"""Metrics, the safe expression parser and inverse programming (issue 3 items 1, 2)."""
import math

from gr_membrane_model.core.expression import compile_expression, ExpressionError
from gr_membrane_model.core.metrics import make_metric, metric_from_mapping
from gr_membrane_model.core.programming import (integral_V, NotRealizableError, program_metric,
                                                schwarzschild_paper_analytic)
import numpy as np
import pytest

RS = 0.0031


def test_paper_form_energy_and_constant_match_the_checked_numbers():
    prog = program_metric(make_metric('schwarzschild_paper', r_s_m=RS), 0.05, 0.225)
    paper = schwarzschild_paper_analytic(RS, 0.05, 0.225)
    assert prog.energy**2 == pytest.approx(0.995266, abs=1e-6)
    assert paper.C == pytest.approx(-0.0047563, abs=1e-7)
    assert paper.C == pytest.approx(1 - 1 / prog.energy**2, rel=1e-12)


def test_three_inverse_paths_agree_for_the_paper_form():
    metric = make_metric('schwarzschild_paper', r_s_m=RS)
    prog = program_metric(metric, 0.05, 0.225)
    paper = schwarzschild_paper_analytic(RS, 0.05, 0.225)
    r = np.geomspace(0.004, 0.6, 25)
    np.testing.assert_allclose(prog.V(r), paper.V(r), rtol=1e-11)
    np.testing.assert_allclose(prog.k_mps2(r), paper.k_mps2(r), rtol=1e-10)
    np.testing.assert_allclose(integral_V(metric, 0.05, 0.225, r[::4]), prog.V(r[::4]),
                               rtol=1e-9)


@pytest.mark.parametrize('kind, consts, r0, v0', [
    ('schwarzschild_isotropic', {'r_s_m': RS}, 0.05, 0.225),
    ('membrane_emergent', {'v_mps': 0.2}, 0.3, 0.2),
    ('expression', {'alpha2': 'exp(-0.02/r)', 'phi2': '1 + 0.01/r'}, 0.2, 0.15),
])
def test_integral_solution_agrees_with_the_closed_form(kind, consts, r0, v0):
    metric = make_metric(kind, **consts)
    prog = program_metric(metric, r0, v0, r_max_m=1.0)
    r = np.linspace(max(prog.r_min_m, 0.02) * 1.01, prog.r_max_m * 0.99, 3)
    np.testing.assert_allclose(integral_V(metric, r0, v0, r), prog.V(r), rtol=1e-8)
    assert prog.V(r0) == pytest.approx(v0**2, rel=1e-13)


@pytest.mark.parametrize('membrane', [None, 'lab_spandex_analytic'])
def test_membrane_emergent_metric_programs_back_to_constant_speed_and_its_own_k(membrane):
    metric = make_metric('membrane_emergent', v_mps=0.2, membrane=membrane)
    prog = program_metric(metric, 0.3, 0.2, r_min_m=0.0, r_max_m=1.2)
    assert (prog.r_min_m, prog.r_max_m) == (0.0, 1.2)
    r = np.linspace(0.0, 1.2, 13)
    # 1 − α²/E² = v² e^{−K/v²} reaches 1e-17 at the rim: computed without cancellation
    np.testing.assert_allclose(prog.v_mps(r), 0.2, rtol=1e-13)
    mem = metric.membrane
    np.testing.assert_allclose(prog.k_mps2(r), mem.k_mps2(r) * mem.psi(r), rtol=1e-6, atol=1e-12)


def test_realizable_interval_ends_at_the_horizon_and_where_alpha2_reaches_E2():
    prog = program_metric(make_metric('schwarzschild_paper', r_s_m=RS), 0.05, 0.225)
    assert prog.r_min_m == pytest.approx(RS, rel=1e-9)
    assert prog.r_max_m == pytest.approx(RS / (1 - prog.energy**2), rel=1e-9)
    assert prog.V(prog.r_max_m) > 0


def test_asking_outside_the_realizable_interval_raises_the_named_error():
    prog = program_metric(make_metric('schwarzschild_paper', r_s_m=RS), 0.05, 0.225)
    with pytest.raises(NotRealizableError, match='outside the realizable interval'):
        prog.V(0.7)
    with pytest.raises(NotRealizableError, match='not timelike'):
        program_metric(make_metric('flat'), 0.3, 1.5)
    with pytest.raises(NotRealizableError, match='outside the requested interval'):
        program_metric(make_metric('schwarzschild_paper', r_s_m=RS), 0.002, 0.1)
    assert issubclass(NotRealizableError, ValueError)


def test_analytic_metric_derivatives_match_complex_step_of_expressions():
    r = np.geomspace(0.002, 1.0, 30)
    for kind, a2, p2 in (('schwarzschild_paper', '1 - r_s/r', '1/(1 - r_s/r)'),
                         ('schwarzschild_isotropic', '((1 - r_s/(4*r))/(1 + r_s/(4*r)))^2',
                          '(1 + r_s/(4*r))**4')):
        exact = make_metric(kind, r_s_m=RS)
        expr = make_metric('expression', alpha2=a2, phi2=p2, r_s=RS)
        np.testing.assert_allclose(expr.alpha2(r), exact.alpha2(r), rtol=1e-13)
        np.testing.assert_allclose(expr.dalpha2_dr(r), exact.dalpha2_dr(r), rtol=1e-11)
        np.testing.assert_allclose(expr.dphi2_dr(r), exact.dphi2_dr(r), rtol=1e-11)


def test_isotropic_schwarzschild_is_the_areal_metric_in_other_coordinates():
    # areal radius R = r (1 + r_s/4r)²; g_tt must equal 1 − r_s/R
    m = make_metric('schwarzschild_isotropic', r_s_m=RS)
    r = np.geomspace(0.001, 1.0, 20)
    R = r * (1 + RS / (4 * r)) ** 2
    np.testing.assert_allclose(m.alpha2(r), 1 - RS / R, rtol=1e-12)
    np.testing.assert_allclose(np.sqrt(m.phi2(r)) * r, R, rtol=1e-13)


def test_table_metric_reproduces_its_source():
    exact = make_metric('schwarzschild_isotropic', r_s_m=RS)
    r = np.geomspace(0.01, 1.0, 400)
    tab = make_metric('table', r_table_m=r, alpha2_table=exact.alpha2(r),
                      phi2_table=exact.phi2(r))
    q = np.geomspace(0.02, 0.9, 7)
    np.testing.assert_allclose(tab.alpha2(q), exact.alpha2(q), rtol=1e-9)
    np.testing.assert_allclose(tab.dalpha2_dr(q), exact.dalpha2_dr(q), rtol=1e-5)


@pytest.mark.parametrize('text, match', [
    ('__import__("os").system("true")', 'not allowed|unknown name'),
    ('r.real', 'Attribute is not allowed'),
    ('open(r)', "function 'open' is not allowed"),
    ('1 - r_s/', 'syntax error'),
    ('r if r else 1', 'IfExp is not allowed'),
    ('[r]', 'List is not allowed'),
    ('lambda: 1', 'Lambda is not allowed'),
    ('"1"', 'only numbers'),
    ('r < 1', 'Compare is not allowed'),
    ('q * r', "unknown name 'q'"),
    ('', 'non-empty'),
])
def test_malformed_or_unsafe_expressions_give_clear_errors(text, match):
    with pytest.raises(ExpressionError, match=match):
        compile_expression(text, ('r',), {'r_s': RS})


def test_expression_evaluates_arrays_and_caret_power():
    f = compile_expression('2^3 * r + sqrt(r) - pi', ('r',))
    np.testing.assert_allclose(f(np.array([1.0, 4.0])), [9 - math.pi, 34 - math.pi])


def test_bad_metric_constants_name_the_field():
    with pytest.raises(ValueError, match='r_s_m must be a finite number > 0, got -1'):
        make_metric('schwarzschild_paper', r_s_m=-1.0)
    with pytest.raises(ValueError, match='metric kind must be one of'):
        make_metric('kerr')
    with pytest.raises(ValueError, match='alpha2'):
        metric_from_mapping({'kind': 'expression', 'alpha2': 'r +', 'phi2': '1'})
    with pytest.raises(ValueError, match='v_mps must be < 1'):
        make_metric('membrane_emergent', v_mps=2.0)
