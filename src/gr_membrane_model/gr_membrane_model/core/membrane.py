"""Membrane physics: z(r) of the 2.4 m spandex membrane, its elastic model and its design.

Three ways to get a profile z(r) (z up, origin at the membrane centre, depression ⇒ z' ≥ 0):

* a **measured table** of (r, z) points → `fit_measured_profile`: a monotone smoothing spline
  (non-decreasing knot values fitted by bounded least squares with a second-difference penalty,
  then the documented PCHIP interpolant of `MembraneProfile`);
* the **analytic sag + central depression** of the paper (section "An active object with fixed
  speed"): `AnalyticMembrane` = parabolic sag from the membrane's own weight, a central
  depression held by the actuator, and the dimple of the vehicle standing at r;
* the **axisymmetric linear-elastic solver** of the paper's Poisson equation
  (1/r) d/dr (r E(r) z') = P(r)  →  `solve_elastic`.

Slope γ = atan z', vehicle turning k(r) = C g |z'(r)| (`MembraneProfile.k_mps2`).
**Design** (`design_modulus`, `design_load`): for a target k(r) find E(r) (or P(r)) that gives
it on the membrane, or raise `MembraneDesignError` naming the radius and the reason.

Integrating the Poisson equation once (regularity at r = 0) gives the identity every solver and
design function here uses:

    r E(r) z'(r) = Q(r),   Q(r) = ∫₀ʳ s P(s) ds,
or, with a rigid actuator disc of radius a carrying the total force F_c (z' = 0 on the disc),
    Q(r) = F_c / 2π + ∫_a^r s P(s) ds   for r ≥ a.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
import sys
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.optimize import brentq, lsq_linear

from .membrane_profile import flat_floor, G_MPS2, MembraneProfile

#: Lab membrane of the paper: circular spandex on a 2.4 m diameter frame.
LAB_RADIUS_M = 1.2


class MembraneDesignError(ValueError):
    """A target k(r) cannot be produced by the membrane; the message says where and why."""


def radial_grid(radius_m: float, n: int = 161, power: float = 1.5) -> np.ndarray:
    """Table radii 0 … radius_m, denser near the centre where the profile bends most."""
    if n < 4:
        raise ValueError(f'n must be >= 4, got {n}')
    return radius_m * np.linspace(0.0, 1.0, n) ** power


# --------------------------------------------------------------------------------------------
# Analytic sag + central depression (+ vehicle dimple)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AnalyticMembrane:
    """Tensioned membrane under its own weight, pulled down at the centre, carrying the vehicle.

    All three parts solve (1/r)(r T z')' = load with z(R) = 0 for a uniform tension T [N/m]:

    * sag, uniform load P:            z = −P (R² − r²) / (4T)                      (parabolic)
    * actuator, load F_c a²/(π(r²+a²)²) (a smoothed point force F_c of width a):
                                      z = −F_c ln((R² + a²)/(r² + a²)) / (4πT)
    * vehicle dimple measured under the standing vehicle (weight F_v = m g, contact radius b),
      the self-deflection of a point load in a disc with a fixed rim:
                                      w = F_v ln(1 + (R² − r²)/(R b)) / (2πT)
    F_c is chosen so that the centre sits `center_depth_m` below the rim.
    """

    radius_m: float = LAB_RADIUS_M
    center_depth_m: float = 0.15
    tension_npm: float = 150.0
    load_npm2: float = 2.45
    actuator_radius_m: float = 0.05
    vehicle_mass_kg: float = 0.15
    vehicle_contact_radius_m: float = 0.03
    g_mps2: float = G_MPS2

    def __post_init__(self):
        for name in ('radius_m', 'tension_npm', 'actuator_radius_m', 'vehicle_contact_radius_m',
                     'g_mps2'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v}')
        for name in ('center_depth_m', 'load_npm2', 'vehicle_mass_kg'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be >= 0, got {v}')
        if self.center_depth_m < self._passive_depth_m():
            raise ValueError(f'center_depth_m must be >= {self._passive_depth_m():.6g} (the depth '
                             f'the sag and the vehicle alone give), got {self.center_depth_m}')

    def _sag(self, r):
        return -self.load_npm2 * (self.radius_m ** 2 - r ** 2) / (4.0 * self.tension_npm)

    def _dimple(self, r):
        f_v = self.vehicle_mass_kg * self.g_mps2
        big_r, b = self.radius_m, self.vehicle_contact_radius_m
        return (f_v * np.log1p((big_r ** 2 - r ** 2) / (big_r * b))
                / (2.0 * np.pi * self.tension_npm))

    def _actuator_shape(self, r):
        a2, big_r2 = self.actuator_radius_m ** 2, self.radius_m ** 2
        return -np.log((big_r2 + a2) / (r ** 2 + a2)) / (4.0 * np.pi * self.tension_npm)

    def _passive_depth_m(self) -> float:
        return float(-self._sag(0.0) + self._dimple(0.0))

    @property
    def actuator_force_n(self) -> float:
        """F_c [N] that holds the centre at `center_depth_m`."""
        return float((self.center_depth_m - self._passive_depth_m()) / -self._actuator_shape(0.0))

    def z_m(self, r_m):
        r = np.clip(np.abs(np.asarray(r_m, dtype=float)), 0.0, self.radius_m)
        return self._sag(r) + self.actuator_force_n * self._actuator_shape(r) - self._dimple(r)

    def dz_dr(self, r_m):
        r = np.clip(np.abs(np.asarray(r_m, dtype=float)), 0.0, self.radius_m)
        t, a2 = self.tension_npm, self.actuator_radius_m ** 2
        f_v = self.vehicle_mass_kg * self.g_mps2
        big_r, b = self.radius_m, self.vehicle_contact_radius_m
        sag = self.load_npm2 * r / (2.0 * t)
        act = self.actuator_force_n * r / (2.0 * np.pi * t * (r ** 2 + a2))
        dimple = f_v * (2.0 * r / (big_r * b)) / (1.0 + (big_r ** 2 - r ** 2) / (big_r * b)) \
            / (2.0 * np.pi * t)
        return sag + act + dimple

    def d2z_dr2(self, r_m):
        """z''(r) [1/m], analytic (smooth: no table kinks for the marble's Eq. passive1)."""
        r = np.clip(np.abs(np.asarray(r_m, dtype=float)), 0.0, self.radius_m)
        t, a2 = self.tension_npm, self.actuator_radius_m ** 2
        f_v = self.vehicle_mass_kg * self.g_mps2
        d = self.radius_m * self.vehicle_contact_radius_m + self.radius_m ** 2 - r ** 2
        sag = self.load_npm2 / (2.0 * t)
        act = self.actuator_force_n * (a2 - r ** 2) / (2.0 * np.pi * t * (r ** 2 + a2) ** 2)
        dimple = f_v * (2.0 * d + 4.0 * r ** 2) / d ** 2 / (2.0 * np.pi * t)
        return sag + act + dimple

    def profile(self, name: str = 'analytic', k_coefficient: float = 1.0,
                r_table_m: np.ndarray | None = None) -> MembraneProfile:
        r = radial_grid(self.radius_m) if r_table_m is None else np.asarray(r_table_m, float)
        return MembraneProfile(name=name, r_table_m=r, z_table_m=np.asarray(self.z_m(r)),
                               radius_m=self.radius_m, k_coefficient=k_coefficient,
                               g_mps2=self.g_mps2)


#: The lab actuator's pull on the membrane centre [N] (assumed): small, so that the central
#: depression is a sink only for vehicles slower than v² < C g F_c / (2π T) ≈ (6 cm/s)².
LAB_ACTUATOR_FORCE_N = 0.05


def lab_spandex_analytic(friction_drop_m: float = 0.1, friction_path_m: float = 1.5,
                         solve_for: str = 'tension', actuator_force_n: float | None = None,
                         **overrides) -> AnalyticMembrane:
    """The paper's lab membrane, fixed by the friction experiment (Methods A).

    A marble released at rest on the rim rolls through the centre and stops after a path
    ℓ = 1.5 m, i.e. at r = ℓ − R = 0.3 m on the far side, Δh = 0.1 m below the rim, so
    z(R) − z(ℓ − R) = Δh on this membrane. `solve_for`:

    * 'tension' (default, the shipped file): the actuator pulls with `actuator_force_n`
      (default LAB_ACTUATOR_FORCE_N) and the uniform tension T is solved. The drop is then
      carried by the sag of the membrane's own weight and the 150 g vehicle's dimple, as the
      paper describes the shape (parabolic sag, tautness, dimple): T ≈ 16.5 N/m, 0.12 m deep;
      circular orbits at 0.1–0.4 m/s lie at r ≈ 0.12–0.45 m, outside the 5 cm actuator;
    * 'depth' (the model before issue 11): T given (default 150 N/m) and the centre depth
      solved: a 0.22 m deep actuator-held cone (k_mem ≈ 4.4 m/s² at 5 cm) whose circular
      orbits at lab speeds lie inside the actuator.
    """
    base = AnalyticMembrane(**{'center_depth_m': 10.0, **overrides})
    r_stop = friction_path_m - base.radius_m
    if not 0.0 <= r_stop < base.radius_m:
        raise ValueError(f'friction_path_m must lie in [R, 2R), got {friction_path_m}')
    if solve_for not in ('tension', 'depth'):
        raise ValueError(f"solve_for must be 'tension' or 'depth', got {solve_for!r}")

    def drop(m):
        return float(m.z_m(base.radius_m) - m.z_m(r_stop))

    if solve_for == 'depth':
        def miss(depth):
            return drop(AnalyticMembrane(**{**overrides, 'center_depth_m': depth})) \
                - friction_drop_m

        lo = AnalyticMembrane(**{**overrides, 'center_depth_m': 10.0})._passive_depth_m()
        depth = brentq(miss, lo, lo + 10.0 * base.radius_m, xtol=1e-12)
        return AnalyticMembrane(**{**overrides, 'center_depth_m': depth})
    force = LAB_ACTUATOR_FORCE_N if actuator_force_n is None else float(actuator_force_n)
    if not (math.isfinite(force) and force >= 0):
        raise ValueError(f'actuator_force_n must be >= 0, got {actuator_force_n!r}')

    def with_tension(t):
        probe = AnalyticMembrane(**{**overrides, 'tension_npm': t, 'center_depth_m': 1e3})
        depth = probe._passive_depth_m() - force * probe._actuator_shape(0.0)
        return AnalyticMembrane(**{**overrides, 'tension_npm': t,
                                   'center_depth_m': float(depth)})

    t = brentq(lambda t: drop(with_tension(t)) - friction_drop_m, 2.0, 1e5, xtol=1e-12)
    return with_tension(t)


#: C in k = C g |z'|. The paper calibrates it from the vehicle's acceleration near the rim but
#: prints no value; 0.7 (between 5/7, a rolling sphere, and 1, a frictionless point on the
#: slope) is the nominal value until `gr-calibrate` measures it.
LAB_K_COEFFICIENT = 0.7


def lab_spandex(n: int = 161) -> MembraneProfile:
    """The shipped `config/membranes/lab_spandex.yaml` profile (regenerated by a test)."""
    model = lab_spandex_analytic()
    return model.profile(name='lab_spandex', k_coefficient=LAB_K_COEFFICIENT,
                         r_table_m=radial_grid(model.radius_m, n))


# --------------------------------------------------------------------------------------------
# Measured table → monotone smoothing spline
# --------------------------------------------------------------------------------------------
def fit_measured_profile(r_m: Sequence[float], z_m: Sequence[float], *, name: str = 'measured',
                         radius_m: float | None = None, n_knots: int = 25,
                         smoothing: float = 1e-4, k_coefficient: float = 1.0,
                         g_mps2: float = G_MPS2) -> MembraneProfile:
    """Monotone smoothing spline through noisy (r, z) measurements of a depression.

    Knot heights z_j = z_0 + Σ_{i≤j} Δ_i with Δ_i ≥ 0 (monotone by construction) minimise
    Σ (ẑ(r_n) − z_n)² + λ Σ (second difference of z_j)² (λ = `smoothing` × number of points),
    ẑ linear between knots; the result is the PCHIP profile through the knots, monotone and C¹.
    """
    r = np.abs(np.asarray(r_m, dtype=float))
    z = np.asarray(z_m, dtype=float)
    if r.shape != z.shape or r.ndim != 1:
        raise ValueError(f'r_m and z_m must be 1-D of equal length, got {r.shape} and {z.shape}')
    if r.size < 4:
        raise ValueError(f'need at least 4 measurements, got {r.size}')
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(z))):
        raise ValueError('r_m and z_m must be finite')
    if n_knots < 4:
        raise ValueError(f'n_knots must be >= 4, got {n_knots}')
    if not smoothing >= 0:
        raise ValueError(f'smoothing must be >= 0, got {smoothing}')
    big_r = float(r.max()) if radius_m is None else float(radius_m)
    knots = np.linspace(0.0, big_r, n_knots)
    # linear-interpolation basis B (data × knots), then knots = T x with x = [z0, Δ1..]
    idx = np.clip(np.searchsorted(knots, r, side='right') - 1, 0, n_knots - 2)
    w = (r - knots[idx]) / (knots[idx + 1] - knots[idx])
    basis = np.zeros((r.size, n_knots))
    basis[np.arange(r.size), idx] = 1.0 - w
    basis[np.arange(r.size), idx + 1] = w
    cum = np.tril(np.ones((n_knots, n_knots)))           # z_j = Σ_{i≤j} x_i
    d2 = np.diff(np.eye(n_knots), 2, axis=0)
    lam = math.sqrt(smoothing * r.size)
    a = np.vstack([basis @ cum, lam * (d2 @ cum)])
    b = np.concatenate([z, np.zeros(n_knots - 2)])
    lower = np.r_[-np.inf, np.zeros(n_knots - 1)]
    sol = lsq_linear(a, b, bounds=(lower, np.full(n_knots, np.inf)), method='bvls')
    return MembraneProfile(name=name, r_table_m=knots, z_table_m=cum @ sol.x, radius_m=big_r,
                           k_coefficient=k_coefficient, g_mps2=g_mps2)


# --------------------------------------------------------------------------------------------
# Linear-elastic solver and design
# --------------------------------------------------------------------------------------------
FloatFn = Callable[[np.ndarray], np.ndarray]


def _as_fn(value) -> FloatFn:
    if callable(value):
        return lambda r: np.broadcast_to(np.asarray(value(r), dtype=float), np.shape(r))
    return lambda r: np.full(np.shape(r), float(value))


@dataclass(frozen=True)
class ElasticSolution:
    """z(r) of (1/r)(r E z')' = P with z(R) = 0; tables on `r_m`."""

    r_m: np.ndarray
    z_m: np.ndarray
    dz_dr: np.ndarray
    modulus_npm: np.ndarray
    load_npm2: np.ndarray
    center_force_n: float

    def profile(self, name: str = 'elastic', k_coefficient: float = 1.0,
                g_mps2: float = G_MPS2) -> MembraneProfile:
        return MembraneProfile(name=name, r_table_m=self.r_m, z_table_m=self.z_m,
                               radius_m=float(self.r_m[-1]), k_coefficient=k_coefficient,
                               g_mps2=g_mps2)


def _q_of_r(r, load, center_force_n, inner_radius_m=0.0):
    """Q(r) = F_c/2π + ∫_a^r s P(s) ds, a = inner_radius_m (trapezoid; r[0] must be 0).

    With an actuator disc (a > 0) F_c is the whole force the disc carries, its own load
    included, so the load integral starts at the disc edge.
    """
    cum = cumulative_trapezoid(r * load, r, initial=0.0)
    return cum - np.interp(inner_radius_m, r, cum) + center_force_n / (2.0 * np.pi)


def solve_elastic(modulus_npm, load_npm2, *, radius_m: float = LAB_RADIUS_M,
                  center_force_n: float = 0.0, r_m: np.ndarray | None = None,
                  inner_radius_m: float = 0.0) -> ElasticSolution:
    """Axisymmetric linear-elastic membrane (1/r)(r E z')' = P, z(R) = 0, regular at r = 0.

    `modulus_npm` E(r) [N/m] and `load_npm2` P(r) [N/m²] are numbers or callables of r.
    r E z' = Q(r) (see module docstring), z(r) = −∫_r^R z' ds. A central point force needs
    `inner_radius_m` > 0 (a rigid actuator disc of that radius, z' = 0 inside).
    """
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f'radius_m must be > 0, got {radius_m}')
    if center_force_n != 0.0 and not inner_radius_m > 0:
        raise ValueError('inner_radius_m must be > 0 with a central point force, got '
                         f'{inner_radius_m}')
    r = np.linspace(0.0, radius_m, 2001) if r_m is None else np.asarray(r_m, dtype=float)
    if r[0] != 0.0 or np.any(np.diff(r) <= 0):
        raise ValueError('r_m must start at 0 and be strictly increasing')
    e = _as_fn(modulus_npm)(r)
    p = _as_fn(load_npm2)(r)
    if np.any(~np.isfinite(e)) or np.any(e <= 0):
        i = int(np.flatnonzero(~(e > 0))[0])
        raise ValueError(f'modulus_npm must be finite and > 0, got {e[i]} at r={r[i]} m')
    if np.any(~np.isfinite(p)):
        raise ValueError('load_npm2 must be finite')
    q = _q_of_r(r, p, center_force_n, inner_radius_m)      # z' = 0 inside the disc
    outer = r >= inner_radius_m if inner_radius_m > 0 else np.ones(r.size, bool)
    with np.errstate(divide='ignore', invalid='ignore'):
        dz = np.where(outer & (r > 0), q / (r * e), 0.0)   # z'(0) = 0 by symmetry
    ro, dzo = r[outer], dz[outer]
    z = np.empty_like(r)
    z[outer] = -(np.trapezoid(dzo, ro) - cumulative_trapezoid(dzo, ro, initial=0.0))
    z[~outer] = z[outer][0]                            # the rigid disc is flat: z = z(a)
    return ElasticSolution(r_m=r, z_m=z, dz_dr=dz, modulus_npm=e, load_npm2=p,
                           center_force_n=float(center_force_n))


def _target_slope(target_k, r, k_coefficient, g_mps2):
    k = _as_fn(target_k)(r)
    if np.any(~np.isfinite(k)):
        i = int(np.flatnonzero(~np.isfinite(k))[0])
        raise MembraneDesignError(f'target k is {k[i]} at r={r[i]:.6g} m: must be finite')
    if np.any(k < 0):
        i = int(np.flatnonzero(k < 0)[0])
        raise MembraneDesignError(
            f'target k is {k[i]:.6g} m/s² < 0 at r={r[i]:.6g} m: a membrane gives '
            "k = C g |z'| >= 0 (it can only attract)")
    if not (k_coefficient > 0 and g_mps2 > 0):
        raise MembraneDesignError(f'k_coefficient and g_mps2 must be > 0, got {k_coefficient}, '
                                  f'{g_mps2}')
    return k / (k_coefficient * g_mps2)


@dataclass(frozen=True)
class MembraneDesign:
    """E(r) or P(r) that produces a target k(r), with the resulting profile and check."""

    r_m: np.ndarray
    modulus_npm: np.ndarray
    load_npm2: np.ndarray
    center_force_n: float
    solution: ElasticSolution
    k_coefficient: float
    g_mps2: float

    @property
    def depth_m(self) -> float:
        return float(-self.solution.z_m[0])

    def profile(self, name: str = 'designed') -> MembraneProfile:
        return self.solution.profile(name, self.k_coefficient, self.g_mps2)


def _design_grid(radius_m, inner_radius_m, n):
    if not 0.0 <= inner_radius_m < radius_m:
        raise MembraneDesignError(f'inner_radius_m must be in [0, {radius_m}), got '
                                  f'{inner_radius_m}')
    outer = np.linspace(inner_radius_m, radius_m, n)
    return outer if inner_radius_m == 0.0 else np.r_[0.0, outer]


def _check_slope(slope, r, max_slope):
    if np.any(slope > max_slope):
        i = int(np.flatnonzero(slope > max_slope)[0])
        raise MembraneDesignError(
            f"target needs slope z'={slope[i]:.4g} (γ={math.degrees(math.atan(slope[i])):.1f}°) "
            f'at r={r[i]:.6g} m, steeper than max_slope={max_slope} '
            '(the linear small-slope membrane model and the vehicle fail there)')


def design_modulus(target_k, *, load_npm2=2.45, radius_m: float = LAB_RADIUS_M,
                   inner_radius_m: float = 0.0, center_force_n: float = 0.0,
                   k_coefficient: float = LAB_K_COEFFICIENT, g_mps2: float = G_MPS2,
                   modulus_range_npm: tuple[float, float] = (1.0, 1e5),
                   max_slope: float = 1.0, max_depth_m: float = 0.5,
                   n: int = 2001) -> MembraneDesign:
    """E(r) [N/m] so that k(r) = C g z'(r) equals `target_k` on [inner_radius_m, radius_m].

    From r E z' = Q(r):  E(r) = Q(r) / (r z'_target(r)),  z'_target = k / (C g).
    Raises MembraneDesignError (radius and reason) when E would be ≤ 0, infinite or outside
    `modulus_range_npm` (a loaded membrane cannot be flat where k = 0), when the slope exceeds
    `max_slope`, or when the depth exceeds `max_depth_m`.
    """
    r = _design_grid(radius_m, inner_radius_m, n)
    p = _as_fn(load_npm2)(r)
    q = _q_of_r(r, p, center_force_n if inner_radius_m > 0 else 0.0, inner_radius_m)
    act = np.ones(r.size, bool)
    if inner_radius_m > 0:
        act[0] = False                     # r = 0 sits inside the rigid actuator disc
    ra = r[act]
    slope = _target_slope(target_k, ra, k_coefficient, g_mps2)
    _check_slope(slope, ra, max_slope)
    qa = q[act]
    with np.errstate(divide='ignore', invalid='ignore'):
        e = qa / (ra * slope)
    if inner_radius_m == 0.0:
        # r → 0: Q ≈ P r²/2 so E(0) = P(0) / (2 z''(0)); use the next point's value
        e[0] = e[1]
    bad = ~np.isfinite(e) | (e <= 0)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        why = ('the target slope is 0 there while the membrane carries load Q='
               f'{qa[i]:.4g} N/m, so E would be infinite') if slope[i] == 0 else \
            f'the load integral Q={qa[i]:.4g} N/m is not positive, so E would be ≤ 0'
        raise MembraneDesignError(f'no modulus E(r) at r={ra[i]:.6g} m: {why}')
    lo, hi = modulus_range_npm
    out = (e < lo) | (e > hi)
    if np.any(out):
        i = int(np.flatnonzero(out)[0])
        raise MembraneDesignError(
            f'needs E={e[i]:.4g} N/m at r={ra[i]:.6g} m, outside the available range '
            f'[{lo:g}, {hi:g}] N/m')
    modulus = np.empty_like(r)
    modulus[act] = e
    modulus[~act] = e[0]
    sol = solve_elastic(lambda rr: np.interp(rr, r, modulus), lambda rr: np.interp(rr, r, p),
                        radius_m=radius_m, center_force_n=center_force_n if inner_radius_m else 0,
                        r_m=r, inner_radius_m=inner_radius_m)
    if -sol.z_m[0] > max_depth_m:
        raise MembraneDesignError(f'design depth {-sol.z_m[0]:.4g} m exceeds max_depth_m='
                                  f'{max_depth_m} m')
    return MembraneDesign(r_m=r, modulus_npm=modulus, load_npm2=p,
                          center_force_n=float(center_force_n), solution=sol,
                          k_coefficient=k_coefficient, g_mps2=g_mps2)


def design_load(target_k, *, modulus_npm=150.0, radius_m: float = LAB_RADIUS_M,
                inner_radius_m: float = 0.0, k_coefficient: float = LAB_K_COEFFICIENT,
                g_mps2: float = G_MPS2, load_range_npm2: tuple[float, float] = (0.0, 1e3),
                max_slope: float = 1.0, max_depth_m: float = 0.5,
                n: int = 2001) -> MembraneDesign:
    """P(r) [N/m²] (e.g. a radially varying thickness) so that k(r) = `target_k` for a given E(r).

    Q(r) = r E z'_target is then fixed and P = Q'/r; with an actuator disc (inner_radius_m > 0)
    the central force is F_c = 2π Q(inner_radius_m). Raises MembraneDesignError when P < 0
    (Q decreasing: a membrane's weight cannot pull up), or P outside `load_range_npm2`.
    """
    r = _design_grid(radius_m, inner_radius_m, n)
    act = r >= inner_radius_m if inner_radius_m > 0 else np.ones(r.size, bool)
    if inner_radius_m > 0:
        act[0] = False
    ra = r[act]
    slope = _target_slope(target_k, ra, k_coefficient, g_mps2)
    _check_slope(slope, ra, max_slope)
    e = _as_fn(modulus_npm)(r)
    if np.any(~np.isfinite(e)) or np.any(e <= 0):
        raise MembraneDesignError('modulus_npm must be finite and > 0 everywhere')
    qa = ra * e[act] * slope
    pa = np.gradient(qa, ra, edge_order=2) / np.where(ra > 0, ra, np.nan)
    if inner_radius_m == 0.0:
        pa[0] = pa[1]                       # P(0) = 2 E z''(0): the limit of Q'/r
    center_force = 2.0 * np.pi * qa[0] if inner_radius_m > 0 else 0.0
    lo, hi = load_range_npm2
    out = ~np.isfinite(pa) | (pa < lo - 1e-12) | (pa > hi)
    if np.any(out):
        i = int(np.flatnonzero(out)[0])
        why = ("r E z' decreases there, so the load would pull the membrane up"
               if pa[i] < 0 else f'outside the available range [{lo:g}, {hi:g}] N/m²')
        raise MembraneDesignError(f'needs load P={pa[i]:.4g} N/m² at r={ra[i]:.6g} m: {why}')
    load = np.empty_like(r)
    load[act] = pa
    load[~act] = 0.0
    sol = solve_elastic(lambda rr: np.interp(rr, r, e), lambda rr: np.interp(rr, r, load),
                        radius_m=radius_m, center_force_n=center_force, r_m=r,
                        inner_radius_m=inner_radius_m)
    if -sol.z_m[0] > max_depth_m:
        raise MembraneDesignError(f'design depth {-sol.z_m[0]:.4g} m exceeds max_depth_m='
                                  f'{max_depth_m} m')
    return MembraneDesign(r_m=r, modulus_npm=e, load_npm2=load, center_force_n=center_force,
                          solution=sol, k_coefficient=k_coefficient, g_mps2=g_mps2)


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------
def _fmt_list(values) -> str:
    return '[' + ', '.join(repr(float(v)) for v in values) + ']'


def membrane_file_text(profile: MembraneProfile, description: str,
                       extra: dict | None = None, command: str = '') -> str:
    """ROS 2 parameter YAML of a membrane profile (format: `membrane_profile` docstring)."""
    lines = ['# Generated by gr_membrane_model.core.membrane; regenerate, do not edit by hand.',
             '/**:', '  ros__parameters:', '    membrane:',
             f'      name: {profile.name}',
             f'      description: {description!r}',
             f'      radius_m: {float(profile.radius_m)!r}',
             f'      k_coefficient: {float(profile.k_coefficient)!r}',
             f'      g_mps2: {float(profile.g_mps2)!r}']
    for key, value in (extra or {}).items():
        lines.append(f'      {key}: {value!r}')
    if command:
        lines += ['      provenance:', f'        command: {command!r}']
    lines += [f'      r_table_m: {_fmt_list(profile.r_table_m)}',
              f'      z_table_m: {_fmt_list(profile.z_table_m)}', '']
    return '\n'.join(lines)


def write_membrane_file(profile: MembraneProfile, path: str | Path, description: str,
                        extra: dict | None = None, command: str = '') -> Path:
    path = Path(path)
    path.write_text(membrane_file_text(profile, description, extra, command))
    return path


def shipped_membranes() -> dict[str, tuple[MembraneProfile, str, dict]]:
    """Every file of config/membranes/: name → (profile, description, extra parameters)."""
    lab = lab_spandex_analytic()
    return {
        'lab_spandex': (
            lab_spandex(),
            'Paper lab membrane: 2.4 m spandex (paper), parabolic sag of its own weight + the '
            '150 g vehicle dimple (paper) + a small actuator pull (assumed 0.05 N, 5 cm disc); '
            'tension solved from the Methods A friction experiment (marble from the rim stops '
            'at l = 1.5 m, 0.1 m lower: paper); C nominal 0.7 (assumed; measure it with '
            'gr-calibrate k). Provenance of every number: docs/membrane.md',
            {'center_depth_m': round(lab.center_depth_m, 9),
             'tension_npm': round(lab.tension_npm, 9),
             'actuator_force_n': round(lab.actuator_force_n, 9),
             'load_npm2': lab.load_npm2, 'actuator_radius_m': lab.actuator_radius_m,
             'vehicle_mass_kg': lab.vehicle_mass_kg,
             'vehicle_contact_radius_m': lab.vehicle_contact_radius_m,
             'friction_mu': 0.0667}),
        'flat_floor': (flat_floor(LAB_RADIUS_M),
                       'Flat level floor: z = 0, no membrane turning (k_mem = 0, gamma = 0)', {}),
    }


def spacetime_target_k(tables, radius_m: float = LAB_RADIUS_M) -> Callable:
    """k(r) of a spacetime file as a design target on [0, radius_m].

    Inside the table: its documented interpolant. Beyond the realizable interval (where the
    vehicle cannot be programmed anyway) the target continues as the Newtonian tail
    k(r_max)(r_max/r)², below it as the value at r_min (the design's inner disc covers it).
    """
    lo, hi = float(tables.r_table_m[0]), float(tables.r_table_m[-1])

    def k(r):
        r = np.asarray(r, dtype=float)
        inside = np.clip(r, lo, hi)
        val = np.asarray(tables.k_mps2(inside), dtype=float)
        tail = float(tables.k_mps2(hi)) * (hi / np.maximum(r, hi)) ** 2
        return np.where(r > hi, tail, val)
    return k


def _design_command(args) -> int:
    from gr_common.core.paths import resolve_config
    from .spacetime_file import load_spacetime
    tables = load_spacetime(resolve_config('spacetimes', args.design))
    target = spacetime_target_k(tables)
    common = {'inner_radius_m': args.inner_radius, 'k_coefficient': args.k_coefficient,
              'max_slope': args.max_slope, 'max_depth_m': args.max_depth}
    try:
        if args.vary == 'modulus':
            design = design_modulus(target, load_npm2=args.load, center_force_n=args.center_force,
                                    **common)
        else:
            design = design_load(target, modulus_npm=args.modulus, **common)
    except MembraneDesignError as exc:
        print(f'error: {tables.name}: {exc}', file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f'{tables.name}_{args.vary}_design'
    prof = design.profile(name)
    r = design.r_m
    k_design = design.k_coefficient * design.g_mps2 * np.abs(design.solution.dz_dr)
    rows = np.c_[r, design.modulus_npm, design.load_npm2, design.solution.z_m, target(r),
                 k_design]
    np.savetxt(out / f'{name}.csv', rows, delimiter=',', comments='',
               header='r_m,modulus_npm,load_npm2,z_m,k_target_mps2,k_design_mps2')
    write_membrane_file(
        prof, out / f'{name}.yaml',
        f'Membrane designed for the k(r) of spacetime {tables.name} by varying {args.vary} '
        f'(core.membrane.design_{args.vary}); depth {design.depth_m:.4g} m',
        {'center_force_n': float(design.center_force_n),
         'actuator_radius_m': float(args.inner_radius)},
        command='python -m gr_membrane_model.core.membrane ' + ' '.join(sys.argv[1:]))
    print(f'{name}: depth {design.depth_m:.4g} m, central force {design.center_force_n:.4g} N, '
          f'E {np.min(design.modulus_npm):.4g}..{np.max(design.modulus_npm):.4g} N/m, '
          f'P {np.min(design.load_npm2):.4g}..{np.max(design.load_npm2):.4g} N/m²')
    print(out / f'{name}.yaml')
    return 0


def main(argv=None) -> int:
    """Write the shipped membrane files, or design a membrane for a spacetime's k(r).

    python -m gr_membrane_model.core.membrane --out config/membranes
    python -m gr_membrane_model.core.membrane --design SPACETIME [--vary modulus|load] --out DIR
    """
    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    parser.add_argument('--out', required=True, help='directory to write into')
    parser.add_argument('--design', metavar='SPACETIME',
                        help='spacetime file or bare name: design E(r) or P(r) for its k(r)')
    parser.add_argument('--vary', choices=('modulus', 'load'), default='modulus',
                        help='what varies with r (default modulus E(r))')
    parser.add_argument('--inner-radius', type=float, default=0.05,
                        help='actuator disc radius a [m] (design starts there)')
    parser.add_argument('--center-force', type=float, default=0.5,
                        help='actuator force F_c [N] (--vary modulus)')
    parser.add_argument('--load', type=float, default=2.45,
                        help='membrane weight per area P [N/m²] (--vary modulus)')
    parser.add_argument('--modulus', type=float, default=150.0,
                        help='tension/modulus E [N/m] (--vary load)')
    parser.add_argument('--k-coefficient', type=float, default=LAB_K_COEFFICIENT,
                        help="C in k = C g |z'|")
    parser.add_argument('--max-slope', type=float, default=1.0, help="largest z' allowed")
    parser.add_argument('--max-depth', type=float, default=0.5, help='largest depth [m]')
    args = parser.parse_args(argv)
    if args.design:
        try:
            return _design_command(args)
        except (ValueError, FileNotFoundError) as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, (profile, description, extra) in shipped_membranes().items():
        p = write_membrane_file(profile, out / f'{name}.yaml', description, extra,
                                command='python -m gr_membrane_model.core.membrane --out '
                                        'config/membranes')
        print(p)
    return 0


if __name__ == '__main__':
    sys.exit(main())
