"""Static axisymmetric diagonal metrics ds² = −α² dt² + Φ² (Ψ² dr² + r² dφ²) (Eq. metrics).

Every metric offers `alpha2(r)`, `dalpha2_dr(r)`, `phi2(r)`, `dphi2_dr(r)` and `psi2(r)`
(Ψ² = 1 + z'², 1 unless the metric comes from a membrane), on floats or numpy arrays, SI units
with the analog's speed of light c = 1 m/s. `make_metric(kind, **constants)` builds one from the
catalogue:

=========================  ==================================================================
kind                       constants
=========================  ==================================================================
flat                       (none): α² = Φ² = 1
schwarzschild_paper        r_s_m: α² = 1 − r_s/r, Φ² = 1/α² (the paper's "isotropic" form; its
                           PPN β = 0, so the weak-field precession is 4π r_s/ℓ)
schwarzschild_isotropic    r_s_m: exact isotropic Schwarzschild, α = (1 − r_s/4r)/(1 + r_s/4r),
                           Φ = (1 + r_s/4r)² (weak-field precession 3π r_s/ℓ, as in GR)
expression                 alpha2, phi2: text in r (restricted parser, core/expression.py), plus
                           any numeric constants they name; derivatives by the complex step
table                      r_table_m, alpha2_table, phi2_table: not-a-knot cubic splines
membrane_emergent          v_mps, energy (default 1), and the membrane: `membrane` (a
                           MembraneProfile, or a file name/path) or the analytic parabolic sag
                           sag_depth_m, radius_m, k_coefficient; membrane=lab_spandex_analytic
                           is P2's smooth lab model (Eqs. alpha1, Phi1)
=========================  ==================================================================
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Mapping

import numpy as np
from scipy.interpolate import CubicSpline

from .expression import compile_expression, ExpressionError
from .splines import scalar_ppoly


def _out(a):
    return float(a) if np.ndim(a) == 0 else a


def _r(r_m):
    return np.asarray(r_m, dtype=float)


class Metric:
    """Base class: subclasses implement `_a2`, `_da2`, `_p2`, `_dp2` on numpy arrays."""

    kind = 'base'
    #: radius below which the metric is not defined (singularity), m
    r_singular_m = 0.0

    def alpha2(self, r_m):
        """α²(r) = −g_tt (Eq. metrics)."""
        return _out(self._a2(_r(r_m)))

    def dalpha2_dr(self, r_m):
        """(α²)'(r) [1/m]."""
        return _out(self._da2(_r(r_m)))

    def phi2(self, r_m):
        """Φ²(r): conformal factor of the spatial part (Eq. metrics)."""
        return _out(self._p2(_r(r_m)))

    def dphi2_dr(self, r_m):
        """(Φ²)'(r) [1/m]."""
        return _out(self._dp2(_r(r_m)))

    def psi2(self, r_m):
        """Ψ² = 1 + z'(r)² (1 off a membrane)."""
        return _out(np.ones_like(_r(r_m)))

    def dpsi2_dr(self, r_m):
        """(Ψ²)' = 2 z' z'' [1/m] (0 off a membrane)."""
        return _out(np.zeros_like(_r(r_m)))

    def psi_parts(self, r: float) -> tuple[float, float]:
        """(Ψ², (Ψ²)') at one float radius (the geodesic integrator's scalar path)."""
        return float(self.psi2(r)), float(self.dpsi2_dr(r))

    def constants(self) -> dict:
        """The constants `make_metric(self.kind, **constants)` rebuilds this metric from."""
        return {}

    def alpha2_deficit(self, r_m, energy: float):
        """1 − α²(r)/E²: the factor of V in the closed form (Eqs. prog1/2), overridable where
        it is a small difference (the emergent metric far from the centre)."""
        return _out(1.0 - self._a2(_r(r_m)) / energy**2)

    def parts(self, r: float) -> tuple[float, float, float, float]:
        """(α², (α²)', Φ², (Φ²)') at one float radius: the integrators' fast scalar path."""
        a = np.asarray(r, dtype=float)
        return (float(self._a2(a)), float(self._da2(a)), float(self._p2(a)),
                float(self._dp2(a)))

    def __repr__(self):
        args = ', '.join(f'{k}={v!r}' for k, v in self.constants().items()
                         if isinstance(v, (int, float, str)))
        return f'{type(self).__name__}({args})'


class FlatMetric(Metric):
    """Minkowski space, α² = Φ² = 1."""

    kind = 'flat'

    def _a2(self, r):
        return np.ones_like(r)

    def _da2(self, r):
        return np.zeros_like(r)

    _p2 = _a2
    _dp2 = _da2

    def parts(self, r):
        return 1.0, 0.0, 1.0, 0.0


def _positive(name: str, value) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) \
            or value <= 0:
        raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
    return float(value)


class SchwarzschildPaper(Metric):
    """The paper's Schwarzschild form: α² = 1 − r_s/r, Φ² = 1/(1 − r_s/r) (Methods C).

    The paper calls it "isotropic", but the exact isotropic form is `SchwarzschildIsotropic`:
    this one has PPN γ = 1, β = 0, so its weak-field periapsis precession is 4π r_s/ℓ, not 3π.
    """

    kind = 'schwarzschild_paper'

    def __init__(self, r_s_m: float):
        self.r_s_m = _positive('r_s_m', r_s_m)
        self.r_singular_m = self.r_s_m

    def _a2(self, r):
        return 1.0 - self.r_s_m / r

    def _da2(self, r):
        return self.r_s_m / r**2

    def _p2(self, r):
        return r / (r - self.r_s_m)

    def _dp2(self, r):
        return -self.r_s_m / (r - self.r_s_m) ** 2

    def constants(self):
        return {'r_s_m': self.r_s_m}

    def parts(self, r):
        rs = self.r_s_m
        return 1.0 - rs / r, rs / (r * r), r / (r - rs), -rs / ((r - rs) * (r - rs))


class SchwarzschildIsotropic(Metric):
    """Exact Schwarzschild in isotropic coordinates: α = (1 − q)/(1 + q), Φ = (1 + q)², q = r_s/4r.

    The horizon sits at r = r_s/4, where α² = 0.
    """

    kind = 'schwarzschild_isotropic'

    def __init__(self, r_s_m: float):
        self.r_s_m = _positive('r_s_m', r_s_m)
        self.r_singular_m = self.r_s_m / 4.0

    def _a2(self, r):
        q = self.r_s_m / (4.0 * r)
        return ((1.0 - q) / (1.0 + q)) ** 2

    def _da2(self, r):
        # dq/dr = −q/r ; d/dq [(1−q)/(1+q)]² = −4 (1−q)/(1+q)³
        q = self.r_s_m / (4.0 * r)
        return 4.0 * (1.0 - q) / (1.0 + q) ** 3 * q / r

    def _p2(self, r):
        q = self.r_s_m / (4.0 * r)
        return (1.0 + q) ** 4

    def _dp2(self, r):
        q = self.r_s_m / (4.0 * r)
        return -4.0 * (1.0 + q) ** 3 * q / r

    def constants(self):
        return {'r_s_m': self.r_s_m}

    def parts(self, r):
        q = self.r_s_m / (4.0 * r)
        a, b = 1.0 - q, 1.0 + q
        b3 = b * b * b
        return (a * a) / (b * b), 4.0 * a / b3 * q / r, b3 * b, -4.0 * b3 * q / r


def _complex_step(f: Callable, r: np.ndarray, h: float = 1e-30) -> np.ndarray:
    """f'(r) = Im f(r + i h)/h: exact to rounding for analytic f (no subtraction error)."""
    return np.imag(f(r + 1j * h)) / h


class ExpressionMetric(Metric):
    """A user metric from two restricted expressions in r (core/expression.py, never eval)."""

    kind = 'expression'

    def __init__(self, alpha2: str, phi2: str, **constants: float):
        self.alpha2_text = alpha2
        self.phi2_text = phi2
        self._constants = dict(constants)
        try:
            self._fa = compile_expression(alpha2, ('r',), constants)
        except ExpressionError as exc:
            raise ExpressionError(f'alpha2: {exc}') from None
        try:
            self._fp = compile_expression(phi2, ('r',), constants)
        except ExpressionError as exc:
            raise ExpressionError(f'phi2: {exc}') from None

    def _a2(self, r):
        return np.real(self._fa(r)).astype(float)

    def _da2(self, r):
        return _complex_step(self._fa, r)

    def _p2(self, r):
        return np.real(self._fp(r)).astype(float)

    def _dp2(self, r):
        return _complex_step(self._fp, r)

    def constants(self):
        return {'alpha2': self.alpha2_text, 'phi2': self.phi2_text, **self._constants}


def _table(name: str, values, n: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a list of numbers, got {values!r:.60}') from None
    if arr.ndim != 1 or arr.size < 4:
        raise ValueError(f'{name} must be a list of at least 4 numbers, got shape {arr.shape}')
    if n is not None and arr.size != n:
        raise ValueError(f'{name} has {arr.size} entries, r_table_m has {n}')
    if not np.all(np.isfinite(arr)):
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f'{name}[{i}] is {arr[i]}, must be finite')
    return arr


class TableMetric(Metric):
    """α², Φ² from tables, interpolated by not-a-knot cubic splines (derivatives of the spline)."""

    kind = 'table'

    def __init__(self, r_table_m, alpha2_table, phi2_table):
        self.r_table_m = _table('r_table_m', r_table_m)
        if np.any(np.diff(self.r_table_m) <= 0):
            raise ValueError('r_table_m must be strictly increasing')
        self.alpha2_table = _table('alpha2_table', alpha2_table, self.r_table_m.size)
        self.phi2_table = _table('phi2_table', phi2_table, self.r_table_m.size)
        self._sa = CubicSpline(self.r_table_m, self.alpha2_table)
        self._sp = CubicSpline(self.r_table_m, self.phi2_table)
        self.r_singular_m = float(self.r_table_m[0])

    def _a2(self, r):
        return self._sa(r)

    def _da2(self, r):
        return self._sa(r, 1)

    def _p2(self, r):
        return self._sp(r)

    def _dp2(self, r):
        return self._sp(r, 1)

    def constants(self):
        return {'r_table_m': self.r_table_m.tolist(), 'alpha2_table': self.alpha2_table.tolist(),
                'phi2_table': self.phi2_table.tolist()}


@dataclass(frozen=True)
class ParabolicMembrane:
    """A lab-like membrane without a file: z(r) = d ((r/R)² − 1), parabolic sag of depth d.

    Offers the parts of core/membrane_profile.MembraneProfile's interface the physics uses
    (z_m, dz_dr, d2z_dr2, gamma_rad, psi, k_mps2 = C g |z'|), analytically.
    """

    sag_depth_m: float = 0.1
    radius_m: float = 1.2
    k_coefficient: float = 0.7
    g_mps2: float = 9.80665
    name: str = 'parabolic_sag'

    @property
    def r_table_m(self) -> np.ndarray:
        return np.array([0.0, self.radius_m])

    def z_m(self, r_m):
        r = np.minimum(np.abs(_r(r_m)), self.radius_m)
        return _out(self.sag_depth_m * ((r / self.radius_m) ** 2 - 1.0))

    def dz_dr(self, r_m):
        r = np.abs(_r(r_m))
        return _out(np.where(r <= self.radius_m, 2.0 * self.sag_depth_m * r / self.radius_m**2,
                             0.0))

    def d2z_dr2(self, r_m):
        r = np.abs(_r(r_m))
        return _out(np.where(r <= self.radius_m, 2.0 * self.sag_depth_m / self.radius_m**2, 0.0))

    def gamma_rad(self, r_m):
        return _out(np.arctan(self.dz_dr(r_m)))

    def psi(self, r_m):
        return _out(np.sqrt(1.0 + np.square(self.dz_dr(r_m))))

    def k_mps2(self, r_m):
        return _out(self.k_coefficient * self.g_mps2 * np.abs(self.dz_dr(r_m)))


@dataclass(frozen=True)
class AnalyticMembraneAdapter:
    """A smooth analytic z(r) model (P2's core/membrane.AnalyticMembrane) with the parts of the
    MembraneProfile interface the physics uses: k = C g |z'|, Ψ = √(1 + z'²), analytically."""

    model: Any
    k_coefficient: float = 0.7
    name: str = 'lab_spandex_analytic'

    @property
    def radius_m(self) -> float:
        return float(self.model.radius_m)

    @property
    def g_mps2(self) -> float:
        return float(self.model.g_mps2)

    @property
    def r_table_m(self) -> np.ndarray:
        return np.array([0.0, self.radius_m])

    def z_m(self, r_m):
        return _out(self.model.z_m(r_m))

    def dz_dr(self, r_m):
        r = np.abs(_r(r_m))
        return _out(np.where(r <= self.radius_m, self.model.dz_dr(r), 0.0))

    def d2z_dr2(self, r_m, h: float = 1e-6):
        r = np.abs(_r(r_m))
        if hasattr(self.model, 'd2z_dr2'):                  # analytic where the model has it
            return _out(np.where(r <= self.radius_m, self.model.d2z_dr2(r), 0.0))
        return _out((np.asarray(self.model.dz_dr(r + h)) - np.asarray(self.model.dz_dr(
            np.maximum(r - h, 0.0)))) / (r + h - np.maximum(r - h, 0.0)))

    def gamma_rad(self, r_m):
        return _out(np.arctan(self.dz_dr(r_m)))

    def psi(self, r_m):
        return _out(np.sqrt(1.0 + np.square(self.dz_dr(r_m))))

    def k_mps2(self, r_m):
        return _out(self.k_coefficient * self.g_mps2 * np.abs(self.dz_dr(r_m)))


def lab_membrane_analytic(k_coefficient: float | None = None) -> AnalyticMembraneAdapter:
    """The paper's lab membrane as P2's smooth analytic model (sag + actuator + dimple)."""
    from .membrane import LAB_K_COEFFICIENT, lab_spandex_analytic
    c = LAB_K_COEFFICIENT if k_coefficient is None else float(k_coefficient)
    return AnalyticMembraneAdapter(lab_spandex_analytic(), c)


def parabolic_membrane(sag_depth_m: float = 0.1, radius_m: float = 1.2,
                       k_coefficient: float = 0.7) -> ParabolicMembrane:
    """The analytic parabolic-sag membrane (defaults: 0.1 m deep, 1.2 m radius, C = 0.7)."""
    _positive('sag_depth_m', sag_depth_m)
    _positive('radius_m', radius_m)
    if not isinstance(k_coefficient, (int, float)) or not math.isfinite(k_coefficient) \
            or k_coefficient < 0:
        raise ValueError(f'k_coefficient must be a finite number >= 0, got {k_coefficient!r}')
    return ParabolicMembrane(float(sag_depth_m), float(radius_m), float(k_coefficient))


@dataclass
class MembraneEmergentMetric(Metric):
    """Emergent metric of a vehicle at constant speed v on a membrane (Eqs. alpha1, Phi1).

    α² = E² (1 − v² e^{−K/v²}),  Φ² = E² e^{−K/v²} (1 − v² e^{−K/v²}),  K(r) = ∫₀ʳ k Ψ ds,
    with k(r) = C g |z'(r)| the membrane's turning coefficient and Ψ = √(1 + z'²).
    With u = e^{−K/v²}: (α²)' = E² u K',  (Φ²)' = −E² u K'/v² (1 − 2 v² u),  K' = k Ψ.
    Programming it back (Eqs. prog1, prog2 with Ψ ≈ 1) gives V = v², k_prog = K' = k Ψ.
    """

    v_mps: float
    energy: float = 1.0
    membrane: Any = None
    kind: str = field(default='membrane_emergent', init=False)
    n_grid: int = 4001

    def __post_init__(self):
        v = _positive('v_mps', self.v_mps)
        if v >= 1.0:
            raise ValueError(f'v_mps must be < 1 (the analog light speed), got {v}')
        _positive('energy', self.energy)
        if self.membrane is None:
            self.membrane = parabolic_membrane()
        elif self.membrane == 'lab_spandex_analytic':
            self.membrane = lab_membrane_analytic()
        elif isinstance(self.membrane, str):
            from .membrane_profile import load_membrane
            from gr_common.core.paths import resolve_config
            self.membrane = load_membrane(resolve_config('membranes', self.membrane))
        m = self.membrane
        r = np.linspace(0.0, float(m.r_table_m[-1]), self.n_grid)
        dk = np.asarray(m.k_mps2(r)) * np.asarray(m.psi(r))
        # K = ∫₀ʳ kΨ ds: spline of the integrand, integrated exactly
        self._kpsi = CubicSpline(r, dk)
        self._K = self._kpsi.antiderivative()
        self.r_edge_m = float(r[-1])

    def parts(self, r):
        if not hasattr(self, '_fK'):
            self._fK, self._fkpsi = scalar_ppoly(self._K), scalar_ppoly(self._kpsi)
        ra = abs(r)
        e2, v2 = self.energy**2, self.v_mps**2
        u = math.exp(-self._fK(ra) / v2)
        kp = self._fkpsi(ra)
        return (e2 * (1.0 - v2 * u), e2 * u * kp, e2 * u * (1.0 - v2 * u),
                -e2 * u * kp / v2 * (1.0 - 2.0 * v2 * u))

    def alpha2_deficit(self, r_m, energy: float):
        """1 − α²/E'² = (1 − E²/E'²) + (E²/E'²) v² e^{−K/v²}, without the cancellation."""
        q = self.energy**2 / energy**2
        return _out((1.0 - q) + q * self.v_mps**2 * self._u(_r(r_m)))

    def K(self, r_m):
        """K(r) = ∫₀ʳ k Ψ ds [m²/s²]."""
        return _out(self._K(np.abs(_r(r_m))))

    def _u(self, r):
        return np.exp(-self._K(np.abs(r)) / self.v_mps**2)

    def _a2(self, r):
        return self.energy**2 * (1.0 - self.v_mps**2 * self._u(r))

    def _da2(self, r):
        return self.energy**2 * self._u(r) * self._kpsi(np.abs(r))

    def _p2(self, r):
        u = self._u(r)
        return self.energy**2 * u * (1.0 - self.v_mps**2 * u)

    def _dp2(self, r):
        u = self._u(r)
        du = -u * self._kpsi(np.abs(r)) / self.v_mps**2
        return self.energy**2 * du * (1.0 - 2.0 * self.v_mps**2 * u)

    def psi2(self, r_m):
        """Ψ² = 1 + z'² of the membrane (used by the geodesic integrators with psi=True)."""
        return _out(1.0 + np.square(np.asarray(self.membrane.dz_dr(_r(r_m)))))

    def dpsi2_dr(self, r_m):
        """(Ψ²)' = 2 z' z'' [1/m]."""
        r = _r(r_m)
        return _out(2.0 * np.asarray(self.membrane.dz_dr(r)) * np.asarray(
            self.membrane.d2z_dr2(r)))

    def psi_parts(self, r):
        m = self.membrane
        zp, zpp = float(m.dz_dr(r)), float(m.d2z_dr2(r))
        return 1.0 + zp * zp, 2.0 * zp * zpp

    def constants(self):
        name = getattr(self.membrane, 'name', None)
        return {'v_mps': self.v_mps, 'energy': self.energy, 'membrane': name}

    __repr__ = Metric.__repr__


KINDS = ('flat', 'schwarzschild_paper', 'schwarzschild_isotropic', 'expression', 'table',
         'membrane_emergent')


def make_metric(kind: str, **constants) -> Metric:
    """Build a catalogue metric; ValueError names an unknown kind or a bad/missing constant."""
    if kind == 'flat':
        if constants:
            raise ValueError(f'metric flat takes no constants, got {sorted(constants)}')
        return FlatMetric()
    if kind in ('schwarzschild_paper', 'schwarzschild_isotropic'):
        extra = set(constants) - {'r_s_m'}
        if extra or 'r_s_m' not in constants:
            raise ValueError(f'metric {kind} takes exactly r_s_m, got {sorted(constants)}')
        cls = SchwarzschildPaper if kind == 'schwarzschild_paper' else SchwarzschildIsotropic
        return cls(constants['r_s_m'])
    if kind == 'expression':
        c = dict(constants)
        try:
            a2, p2 = c.pop('alpha2'), c.pop('phi2')
        except KeyError as exc:
            raise ValueError(f'metric expression needs alpha2 and phi2, missing {exc}') from None
        return ExpressionMetric(a2, p2, **c)
    if kind == 'table':
        try:
            return TableMetric(constants['r_table_m'], constants['alpha2_table'],
                               constants['phi2_table'])
        except KeyError as exc:
            raise ValueError(f'metric table needs r_table_m, alpha2_table, phi2_table, '
                             f'missing {exc}') from None
    if kind == 'membrane_emergent':
        c = dict(constants)
        if 'v_mps' not in c:
            raise ValueError('metric membrane_emergent needs v_mps')
        analytic = {k: c.pop(k) for k in ('sag_depth_m', 'radius_m', 'k_coefficient') if k in c}
        if analytic:
            if c.get('membrane') is not None:
                raise ValueError('give either membrane or sag_depth_m/radius_m/k_coefficient')
            c['membrane'] = parabolic_membrane(**analytic)
        extra = set(c) - {'v_mps', 'energy', 'membrane'}
        if extra:
            raise ValueError(f'metric membrane_emergent: unknown constants {sorted(extra)}')
        return MembraneEmergentMetric(**c)
    raise ValueError(f'metric kind must be one of {", ".join(KINDS)}, got {kind!r}')


def metric_from_mapping(mapping: Mapping[str, Any]) -> Metric:
    """`{'kind': ..., <constants>}` (as in a spacetime file's `spacetime.metric`) → Metric."""
    m = dict(mapping)
    kind = m.pop('kind', None)
    if not isinstance(kind, str):
        raise ValueError(f'metric.kind must be a string, got {kind!r}')
    return make_metric(kind, **m)
