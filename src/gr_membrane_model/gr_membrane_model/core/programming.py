"""Inverse programming: a metric and a boundary condition v(r₀) = v₀ → v(r), k(r) (Eqs. prog1/2).

Three independent paths:

* `program_metric` — the closed form of the one-parameter family solving Eqs. prog1, prog2
  (Ψ ≈ 1):  V(r) = v² = (α²/Φ²)(1 − α²/E²),  k(r) = ((α²)' − (Φ²)' V)/(2Φ²),
  with E (the conserved energy of the geodesics the vehicle follows) fixed by V(r₀) = v₀²:
  E² = α²(r₀) / (1 − v₀² Φ²(r₀)/α²(r₀)).
* `integral_V` — the paper's integral solution (Methods C): solve the linear ODE
  M V − V' = (α²)'/Φ² (Eq. nExact), M = 2(α²)'/α² − (Φ²)'/Φ², with an integrating factor by
  numerical quadrature. (The paper writes (fV)' = f (α²)'/Φ² with f'/f = −M; the product rule
  gives (fV)' = −f (α²)'/Φ². Its Schwarzschild result is right because the sign is absorbed in
  the constants; the general formula as printed has the wrong sign.)
* `schwarzschild_paper_analytic` — the paper's closed-form V, k and C for α² = 1 − r_s/r,
  Φ² = 1/α² (Methods C). C = 1 − 1/E².

The realizable interval is the connected interval around r₀ where V > 0 and k is finite; asking
for V or k outside it raises `NotRealizableError`.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable

import numpy as np
from scipy.integrate import quad

from .metrics import Metric


class NotRealizableError(ValueError):
    """The vehicle cannot be programmed there: V = v² ≤ 0 or k not finite (e.g. at a horizon)."""


def closed_form_V(metric: Metric, energy: float, r_m):
    """V(r) = (α²/Φ²)(1 − α²/E²) (closed form of Eqs. prog1, prog2)."""
    a2, p2 = np.asarray(metric.alpha2(r_m)), np.asarray(metric.phi2(r_m))
    return a2 / p2 * np.asarray(metric.alpha2_deficit(r_m, energy))


def closed_form_dV_dr(metric: Metric, energy: float, r_m):
    """V'(r) = (α²/Φ²)'(1 − α²/E²) − (α²/Φ²)(α²)'/E²."""
    a2, p2 = np.asarray(metric.alpha2(r_m)), np.asarray(metric.phi2(r_m))
    da2, dp2 = np.asarray(metric.dalpha2_dr(r_m)), np.asarray(metric.dphi2_dr(r_m))
    ratio_d = (da2 * p2 - a2 * dp2) / p2**2
    return ratio_d * np.asarray(metric.alpha2_deficit(r_m, energy)) - a2 / p2 * da2 / energy**2


def k_from_V(metric: Metric, r_m, V):
    """k(r) = ((α²)' − (Φ²)' V)/(2Φ²)  (Eq. prog2)."""
    return (np.asarray(metric.dalpha2_dr(r_m)) - np.asarray(metric.dphi2_dr(r_m)) * V) \
        / (2.0 * np.asarray(metric.phi2(r_m)))


def energy_for(metric: Metric, r0_m: float, v0_mps: float) -> float:
    """E from V(r₀) = v₀²: E² = α₀²/(1 − v₀² Φ₀²/α₀²); NotRealizableError if none exists."""
    a0, p0 = float(metric.alpha2(r0_m)), float(metric.phi2(r0_m))
    if not (math.isfinite(a0) and math.isfinite(p0)) or a0 <= 0 or p0 <= 0:
        raise NotRealizableError(f'r0_m={r0_m}: alpha2={a0}, phi2={p0}; the metric must have '
                                 f'alpha2 > 0 and phi2 > 0 at r0 (outside any horizon)')
    denom = 1.0 - v0_mps**2 * p0 / a0
    if denom <= 0:
        raise NotRealizableError(f'v0_mps={v0_mps} at r0_m={r0_m} is not timelike: the local '
                                 f'light speed is {math.sqrt(a0 / p0):.6g} m/s')
    return math.sqrt(a0 / denom)


@dataclass(frozen=True)
class Program:
    """A programmed spacetime: E, V(r) = v², v(r), k(r) on the realizable interval."""

    metric: Metric
    r0_m: float
    v0_mps: float
    energy: float
    r_min_m: float
    r_max_m: float

    def contains(self, r_m) -> bool:
        r = np.asarray(r_m, dtype=float)
        return bool(np.all((r >= self.r_min_m) & (r <= self.r_max_m)))

    def _check(self, r_m):
        r = np.asarray(r_m, dtype=float)
        if not self.contains(r):
            bad = r[~((r >= self.r_min_m) & (r <= self.r_max_m))] if r.ndim else r
            raise NotRealizableError(
                f'r_m={np.ravel(bad)[0]!r} is outside the realizable interval '
                f'[{self.r_min_m:.9g}, {self.r_max_m:.9g}] m of {self.metric!r} '
                f'with E={self.energy}')
        return r

    @staticmethod
    def _o(a):
        return float(a) if np.ndim(a) == 0 else a

    def V(self, r_m):
        """V(r) = v(r)² [m²/s²]."""
        return self._o(closed_form_V(self.metric, self.energy, self._check(r_m)))

    def dV_dr(self, r_m):
        return self._o(closed_form_dV_dr(self.metric, self.energy, self._check(r_m)))

    def v_mps(self, r_m):
        """Programmed speed v(r) [m/s]."""
        return self._o(np.sqrt(closed_form_V(self.metric, self.energy, self._check(r_m))))

    def dv_dr_per_s(self, r_m):
        """v'(r) = V'/(2v) [1/s]."""
        r = self._check(r_m)
        return self._o(closed_form_dV_dr(self.metric, self.energy, r)
                       / (2.0 * np.sqrt(closed_form_V(self.metric, self.energy, r))))

    def k_mps2(self, r_m):
        """Programmed turning coefficient k(r) [m/s²] (a_n = k sin θ; Eq. prog2)."""
        r = self._check(r_m)
        return self._o(k_from_V(self.metric, r, closed_form_V(self.metric, self.energy, r)))

    def angular_momentum(self, r_m: float, heading_rad: float) -> float:
        """L = Φ² r² dφ/dλ of the vehicle started at r with heading θ (speed v(r))."""
        r = float(r_m)
        v = self.v_mps(r)
        return float(self.metric.phi2(r)) * r * v * math.sin(heading_rad) * self.energy \
            / float(self.metric.alpha2(r))


def _ok(metric: Metric, energy: float, r: np.ndarray) -> np.ndarray:
    with np.errstate(all='ignore'):
        V = closed_form_V(metric, energy, r)
        k = k_from_V(metric, r, V)
        return np.isfinite(V) & np.isfinite(k) & (V > 0) & (np.asarray(metric.alpha2(r)) > 0) \
            & (np.asarray(metric.phi2(r)) > 0)


def _edge(metric: Metric, energy: float, r_in: float, r_out: float) -> float:
    """Bisect between a good r_in and a bad r_out; return the last good radius (to ~1e-15 m)."""
    good, bad = r_in, r_out
    for _ in range(200):
        mid = 0.5 * (good + bad)
        if mid in (good, bad):
            break
        if _ok(metric, energy, np.asarray(mid)):
            good = mid
        else:
            bad = mid
    return float(good)


def program_metric(metric: Metric, r0_m: float, v0_mps: float, r_min_m: float | None = None,
                   r_max_m: float | None = None, n_scan: int = 4000) -> Program:
    """Program `metric` with v(r₀) = v₀ (closed form of Eqs. prog1, prog2).

    The realizable interval is the connected interval around r₀, inside [r_min_m, r_max_m]
    (defaults: just outside the metric's singular radius, and 10 m), where V > 0, α², Φ² > 0 and
    k is finite. NotRealizableError if v₀ at r₀ cannot be programmed or r₀ is outside the bounds.
    """
    for name, value in (('r0_m', r0_m), ('v0_mps', v0_mps)):
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
    r0_m, v0_mps = float(r0_m), float(v0_mps)
    lo = float(r_min_m) if r_min_m is not None else max(metric.r_singular_m * (1 + 1e-12), 1e-9)
    hi = float(r_max_m) if r_max_m is not None else 10.0
    if not lo <= r0_m <= hi:
        raise NotRealizableError(f'r0_m={r0_m} lies outside the requested interval [{lo}, {hi}] m')
    energy = energy_for(metric, r0_m, v0_mps)
    # scan outward from r0 on a geometric grid each side, then refine the first bad point
    edges = []
    for end in (lo, hi):
        if end == r0_m:
            edges.append(end)
            continue
        grid = r0_m + (end - r0_m) * (np.geomspace(1e-6, 1.0, n_scan))
        good = _ok(metric, energy, grid)
        if good.all():
            edges.append(end)
            continue
        i = int(np.argmin(good))
        r_in = r0_m if i == 0 else float(grid[i - 1])
        edges.append(_edge(metric, energy, r_in, float(grid[i])))
    return Program(metric=metric, r0_m=r0_m, v0_mps=v0_mps, energy=energy,
                   r_min_m=min(edges), r_max_m=max(edges))


def integral_V(metric: Metric, r0_m: float, v0_mps: float, r_m) -> np.ndarray:
    """V(r) by the integral solution of Eq. nExact (Methods C), independent of the closed form.

    F(r) = exp(−∫_{r₀}^r M ds), M = 2(α²)'/α² − (Φ²)'/Φ²;  (F V)' = −F (α²)'/Φ²;
    V(r) = [v₀² − ∫_{r₀}^r F (α²)'/Φ² ds] / F(r). Each r by adaptive quadrature.
    """
    def M(s):
        return 2.0 * metric.dalpha2_dr(s) / metric.alpha2(s) - metric.dphi2_dr(s) / metric.phi2(s)

    def F(s):
        return math.exp(-quad(M, r0_m, s, epsabs=0, epsrel=1e-13, limit=200)[0])

    def one(r):
        src = quad(lambda s: F(s) * metric.dalpha2_dr(s) / metric.phi2(s), r0_m, r,
                   epsabs=0, epsrel=1e-12, limit=200)[0]
        return (v0_mps**2 - src) / F(r)

    r = np.asarray(r_m, dtype=float)
    out = np.array([one(float(x)) for x in np.ravel(r)]).reshape(r.shape)
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class PaperSchwarzschild:
    """The paper's analytic Schwarzschild program (Methods C), α² = 1 − r_s/r, Φ² = 1/α².

    V = r_s (r − r_s)²/r³ + C ((r − r_s)/r)³,
    k = r_s (r − r_s)(r + C r + r_s − C r_s)/(2 r⁴),
    C = v₀² r₀³/(r₀ − r_s)³ − r_s/(r₀ − r_s).
    """

    r_s_m: float
    r0_m: float
    v0_mps: float

    @property
    def C(self) -> float:
        rs, r0, v0 = self.r_s_m, self.r0_m, self.v0_mps
        return v0**2 * r0**3 / (r0 - rs) ** 3 - rs / (r0 - rs)

    @property
    def energy(self) -> float:
        """E from C = 1 − 1/E²."""
        return 1.0 / math.sqrt(1.0 - self.C)

    def V(self, r_m):
        r, rs, C = np.asarray(r_m, dtype=float), self.r_s_m, self.C
        return rs * (r - rs) ** 2 / r**3 + C * ((r - rs) / r) ** 3

    def k_mps2(self, r_m):
        r, rs, C = np.asarray(r_m, dtype=float), self.r_s_m, self.C
        return rs * (r - rs) * (r + C * r + rs - C * rs) / (2.0 * r**4)


def schwarzschild_paper_analytic(r_s_m: float, r0_m: float, v0_mps: float) -> PaperSchwarzschild:
    """The third, fully analytic path for the paper's Schwarzschild form (Methods C)."""
    return PaperSchwarzschild(float(r_s_m), float(r0_m), float(v0_mps))


def V_function(program: Program) -> Callable:
    """The closed-form V of a program as a plain function (for plotting/tests)."""
    return program.V
