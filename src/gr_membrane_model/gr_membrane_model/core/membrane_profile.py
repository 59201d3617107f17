"""Membrane profile files: the height z(r) of the lab membrane and the turning it causes.

Format (ROS 2 parameter YAML, read by the plant, the tilt filter and the controller)::

    /**:
      ros__parameters:
        membrane:
          name: lab_spandex
          description: ...
          radius_m: 1.2                 # membrane edge (2.4 m diameter)
          k_coefficient: 0.7            # C in k(r) = C g |z'(r)| (dimensionless, calibrated)
          g_mps2: 9.80665
          r_table_m: [...]              # strictly increasing, from 0
          z_table_m: [...]              # height, z up; non-decreasing outward on a depression

The documented interpolant is PCHIP (monotone cubic Hermite) of z against r, so a monotone table
gives a monotone profile and a continuous slope; z'(0) is forced to 0 by symmetry (a table that
starts at r = 0 is interpolated together with its mirror image z(−r) = z(r)).
Profiles are made by `gr_membrane_model.core.membrane` (analytic, measured-table fit,
linear-elastic solver, design) and written with `membrane.write_membrane_file`.
A flat floor is a table of zeros (k_membrane = 0, γ = 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from gr_common.core.paths import resolve_config
import numpy as np
from scipy.interpolate import PchipInterpolator

from .spacetime_file import _array, flatten, read_ros_parameters
from .splines import scalar_ppoly

G_MPS2 = 9.80665


class MembraneFileError(ValueError):
    """A membrane file is malformed; the message names the field and value."""


@dataclass(frozen=True)
class MembraneProfile:
    """z(r), z'(r), slope γ(r) and the membrane's own turning k_mem(r) = C g |z'(r)|."""

    name: str
    r_table_m: np.ndarray
    z_table_m: np.ndarray
    radius_m: float
    k_coefficient: float = 1.0
    g_mps2: float = G_MPS2
    params: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self):
        r = np.asarray(self.r_table_m, dtype=float)
        z = np.asarray(self.z_table_m, dtype=float)
        if r[0] == 0.0:
            # PCHIP of the mirrored table z(-r) = z(r): the derivative at a sign change of the
            # secants is 0, so z'(0) = 0 exactly (symmetry) instead of a one-sided estimate.
            r, z = np.r_[-r[:0:-1], r], np.r_[z[:0:-1], z]
        interp = PchipInterpolator(r, z, extrapolate=True)
        object.__setattr__(self, '_z', interp)
        object.__setattr__(self, '_dz', interp.derivative(1))
        object.__setattr__(self, '_d2z', interp.derivative(2))
        # the same slope polynomial on plain floats, for the control loop (no numpy per call)
        object.__setattr__(self, '_dz_float', scalar_ppoly(self._dz))
        object.__setattr__(self, '_d2z_float', scalar_ppoly(self._d2z))
        object.__setattr__(self, '_r_lo_hi', (float(self.r_table_m[0]),
                                              float(self.r_table_m[-1])))

    @property
    def is_flat(self) -> bool:
        return bool(np.all(self.z_table_m == self.z_table_m[0]))

    def _r(self, r_m):
        return np.clip(np.abs(np.asarray(r_m, dtype=float)), self.r_table_m[0], self.r_table_m[-1])

    @staticmethod
    def _out(a):
        return float(a) if np.ndim(a) == 0 else a

    def z_m(self, r_m):
        """Height z(r) [m] (clamped to the table ends)."""
        return self._out(self._z(self._r(r_m)))

    def dz_dr(self, r_m):
        """Slope z'(r) [m/m]; 0 beyond the table."""
        r = np.asarray(r_m, dtype=float)
        inside = (np.abs(r) >= self.r_table_m[0]) & (np.abs(r) <= self.r_table_m[-1])
        return self._out(np.where(inside, self._dz(self._r(r)), 0.0))

    def d2z_dr2(self, r_m):
        """Curvature z''(r) [1/m]."""
        return self._out(self._d2z(self._r(r_m)))

    def gamma_rad(self, r_m):
        """Local slope angle γ(r) = atan z'(r) [rad]."""
        return self._out(np.arctan(self.dz_dr(r_m)))

    def psi(self, r_m):
        """Ψ = sqrt(1 + z'²): arc length along the surface per unit horizontal radius."""
        return self._out(np.sqrt(1.0 + np.square(self.dz_dr(r_m))))

    def k_mps2(self, r_m):
        """Turning the membrane itself causes on the vehicle: k_mem = C g |z'(r)| [m/s²]."""
        return self._out(self.k_coefficient * self.g_mps2 * np.abs(self.dz_dr(r_m)))

    # --- the same polynomials on one float radius, in pure Python: no numpy per call (the
    # controller, the plant and the IMU model evaluate them at every step)
    def dz_at(self, r_m: float) -> float:
        """dz_dr of one float radius."""
        a = abs(r_m)
        lo, hi = self._r_lo_hi
        return self._dz_float(a) if lo <= a <= hi else 0.0

    def d2z_at(self, r_m: float) -> float:
        """d2z_dr2 of one float radius (clamped to the table ends, as d2z_dr2)."""
        lo, hi = self._r_lo_hi
        return self._d2z_float(min(max(abs(r_m), lo), hi))

    def k_at_mps2(self, r_m: float) -> float:
        """k_mps2 of one float radius."""
        return self.k_coefficient * self.g_mps2 * abs(self.dz_at(r_m))


def membrane_from_parameters(params: Mapping[str, Any],
                             source: str = '<parameters>') -> MembraneProfile:
    nested = any(isinstance(v, Mapping) for v in params.values())
    flat = flatten(params) if nested else dict(params)
    try:
        r = _array(flat, 'membrane.r_table_m', source)
        z = _array(flat, 'membrane.z_table_m', source)
    except ValueError as exc:
        raise MembraneFileError(str(exc)) from None
    if r.size != z.size:
        raise MembraneFileError(f'{source}: membrane.r_table_m has {r.size} entries, '
                                f'membrane.z_table_m {z.size}')
    if np.any(np.diff(r) <= 0):
        i = int(np.flatnonzero(np.diff(r) <= 0)[0])
        raise MembraneFileError(f'{source}: membrane.r_table_m must be strictly increasing, '
                                f'r[{i}]={r[i]} then r[{i + 1}]={r[i + 1]}')
    if r[0] < 0:
        raise MembraneFileError(f'{source}: membrane.r_table_m[0] is {r[0]}, must be >= 0')
    name = flat.get('membrane.name')
    if not isinstance(name, str) or not name:
        raise MembraneFileError(f'{source}: membrane.name must be a non-empty string, '
                                f'got {name!r}')
    values = {}
    for key, default, lo in (('radius_m', float(r[-1]), 0.0), ('k_coefficient', 1.0, None),
                             ('g_mps2', G_MPS2, 0.0)):
        v = flat.get(f'membrane.{key}', default)
        if not isinstance(v, (int, float)) or not np.isfinite(v) or (lo is not None and v <= lo):
            raise MembraneFileError(f'{source}: membrane.{key} must be a finite number'
                                    f'{" > 0" if lo is not None else ""}, got {v!r}')
        values[key] = float(v)
    return MembraneProfile(name=name, r_table_m=r, z_table_m=z, params=flat, **values)


def load_membrane(path: str | Path) -> MembraneProfile:
    """Load and validate a membrane file; MembraneFileError names the first problem."""
    return membrane_from_parameters(read_ros_parameters(path, MembraneFileError), str(path))


def flat_floor(radius_m: float = 1.2) -> MembraneProfile:
    """A flat floor: z = 0, no membrane turning."""
    r = np.linspace(0.0, radius_m, 5)
    return MembraneProfile(name='flat_floor', r_table_m=r, z_table_m=np.zeros_like(r),
                           radius_m=radius_m, k_coefficient=0.0)


def load_membrane_named(name: str):
    """A membrane by bare name or path (gr_common.core.paths); `flat_floor` (or '') is built
    in if no file is found."""
    if name in ('', 'flat', 'flat_floor'):
        try:
            return load_membrane(resolve_config('membranes', 'flat_floor'))
        except FileNotFoundError:
            return flat_floor()
    return load_membrane(resolve_config('membranes', name))
