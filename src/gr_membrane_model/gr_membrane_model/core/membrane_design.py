"""Membrane design: the axisymmetric linear-elastic solver of the paper's Poisson equation and
the design of a modulus E(r) or a load P(r) for a target turning k(r).

    (1/r) d/dr (r E(r) z') = P(r),  z(R) = 0   →  `solve_elastic`
    r E(r) z'(r) = Q(r),  Q(r) = F_c / 2π + ∫_a^r s P(s) ds  (a rigid actuator disc of radius a)

`design_modulus` / `design_load` find E(r) (or P(r)) whose profile gives k(r) = C g z'(r), or
raise `MembraneDesignError` naming the radius and the reason; `spacetime_target_k` turns a
spacetime file's k(r) into a design target.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable

import numpy as np
from scipy.integrate import cumulative_trapezoid

from .membrane_profile import G_MPS2, MembraneProfile

#: Lab membrane of the paper: circular spandex on a 2.4 m diameter frame.
LAB_RADIUS_M = 1.2
#: C in k = C g |z'|. The paper calibrates it from the vehicle's acceleration near the rim but
#: prints no value; 0.7 (between 5/7, a rolling sphere, and 1, a frictionless point on the
#: slope) is the nominal value until `gr-calibrate` measures it.
LAB_K_COEFFICIENT = 0.7


class MembraneDesignError(ValueError):
    """A target k(r) cannot be produced by the membrane; the message says where and why."""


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
