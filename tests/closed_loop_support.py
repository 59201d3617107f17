"""Helpers for the closed-loop tests (engineer C): small spacetime files, orbit reduction."""
from __future__ import annotations

from pathlib import Path

from gr_membrane_model.core.metrics import FlatMetric, SchwarzschildIsotropic
from gr_membrane_model.core.programming import program_metric
from gr_membrane_model.core.spacetime_file import dump_spacetime, load_spacetime
import numpy as np


def write_spacetime(path: Path, name: str = 'test_schwarzschild', r_s_m: float = 0.02,
                    r0_m: float = 0.3, v0_mps: float = 0.16, r_min_m: float = 0.02,
                    r_max_m: float = 1.2, n: int = 400) -> Path:
    """A schwarzschild_isotropic table with fast orbits (radial period ≈ 10 s)."""
    metric = SchwarzschildIsotropic(r_s_m) if r_s_m > 0 else FlatMetric()
    prog = program_metric(metric, r0_m, v0_mps, r_min_m=r_min_m, r_max_m=r_max_m)
    r = np.geomspace(prog.r_min_m, prog.r_max_m * (1 - 1e-9), n)
    flat = {'spacetime.name': name, 'spacetime.metric.kind': metric.kind,
            'spacetime.metric.r_s_m': r_s_m, 'spacetime.r0_m': r0_m, 'spacetime.v0_mps': v0_mps,
            'spacetime.energy': prog.energy, 'spacetime.r_min_m': float(r[0]),
            'spacetime.r_max_m': float(r[-1]), 'spacetime.r_table_m': r.tolist(),
            'spacetime.v_table_mps': np.sqrt(prog.V(r)).tolist(),
            'spacetime.k_table_mps2': np.asarray(prog.k_mps2(r)).tolist(),
            'spacetime.provenance.command': 'tests/closed_loop_support.py'}
    path = Path(path)
    path.write_text(dump_spacetime(flat))
    load_spacetime(path)
    return path


def write_flat(path: Path, v_mps: float = 0.15) -> Path:
    """Flat spacetime: constant speed, k = 0."""
    r = np.linspace(0.0, 1.2, 50)
    flat = {'spacetime.name': 'test_flat', 'spacetime.metric.kind': 'flat',
            'spacetime.r_table_m': r.tolist(), 'spacetime.v_table_mps': [v_mps] * r.size,
            'spacetime.k_table_mps2': [0.0] * r.size}
    Path(path).write_text(dump_spacetime(flat))
    return Path(path)
