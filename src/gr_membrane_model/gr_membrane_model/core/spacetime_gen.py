"""Generate and check spacetime parameter files (format: core/spacetime_file.py).

`generate_parameters(kind, constants, r0_m, v0_mps)` programs the metric (core/programming.py),
picks the table radii adaptively so that the interpolant (not-a-knot quintic spline of v, of k,
and of δ for off-diagonal files) reproduces the exact v(r), k(r) to a relative error below
`TABLE_RTOL` = 1e-9, measured at 7 points inside every table interval (1/8, …, 7/8), and
returns dotted ROS parameters. The relative error of k (and δ) is taken against
max(|k(r)|, 1e-4 max|k|), and that of v against max(v(r), 1e-4 max v), so that a function
through zero (k crossing zero, v at a horizon's double zero) is judged by its scale, not by 0.

Why 1e-9 and quintic: the precession per orbit is a small difference (Δφ ≈ 0.1 rad out of 2π),
so a relative error ε in k or v moves it by ~50 ε relative, and the orbit phase drifts by
~2π ε per radial period; 1e-9 keeps both two orders below the 1e-6 goal (measured in
benchmarks/bench_tables.py). The quintic spline reaches 1e-9 with about as many points as the
0.1.0 cubic spline needed for 1e-6, so the files stay small and load fast.

Table range: the realizable interval around r₀ (V > 0, k finite), clipped to [r_min_m, r_max_m]
(default [0, 1.2 m], the membrane), and pulled in by `EDGE_MARGIN` (0.2 %) at any end where V
vanishes (a horizon or α² = E²), where v ~ √(r − r_edge) could not be tabulated there.

`check_spacetime` re-measures the same error against the metric a file names (v, k, and δ for
the off-diagonal kind) and reports it beside the bound the file claims (`spacetime.table_rtol`).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .metrics import make_metric, Metric, metric_from_mapping
from .programming import NotRealizableError, Program, program_metric
from .spacetime_file import (LEGACY_INTERPOLANT, make_interpolant, SpacetimeFileError,
                             SpacetimeTables, tables_from_parameters)

GENERATOR_VERSION = '0.2.0'
TABLE_RTOL = 1e-9
TABLE_DEGREE = 5
INTERPOLANT = 'not-a-knot quintic spline of v and k against r'
INTERPOLANT_DELTA = 'not-a-knot quintic spline of v, k and delta against r'
LEGACY_RTOL = 1e-6                 # what generator 0.1.0 guaranteed (files without table_rtol)
SCALE_FLOOR = 1e-4                 # relative errors are taken against max(|f|, floor max|f|)
CHECK_FRACTIONS = (0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875)
EDGE_MARGIN = 2e-3
MEMBRANE_RADIUS_M = 1.2
MAX_POINTS = 6000


def _rel_err(exact: np.ndarray, approx: np.ndarray, scale: float) -> np.ndarray:
    return np.abs(approx - exact) / np.maximum(np.abs(exact), scale)


def interpolation_errors(r: np.ndarray, exact: Sequence[Callable], degree: int = TABLE_DEGREE,
                         values: Sequence[np.ndarray] | None = None,
                         fractions: Sequence[float] = CHECK_FRACTIONS) -> list[np.ndarray]:
    """Per interval, the worst relative error of each function's interpolant on the grid r.

    `exact` are the exact functions (vectorised); the interpolant is built from `values` (the
    table, default exact(r)) exactly as `SpacetimeTables` builds it, and compared with exact at
    the given fractions of every interval, against max(|f|, SCALE_FLOOR max|f|).
    """
    out = []
    steps = np.diff(r)
    for j, f in enumerate(exact):
        y = np.asarray(f(r), dtype=float) if values is None else np.asarray(values[j], float)
        spline = make_interpolant(r, y, degree)
        scale = max(SCALE_FLOOR * float(np.max(np.abs(y))), 1e-300)
        err = np.zeros(r.size - 1)
        for q in fractions:
            x = r[:-1] + q * steps
            err = np.maximum(err, _rel_err(np.asarray(f(x), dtype=float), spline(x), scale))
        out.append(err)
    return out


def table_errors(r: np.ndarray, v_exact, k_exact,
                 degree: int = TABLE_DEGREE) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval worst relative error of the interpolants of v and k (see above)."""
    ev, ek = interpolation_errors(r, (v_exact, k_exact), degree)
    return ev, ek


def adaptive_grid(r_lo: float, r_hi: float, *exact: Callable, rtol: float = TABLE_RTOL,
                  n_start: int = 64, degree: int = TABLE_DEGREE) -> np.ndarray:
    """Radii from r_lo to r_hi, bisecting intervals until every interpolant meets rtol/2."""
    if r_lo > 0 and r_hi / r_lo > 20:
        r = np.geomspace(r_lo, r_hi, n_start)
    else:
        r = np.linspace(r_lo, r_hi, n_start)
    reach = (degree + 1) // 2                # the spline is not local: refine the neighbours
    for _ in range(60):
        worst = np.max(interpolation_errors(r, exact, degree), axis=0)
        bad = np.flatnonzero(worst > 0.5 * rtol)
        if bad.size == 0:
            return r
        sel = np.unique(np.clip(bad[:, None] + np.arange(-reach, reach + 1), 0, r.size - 2))
        r = np.union1d(r, r[sel] + 0.5 * (r[sel + 1] - r[sel]))
        if r.size > MAX_POINTS:
            raise NotRealizableError(
                f'cannot tabulate v, k to relative error {rtol} with {MAX_POINTS} points in '
                f'[{r_lo}, {r_hi}] m (worst near r={r[bad[0]]:.6g} m)')
    raise NotRealizableError('table refinement did not converge')


def table_range(program: Program, r_min_m: float | None, r_max_m: float | None) -> tuple:
    lo_req = 0.0 if r_min_m is None else float(r_min_m)
    hi_req = MEMBRANE_RADIUS_M if r_max_m is None else float(r_max_m)
    lo, hi = program.r_min_m, program.r_max_m
    if lo > lo_req:                      # a realizable edge: pull in
        lo = lo * (1.0 + EDGE_MARGIN)
        lo = min(lo, program.r0_m)
    else:
        lo = lo_req
    if hi < hi_req:
        hi = hi - EDGE_MARGIN * hi
        hi = max(hi, program.r0_m)
    else:
        hi = hi_req
    return lo, hi


def generate_parameters(kind: str, constants: Mapping[str, Any], r0_m: float, v0_mps: float,
                        name: str | None = None, description: str | None = None,
                        r_min_m: float | None = None, r_max_m: float | None = None,
                        command: str | None = None) -> dict:
    """Dotted ROS parameters of a spacetime file (see core/spacetime_file.py)."""
    constants = dict(constants)
    if kind == OFFDIAGONAL_KIND:
        return _generate_offdiagonal(constants, r0_m, v0_mps, name, description, r_min_m,
                                     r_max_m, command)
    metric = make_metric(kind, **constants)
    lo_bound = 0.0 if metric.r_singular_m == 0 else None
    prog = program_metric(metric, r0_m, v0_mps,
                          r_min_m=lo_bound if r_min_m is None else r_min_m,
                          r_max_m=MEMBRANE_RADIUS_M if r_max_m is None else r_max_m)
    lo, hi = table_range(prog, r_min_m, r_max_m)
    r = adaptive_grid(lo, hi, prog.v_mps, prog.k_mps2)
    v, k = prog.v_mps(r), prog.k_mps2(r)
    if kind == 'membrane_emergent':            # rebuildable from what the user gave
        metric_params = {'kind': kind, **constants}
    else:
        metric_params = {'kind': kind, **metric.constants()}
    flat: dict[str, Any] = {
        'spacetime.name': name or kind,
        'spacetime.description': (description
                                  or f'{kind} programmed with v({r0_m} m) = {v0_mps} m/s'),
    }
    for key, val in metric_params.items():
        flat[f'spacetime.metric.{key}'] = val
    flat.update({
        'spacetime.r0_m': float(r0_m),
        'spacetime.v0_mps': float(v0_mps),
        'spacetime.energy': float(prog.energy),
    })
    if 'r_s_m' in constants:
        flat['spacetime.r_s_m'] = float(constants['r_s_m'])
    flat.update({
        'spacetime.realizable_r_min_m': float(prog.r_min_m),
        'spacetime.realizable_r_max_m': float(prog.r_max_m),
        'spacetime.r_min_m': float(r[0]),
        'spacetime.r_max_m': float(r[-1]),
        'spacetime.interpolant': INTERPOLANT,
        'spacetime.table_rtol': TABLE_RTOL,
        'spacetime.r_table_m': [float(x) for x in r],
        'spacetime.v_table_mps': [float(x) for x in v],
        'spacetime.k_table_mps2': [float(x) for x in k],
        'spacetime.provenance.generator': 'gr_membrane_model.core.spacetime_gen',
        'spacetime.provenance.generator_version': GENERATOR_VERSION,
        'spacetime.provenance.command': command or '',
    })
    return flat


OFFDIAGONAL_KIND = 'kerr_slow_equatorial'


def _generate_offdiagonal(constants, r0_m, v0_mps, name, description, r_min_m, r_max_m,
                          command) -> dict:
    """Equatorial slow-rotation Kerr (P2's core/offdiagonal.py): v, k and δ tables.

    The vehicle law is a_n = k (sin θ + δ) (Eqs. offDiag1/2); v and k equal the diagonal
    program of the base form, δ(r) carries the g_tφ part. The table radii are refined until v,
    k and δ all meet TABLE_RTOL.
    """
    from .offdiagonal import make_offdiagonal, program_offdiagonal
    om = make_offdiagonal(OFFDIAGONAL_KIND, **constants)
    odp = program_offdiagonal(om, r0_m, v0_mps)
    base = dict(generate_parameters(om.base, {'r_s_m': om.r_s_m}, r0_m, v0_mps, name=name,
                                    r_min_m=r_min_m, r_max_m=r_max_m, command=command))
    r = np.asarray(base['spacetime.r_table_m'])
    r = adaptive_grid(float(r[0]), float(r[-1]), odp.v_mps, odp.k_mps2, odp.delta)
    for key in list(base):
        if key.startswith('spacetime.metric.'):
            del base[key]
    base['spacetime.metric.kind'] = OFFDIAGONAL_KIND
    for key, val in om.constants().items():
        base[f'spacetime.metric.{key}'] = val
    base['spacetime.description'] = description or (
        f'slow-rotation Kerr (a = {om.a_m} m) on {om.base}, v({r0_m} m) = {v0_mps} m/s; '
        'vehicle law a_n = k (sin θ + δ)')
    base['spacetime.name'] = name or OFFDIAGONAL_KIND
    base['spacetime.energy'] = float(odp.energy)
    base['spacetime.r_min_m'] = float(r[0])
    base['spacetime.r_max_m'] = float(r[-1])
    base['spacetime.r_table_m'] = [float(x) for x in r]
    base['spacetime.v_table_mps'] = [float(x) for x in odp.v_mps(r)]
    base['spacetime.k_table_mps2'] = [float(x) for x in odp.k_mps2(r)]
    base['spacetime.delta_table'] = [float(x) for x in odp.delta(r)]
    base['spacetime.interpolant'] = INTERPOLANT_DELTA
    return base


@dataclass(frozen=True)
class CheckReport:
    """What `check_spacetime` verified: the tables and the interpolation error it guarantees."""

    tables: SpacetimeTables
    bound: float                         # spacetime.table_rtol (1e-6 for 0.1.0 files)
    errors: dict | None = None           # measured max relative error per table, or None
    n_intervals: int = 0

    @property
    def verified(self) -> bool:
        return self.errors is not None

    def describe(self) -> str:
        t = self.tables
        kind = {3: 'cubic', 5: 'quintic'}.get(t.degree, f'degree-{t.degree}')
        if not self.verified:
            return (f'{kind} spline, interpolation error not verified (no metric to compare '
                    f'with), claimed < {self.bound:g}')
        errs = ', '.join(f'{k} {v:.2g}' for k, v in self.errors.items())
        text = (f'{kind} spline, max relative interpolation error {errs} at '
                f'{len(CHECK_FRACTIONS)} points in each of {self.n_intervals} intervals; '
                f'guaranteed < {self.bound:g}')
        if t.interpolant == LEGACY_INTERPOLANT or t.degree != TABLE_DEGREE:
            text += (f' (format of generator 0.1.0: regenerate with its recorded command for '
                     f'{TABLE_RTOL:g})')
        return text


def _exact_source(p: Mapping[str, Any], tables: SpacetimeTables, source: str):
    """(name → exact function) of the program the file's metric and energy define, or None."""
    if 'spacetime.energy' not in p or 'spacetime.r0_m' not in p:
        return None
    energy = float(p['spacetime.energy'])
    if p.get('spacetime.metric.kind') == OFFDIAGONAL_KIND:
        from .offdiagonal import program_of_params
        try:
            odp = program_of_params(p, OFFDIAGONAL_KIND)
        except (ValueError, TypeError) as exc:
            raise SpacetimeFileError(f'{source}: spacetime.metric: {exc}') from None
        return {'v': odp.v_mps, 'k': odp.k_mps2, 'delta': odp.delta}
    metric = metric_of_params(p, source)
    if metric is None:
        return None
    prog = Program(metric=metric, r0_m=float(p['spacetime.r0_m']),
                   v0_mps=float(p['spacetime.v0_mps']), energy=energy,
                   r_min_m=tables.r_min_m, r_max_m=tables.r_max_m)
    return {'v': prog.v_mps, 'k': prog.k_mps2}


def check_spacetime(params: Mapping[str, Any], source: str = '<parameters>',
                    check_density: bool = True) -> CheckReport:
    """Full validation: the loader's checks, consistency, and the interpolation error.

    The interpolant the file names is rebuilt from its tables and compared with the exact
    program of the metric it names (v, k; and δ for the off-diagonal kind) at 7 points inside
    every table interval; it must stay below the file's `spacetime.table_rtol` (1e-6 for files
    without it), which the report then guarantees. Raises SpacetimeFileError naming the first
    problem.
    """
    tables = tables_from_parameters(params, source)
    p = tables.params
    for key, val in (('spacetime.r_min_m', tables.r_min_m), ('spacetime.r_max_m', tables.r_max_m)):
        if key in p and not math.isclose(float(p[key]), val, rel_tol=1e-12, abs_tol=1e-15):
            raise SpacetimeFileError(f'{source}: {key} is {p[key]}, but the table spans '
                                     f'[{tables.r_min_m}, {tables.r_max_m}] m')
    if 'spacetime.v0_mps' in p and 'spacetime.r0_m' in p and tables.contains(p['spacetime.r0_m']):
        v0 = tables.v_mps(p['spacetime.r0_m'])
        if not math.isclose(v0, float(p['spacetime.v0_mps']), rel_tol=1e-5):
            raise SpacetimeFileError(f'{source}: v(r0_m) from the table is {v0:.9g} m/s, but '
                                     f'spacetime.v0_mps is {p["spacetime.v0_mps"]}')
    bound = p.get('spacetime.table_rtol', LEGACY_RTOL)
    if not (isinstance(bound, (int, float)) and 0 < bound < 1):
        raise SpacetimeFileError(f'{source}: spacetime.table_rtol must be a number in (0, 1), '
                                 f'got {bound!r}')
    exact = _exact_source(p, tables, source) if check_density else None
    if exact is None:
        return CheckReport(tables, float(bound))
    r = tables.r_table_m
    with np.errstate(all='ignore'):
        v_file_err = np.max(np.abs(exact['v'](r) - tables.v_table_mps)
                            / np.abs(tables.v_table_mps))
    if not v_file_err < 1e-9:
        raise SpacetimeFileError(f'{source}: v_table_mps differs from the metric it names '
                                 f'by {v_file_err:.3g} (relative)')
    values = [tables.v_table_mps, tables.k_table_mps2]
    if 'delta' in exact:
        values.append(np.asarray(p['spacetime.delta_table'], dtype=float))
    errs = interpolation_errors(r, list(exact.values()), tables.degree, values=values)
    worst_each = np.max(errs, axis=0)
    worst = float(worst_each.max())
    if not worst < bound:
        i = int(np.argmax(worst_each))
        hint = ('' if tables.degree == TABLE_DEGREE else
                '; a file of generator 0.1.0: regenerate it with its recorded command')
        raise SpacetimeFileError(
            f'{source}: tables too sparse: interpolant relative error {worst:.3g} >= '
            f'{bound:g} (spacetime.table_rtol) between r={r[i]:.6g} and {r[i + 1]:.6g} m'
            + hint)
    return CheckReport(tables, float(bound), {k: float(e.max()) for k, e in zip(exact, errs)},
                       r.size - 1)


def check_parameters(params: Mapping[str, Any], source: str = '<parameters>',
                     check_density: bool = True) -> SpacetimeTables:
    """`check_spacetime(...).tables`: raises SpacetimeFileError naming the first problem."""
    return check_spacetime(params, source, check_density).tables


def metric_of_params(p: Mapping[str, Any], source: str = '<parameters>') -> Metric | None:
    """The metric named by `spacetime.metric.*`, or None if absent; SpacetimeFileError if bad."""
    m = {k[len('spacetime.metric.'):]: v for k, v in p.items()
         if k.startswith('spacetime.metric.')}
    if not m or m.get('kind') == OFFDIAGONAL_KIND:
        return None
    try:
        return metric_from_mapping(m)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        raise SpacetimeFileError(f'{source}: spacetime.metric: {exc}') from None
