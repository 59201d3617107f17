"""Generate and check spacetime parameter files (format: core/spacetime_file.py).

`generate_parameters(kind, constants, r0_m, v0_mps)` programs the metric (core/programming.py),
picks the table radii adaptively so that the documented interpolant (not-a-knot cubic spline
of v and of k against r) reproduces the exact v(r), k(r) to a relative error below
`TABLE_RTOL` = 1e-6 at every interval midpoint and quarter point, and returns dotted ROS
parameters. Relative error of k is taken against max(|k(r)|, 1e-3 max|k|) so that a k crossing
zero is judged by its scale, not by 0.

Table range: the realizable interval around r₀ (V > 0, k finite), clipped to [r_min_m, r_max_m]
(default [0, 1.2 m], the membrane), and pulled in by `EDGE_MARGIN` (0.2 %) at any end where V
vanishes (a horizon or α² = E²), where v ~ √(r − r_edge) could not be tabulated to 1e-6.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from scipy.interpolate import CubicSpline

from .metrics import make_metric, Metric, metric_from_mapping
from .programming import NotRealizableError, Program, program_metric
from .spacetime_file import SpacetimeFileError, SpacetimeTables, tables_from_parameters

GENERATOR_VERSION = '0.1.0'
TABLE_RTOL = 1e-6
EDGE_MARGIN = 2e-3
MEMBRANE_RADIUS_M = 1.2
MAX_POINTS = 6000


def _rel_err(exact: np.ndarray, approx: np.ndarray, scale: float) -> np.ndarray:
    return np.abs(approx - exact) / np.maximum(np.abs(exact), scale)


def table_errors(r: np.ndarray, v_exact, k_exact) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval worst relative error of the splines of v and k at 1/4, 1/2, 3/4 points."""
    v, k = v_exact(r), k_exact(r)
    sv, sk = CubicSpline(r, v), CubicSpline(r, k)
    vscale = 1e-3 * float(np.max(np.abs(v)))
    kscale = max(1e-3 * float(np.max(np.abs(k))), 1e-300)
    ev = np.zeros(r.size - 1)
    ek = np.zeros(r.size - 1)
    for f in (0.25, 0.5, 0.75):
        q = r[:-1] + f * np.diff(r)
        ev = np.maximum(ev, _rel_err(v_exact(q), sv(q), vscale))
        ek = np.maximum(ek, _rel_err(k_exact(q), sk(q), kscale))
    return ev, ek


def adaptive_grid(r_lo: float, r_hi: float, v_exact, k_exact, rtol: float = TABLE_RTOL,
                  n_start: int = 64) -> np.ndarray:
    """Radii from r_lo to r_hi, bisecting intervals until both splines meet rtol (safety 0.5)."""
    if r_lo > 0 and r_hi / r_lo > 20:
        r = np.geomspace(r_lo, r_hi, n_start)
    else:
        r = np.linspace(r_lo, r_hi, n_start)
    for _ in range(40):
        ev, ek = table_errors(r, v_exact, k_exact)
        bad = np.flatnonzero(np.maximum(ev, ek) > 0.5 * rtol)
        if bad.size == 0:
            return r
        # refine the bad intervals and their neighbours (the spline is not local)
        sel = np.unique(np.clip(np.concatenate((bad - 1, bad, bad + 1)), 0, r.size - 2))
        mids = r[sel] + 0.5 * (r[sel + 1] - r[sel])
        r = np.union1d(r, mids)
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
        'spacetime.interpolant': 'not-a-knot cubic spline of v and k against r',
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
    r = adaptive_grid(float(r[0]), float(r[-1]), odp.v_mps, odp.delta, n_start=r.size)
    r = np.union1d(r, adaptive_grid(float(r[0]), float(r[-1]), odp.v_mps, odp.k_mps2,
                                    n_start=64))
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
    base['spacetime.interpolant'] = 'not-a-knot cubic spline of v, k and delta against r'
    return base


def check_parameters(params: Mapping[str, Any], source: str = '<parameters>',
                     check_density: bool = True) -> SpacetimeTables:
    """Full validation: the loader's checks, then consistency and interpolant density.

    Raises SpacetimeFileError naming the first problem.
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
    if check_density:
        metric = metric_of_params(p, source)
        if metric is not None and 'spacetime.energy' in p:
            prog = Program(metric=metric, r0_m=float(p['spacetime.r0_m']),
                           v0_mps=float(p['spacetime.v0_mps']),
                           energy=float(p['spacetime.energy']),
                           r_min_m=tables.r_min_m, r_max_m=tables.r_max_m)
            r = tables.r_table_m
            with np.errstate(all='ignore'):
                v_file_err = np.max(np.abs(prog.v_mps(r) - tables.v_table_mps)
                                    / np.abs(tables.v_table_mps))
            if not v_file_err < 1e-9:
                raise SpacetimeFileError(f'{source}: v_table_mps differs from the metric it names '
                                         f'by {v_file_err:.3g} (relative)')
            ev, ek = table_errors(r, prog.v_mps, prog.k_mps2)
            worst = float(max(ev.max(), ek.max()))
            if worst >= TABLE_RTOL:
                i = int(np.argmax(np.maximum(ev, ek)))
                raise SpacetimeFileError(
                    f'{source}: tables too sparse: interpolant relative error {worst:.3g} >= '
                    f'{TABLE_RTOL} between r={r[i]:.6g} and {r[i + 1]:.6g} m')
    return tables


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
