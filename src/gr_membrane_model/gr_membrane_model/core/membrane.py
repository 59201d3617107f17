"""Membrane physics: z(r) of the 2.4 m spandex membrane, its elastic model and its design.

Three ways to get a profile z(r) (z up, origin at the membrane centre, depression ⇒ z' ≥ 0):

* a **measured table** of (r, z) points → `fit_measured_profile`: a monotone smoothing spline
  (non-decreasing knot values fitted by bounded least squares with a second-difference penalty,
  then the documented PCHIP interpolant of `MembraneProfile`);
* the **analytic sag + central depression** of the paper (section "An active object with fixed
  speed"): `AnalyticMembrane` = parabolic sag from the membrane's own weight, a central
  depression held by the actuator, and the dimple of the vehicle standing at r;
* the **axisymmetric linear-elastic solver** of the paper's Poisson equation
  (1/r) d/dr (r E(r) z') = P(r)  →  `membrane_design.solve_elastic`.

Slope γ = atan z', vehicle turning k(r) = C g |z'(r)| (`MembraneProfile.k_mps2`).
**Design** (`membrane_design`: `design_modulus`, `design_load`): for a target k(r) find E(r)
(or P(r)) that gives it on the membrane, or raise `MembraneDesignError` naming the radius and
the reason.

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
from typing import Sequence

import numpy as np
from scipy.optimize import brentq, lsq_linear

from .membrane_design import design_load, design_modulus, LAB_K_COEFFICIENT, LAB_RADIUS_M, \
    MembraneDesignError, spacetime_target_k
from .membrane_profile import flat_floor, G_MPS2, MembraneProfile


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
        f'(core.membrane_design.design_{args.vary}); depth {design.depth_m:.4g} m',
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
