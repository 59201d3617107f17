"""Spacetime parameter files: the k(r), v(r) tables the controller drives with.

Format (ROS 2 parameter YAML, usable with ``--ros-args --params-file``)::

    /**:
      ros__parameters:
        spacetime:
          name: schwarzschild_isotropic
          description: ...
          metric:
            kind: schwarzschild_isotropic     # flat | schwarzschild_paper | ... | table
            r_s_m: 0.0031                     # constants of the kind, unit in the name
          r0_m: 0.05                          # boundary condition v(r0) = v0
          v0_mps: 0.225
          energy: 0.99763                     # E, conserved energy of the programmed geodesics
          r_min_m: 0.004                      # realizable interval of the tables
          r_max_m: 1.2
          interpolant: not-a-knot quintic spline of v and k against r
          table_rtol: 1.0e-09                 # interpolation error the generator guarantees
          r_table_m: [...]                    # strictly increasing
          v_table_mps: [...]                  # > 0
          k_table_mps2: [...]                 # finite
          delta_table: [...]                  # optional, off-diagonal only: a_n = k (sin θ + δ)
          provenance:
            generator_version: 0.2.0
            command: gr-spacetime generate ...

The interpolant between table points is named by `spacetime.interpolant` (`INTERPOLANTS`):
a not-a-knot quintic spline (scipy.interpolate.make_interp_spline, k=5) of v, of k (and of δ)
against r, the current format; or the not-a-knot cubic spline (scipy CubicSpline) of files
written before it (generator 0.1.0, and files without the field), which still load unchanged.
`SpacetimeTables` evaluates it through one piecewise polynomial per table (numpy API), and
`scalar_functions()` gives the same polynomials as pure-float callables (the controller's and
the integrator's per-call path, no numpy on scalars).
"""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
from scipy.interpolate import CubicSpline, make_interp_spline, PPoly
import yaml

from .splines import scalar_ppoly

try:                                    # libyaml: ~10x faster on the long number lists
    _YAML_LOADER = yaml.CSafeLoader
except AttributeError:                  # PyYAML built without libyaml
    _YAML_LOADER = yaml.SafeLoader

# `spacetime.interpolant` → polynomial degree of the not-a-knot spline through the table points
INTERPOLANTS = {
    'not-a-knot quintic spline of v and k against r': 5,
    'not-a-knot quintic spline of v, k and delta against r': 5,
    'not-a-knot cubic spline of v and k against r': 3,              # format of generator 0.1.0
    'not-a-knot cubic spline of v, k and delta against r': 3,
}
LEGACY_INTERPOLANT = 'not-a-knot cubic spline of v and k against r'   # files without the field


class SpacetimeFileError(ValueError):
    """A spacetime file or mapping is malformed; the message names the field and value."""


class OutOfTableError(ValueError):
    """r lies outside the realizable interval of the tables."""


def _ros_parameters(doc: Any, source: str) -> Mapping:
    """The `ros__parameters` mapping of a ROS 2 parameter file (first node entry)."""
    if not isinstance(doc, Mapping) or not doc:
        raise SpacetimeFileError(
            f'{source}: expected a ROS 2 parameter file mapping, got {doc!r:.80}')
    node_entry = next(iter(doc.values()))
    if not isinstance(node_entry, Mapping) or 'ros__parameters' not in node_entry:
        raise SpacetimeFileError(f'{source}: missing ros__parameters under {next(iter(doc))!r}')
    params = node_entry['ros__parameters']
    if not isinstance(params, Mapping):
        raise SpacetimeFileError(f'{source}: ros__parameters must be a mapping')
    return params


def flatten(mapping: Mapping, prefix: str = '') -> dict:
    """Nested YAML mapping → ROS dotted parameter names ({'a': {'b': 1}} → {'a.b': 1})."""
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def nest(flat: Mapping[str, Any]) -> dict:
    """Inverse of `flatten`."""
    out: dict = {}
    for name, value in flat.items():
        node = out
        *parents, leaf = name.split('.')
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _array(params: Mapping, name: str, source: str) -> np.ndarray:
    if name not in params:
        raise SpacetimeFileError(f'{source}: missing {name}')
    value = params[name]
    # checked before numpy sees it: YAML aliases nest a short file into 10^9 elements
    if isinstance(value, (list, tuple)) and any(isinstance(x, (list, tuple, dict))
                                                for x in value):
        raise SpacetimeFileError(f'{source}: {name} must be a flat list of numbers, '
                                 f'got a nested list')
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SpacetimeFileError(f'{source}: {name} must be a list of numbers ({exc})') from None
    if arr.ndim != 1 or arr.size < 4:
        raise SpacetimeFileError(f'{source}: {name} must be a list of at least 4 numbers, '
                                 f'got shape {arr.shape}')
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise SpacetimeFileError(f'{source}: {name}[{bad[0]}] is {arr[bad[0]]}, must be finite')
    return arr


def interpolant_degree(interpolant: Any, source: str = '<parameters>') -> int:
    """Degree of the spline a `spacetime.interpolant` names; SpacetimeFileError if unknown."""
    if not isinstance(interpolant, str) or interpolant not in INTERPOLANTS:
        raise SpacetimeFileError(f'{source}: spacetime.interpolant is {interpolant!r}; known: '
                                 + '; '.join(repr(k) for k in INTERPOLANTS))
    return INTERPOLANTS[interpolant]


def make_interpolant(r_m: np.ndarray, y: np.ndarray, degree: int) -> PPoly:
    """The not-a-knot spline of `degree` (3 or 5) through (r, y), as a scipy PPoly.

    Degree 3 is scipy's CubicSpline (the 0.1.0 format); degree 5 is make_interp_spline(k=5)
    converted to its polynomial pieces (breakpoints r[0], r[3], …, r[-4], r[-1]: not-a-knot).
    Both are exact at the table points and C^(degree−1).
    """
    if degree == 3:
        return CubicSpline(r_m, y)
    pp = PPoly.from_spline(make_interp_spline(r_m, y, k=degree))
    keep = np.diff(pp.x) > 0                 # drop the zero-length pieces of repeated end knots
    return PPoly(pp.c[:, keep], np.append(pp.x[:-1][keep], pp.x[-1]), extrapolate=True)


def scalar_polynomial(pp: PPoly) -> Callable[[float], float]:
    """Pure-float evaluation of a PPoly on one radius: bisect + Horner, no numpy per call."""
    x = pp.x.tolist()
    c = pp.c.T.tolist()                      # per piece: highest power first
    last = len(x) - 2
    if pp.c.shape[0] == 6:                   # quintic, unrolled

        def f5(r: float) -> float:
            i = bisect_right(x, r) - 1
            i = 0 if i < 0 else (last if i > last else i)
            h = r - x[i]
            c5, c4, c3, c2, c1, c0 = c[i]
            return ((((c5 * h + c4) * h + c3) * h + c2) * h + c1) * h + c0
        return f5
    return scalar_ppoly(pp)                  # any other degree: the general Horner loop


@dataclass(frozen=True)
class SpacetimeTables:
    """v(r) and k(r) of one programmed spacetime, with the interpolant the file names.

    `params['spacetime.interpolant']` selects it (`INTERPOLANTS`; without the key: the 0.1.0
    cubic spline). `_v`, `_k`, `_delta` are scipy PPoly objects (vectorised, `pp(r, 1)` is the
    derivative); `scalar_functions()` evaluates the same polynomials on floats.
    """

    name: str
    r_table_m: np.ndarray
    v_table_mps: np.ndarray
    k_table_mps2: np.ndarray
    params: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self):
        interp = (self.params or {}).get('spacetime.interpolant', LEGACY_INTERPOLANT)
        degree = interpolant_degree(interp, repr(self.name))
        if self.r_table_m.size < degree + 1:
            raise SpacetimeFileError(f'{self.name!r}: spacetime.r_table_m has '
                                     f'{self.r_table_m.size} points; the {interp} needs at '
                                     f'least {degree + 1}')
        object.__setattr__(self, 'interpolant', interp)
        object.__setattr__(self, 'degree', degree)
        object.__setattr__(self, '_v', make_interpolant(self.r_table_m, self.v_table_mps, degree))
        object.__setattr__(self, '_k', make_interpolant(self.r_table_m, self.k_table_mps2,
                                                        degree))
        d = self.params.get('spacetime.delta_table') if self.params else None
        object.__setattr__(self, '_delta', None if d is None else
                           make_interpolant(self.r_table_m, np.asarray(d, dtype=float), degree))

    def scalar_functions(self) -> tuple[Callable, Callable, Callable | None]:
        """(v, k, δ or None) of the interpolant as pure-float callables of one radius.

        The same polynomial pieces as `v_mps`/`k_mps2`/`delta` (equal to rounding), ~20x
        cheaper per call; no range check (callers clamp or check `contains` first). Cached.
        """
        cached = self.__dict__.get('_scalar')
        if cached is None:
            cached = (scalar_polynomial(self._v), scalar_polynomial(self._k),
                      None if self._delta is None else scalar_polynomial(self._delta))
            object.__setattr__(self, '_scalar', cached)
        return cached

    @property
    def has_delta(self) -> bool:
        """True for an off-diagonal spacetime (vehicle law a_n = k (sin θ + δ))."""
        return self._delta is not None

    def delta(self, r_m):
        """δ(r) of the off-diagonal law a_n = k (sin θ + δ) (Eqs. offDiag1/2); 0 if diagonal."""
        r = self._check(r_m)
        out = self._delta(r) if self._delta is not None else np.zeros_like(r)
        return float(out) if np.ndim(out) == 0 else out

    @property
    def r_min_m(self) -> float:
        return float(self.r_table_m[0])

    @property
    def r_max_m(self) -> float:
        return float(self.r_table_m[-1])

    def contains(self, r_m: float) -> bool:
        return self.r_min_m <= r_m <= self.r_max_m

    def _check(self, r_m):
        r = np.asarray(r_m, dtype=float)
        if np.any(~(r >= self.r_min_m)) or np.any(~(r <= self.r_max_m)):
            raise OutOfTableError(f'r_m={r_m!r} outside the table [{self.r_min_m}, '
                                  f'{self.r_max_m}] m of spacetime {self.name!r}')
        return r

    def v_mps(self, r_m):
        """Programmed speed v(r) [m/s]; raises OutOfTableError outside the table."""
        r = self._check(r_m)
        out = self._v(r)
        return float(out) if np.ndim(out) == 0 else out

    def k_mps2(self, r_m):
        """Programmed turning coefficient k(r) [m/s²] (a_n = k sin θ)."""
        r = self._check(r_m)
        out = self._k(r)
        return float(out) if np.ndim(out) == 0 else out

    def dv_dr_per_s(self, r_m):
        """v'(r) [1/s] of the interpolant."""
        r = self._check(r_m)
        out = self._v(r, 1)
        return float(out) if np.ndim(out) == 0 else out

    def content_hash(self) -> str:
        """sha256 of the canonical JSON of every parameter: identifies the spacetime exactly.

        Computed once: the tables are immutable, and the controller reports the hash in every
        diagnostics message and every latched spacetime fact.
        """
        cached = self.__dict__.get('_content_hash')
        if cached is None:
            canon = json.dumps(_jsonable(self.params), sort_keys=True, separators=(',', ':'))
            cached = hashlib.sha256(canon.encode()).hexdigest()
            object.__setattr__(self, '_content_hash', cached)
        return cached


def _jsonable(value):
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def tables_from_parameters(params: Mapping[str, Any],
                           source: str = '<parameters>') -> SpacetimeTables:
    """Validate dotted (`spacetime.r_table_m`) or nested parameters into tables."""
    nested = any(isinstance(v, Mapping) for v in params.values())
    flat = flatten(params) if nested else dict(params)
    r = _array(flat, 'spacetime.r_table_m', source)
    v = _array(flat, 'spacetime.v_table_mps', source)
    k = _array(flat, 'spacetime.k_table_mps2', source)
    if not (r.size == v.size == k.size):
        raise SpacetimeFileError(
            f'{source}: table lengths differ: spacetime.r_table_m has {r.size}, '
            f'spacetime.v_table_mps {v.size}, spacetime.k_table_mps2 {k.size}')
    steps = np.diff(r)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise SpacetimeFileError(f'{source}: spacetime.r_table_m must be strictly increasing, '
                                 f'r[{i}]={r[i]} then r[{i + 1}]={r[i + 1]}')
    if r[0] < 0:
        raise SpacetimeFileError(f'{source}: spacetime.r_table_m[0] is {r[0]}, must be >= 0')
    if np.any(v <= 0):
        i = int(np.flatnonzero(v <= 0)[0])
        raise SpacetimeFileError(f'{source}: spacetime.v_table_mps[{i}] is {v[i]} at '
                                 f'r={r[i]} m; V = v² must be > 0 (not realizable)')
    name = flat.get('spacetime.name')
    if not isinstance(name, str) or not name:
        raise SpacetimeFileError(f'{source}: spacetime.name must be a non-empty string, '
                                 f'got {name!r}')
    for key in ('spacetime.r0_m', 'spacetime.v0_mps'):
        if key in flat and not (isinstance(flat[key], (int, float)) and math.isfinite(flat[key])):
            raise SpacetimeFileError(f'{source}: {key} must be a finite number, got {flat[key]!r}')
    interp = flat.get('spacetime.interpolant', LEGACY_INTERPOLANT)
    degree = interpolant_degree(interp, source)
    if r.size < degree + 1:
        raise SpacetimeFileError(f'{source}: spacetime.r_table_m has {r.size} points; the '
                                 f'{interp} needs at least {degree + 1}')
    if 'spacetime.delta_table' in flat:
        d = _array(flat, 'spacetime.delta_table', source)
        if d.size != r.size:
            raise SpacetimeFileError(f'{source}: spacetime.delta_table has {d.size} entries, '
                                     f'spacetime.r_table_m {r.size}')
    return SpacetimeTables(name=name, r_table_m=r, v_table_mps=v, k_table_mps2=k, params=flat)


def read_ros_parameters(path: str | Path, error: type[ValueError] = SpacetimeFileError) -> Mapping:
    """The `ros__parameters` mapping of a ROS 2 parameter file.

    Every failure (unreadable file, invalid YAML, no `ros__parameters`) is raised as `error`
    with the path in its message, so each file kind keeps its own named error.
    """
    path = Path(path)
    try:
        doc = yaml.load(path.read_text(), Loader=_YAML_LOADER)     # safe: a SafeLoader
    except OSError as exc:
        raise error(f'{path}: cannot read ({exc.strerror})') from None
    except yaml.YAMLError as exc:
        raise error(f'{path}: not valid YAML ({exc})') from None
    try:
        return _ros_parameters(doc, str(path))
    except ValueError as exc:
        raise error(str(exc)) from None


def load_spacetime(path: str | Path) -> SpacetimeTables:
    """Load and validate a spacetime parameter file; SpacetimeFileError names the first problem."""
    return tables_from_parameters(read_ros_parameters(path), str(path))


def dump_spacetime(flat_params: Mapping[str, Any]) -> str:
    """ROS 2 parameter YAML (`/**:` → `ros__parameters:`) for dotted parameters."""
    return yaml.safe_dump({'/**': {'ros__parameters': _jsonable(nest(flat_params))}},
                          sort_keys=False, default_flow_style=None, width=100)


def tables_for_document(doc: Mapping[str, Any] | None, override: str | None = None):
    """(SpacetimeTables, how they were found) for a stored spacetime document.

    `override` (a name or path) wins; then `parameters` carried in the document; then the
    document's `path`/`file`; then its `name` through gr_common.core.paths. A content hash in the
    document must match the tables found by name.
    """
    from gr_common.core.paths import resolve_config   # (only this function looks names up)
    if override:
        return load_spacetime(resolve_config('spacetimes', override)), f'given: {override}'
    if not doc:
        raise SpacetimeFileError('the bag holds no spacetime message and none was given '
                                 '(--spacetime NAME)')
    if isinstance(doc.get('parameters'), Mapping):
        return tables_from_parameters(doc['parameters'], 'bag spacetime'), 'stored parameters'
    for key in ('path', 'file', 'name'):
        if isinstance(doc.get(key), str) and doc[key]:
            try:
                path = resolve_config('spacetimes', doc[key])
            except FileNotFoundError as exc:
                if key != 'name':
                    continue
                raise SpacetimeFileError(f'stored spacetime {doc[key]!r} not found (give '
                                         f'--spacetime NAME_OR_PATH): {exc}') from None
            tables = load_spacetime(path)
            want = doc.get('content_hash')
            if want and tables.content_hash() != want:
                raise SpacetimeFileError(f'spacetime file {path} has content hash '
                                         f'{tables.content_hash()[:12]}…, the bag recorded '
                                         f'{str(want)[:12]}… (the file changed since the run)')
            return tables, f'{key} → {path}'
    raise SpacetimeFileError(f'stored spacetime document has no parameters, path or name: '
                             f'{sorted(doc)}')
