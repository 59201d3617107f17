"""Analysis of recorded runs: measured orbit vs the geodesic the stored spacetime predicts.

`analyze_bags(bag_paths, out_dir) -> dict` (the report, also written to `out_dir/report.json`):

1. the trajectory from `state/odom`, else `mocap/pose`, else `sim/ground_truth` (any namespace;
   header stamps as time, membrane frame);
2. orbit figures with `gr_membrane_model.core.orbits.analyze_orbit`: per-orbit precession,
   A, e, ℓ = A(1 − e²), radial period T;
3. the spacetime stored in the bag (`spacetime` topic JSON: name + content hash; tables from
   `parameters` if the JSON carries them, else resolved by name with gr_common.core.paths and
   checked against the hash) → `orbits.predict_orbit` from the same initial state (r₀, heading) →
   the same figures, overlay and residual plots;
4. across runs: precession vs 1/ℓ and a Kepler plot; `out_dir/report.html` embeds every figure.

Pure Python + numpy/scipy/matplotlib; no rclpy (CDR is parsed by core/bag/cdr.py).
"""
from __future__ import annotations

import base64
from dataclasses import dataclass
import html
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

from gr_membrane_model.core.spacetime_file import tables_for_document
from gr_recording.core.bag.cdr import parse_pose, parse_string_message
from gr_recording.core.bag.errors import BagError
from gr_recording.core.bag.reader import BagReader
import numpy as np

TRAJECTORY_SOURCES = ('state/odom', 'mocap/pose', 'sim/ground_truth')
POSE_TYPES = ('nav_msgs/msg/Odometry', 'geometry_msgs/msg/PoseStamped')
# the closed-loop tolerances (issue 4): measured vs predicted
TOLERANCES = {'precession_rel': 0.03, 'radial_period_rel': 0.01}


class AnalysisError(ValueError):
    """A run cannot be analysed; the message says which bag and why."""


@dataclass
class Trajectory:
    topic: str
    type: str  # noqa: A003 (rosbag2's field name)
    t0_ns: int
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray


def _topic_for(reader: BagReader, wanted: str | None) -> str:
    pose_topics = {n: t for n, t in reader.topics.items() if t.type in POSE_TYPES and
                   t.message_count > 0}
    if wanted:
        matches = [n for n in pose_topics if n == wanted or n.endswith('/' + wanted.strip('/'))]
        if not matches:
            raise AnalysisError(f'{reader.path}: no pose/odometry topic {wanted!r} with messages; '
                                f'candidates: {", ".join(sorted(pose_topics)) or "none"}')
        return sorted(matches)[0]
    for suffix in TRAJECTORY_SOURCES:
        matches = sorted(n for n in pose_topics if n == '/' + suffix or n.endswith('/' + suffix))
        if matches:
            return matches[0]
    raise AnalysisError(f'{reader.path}: no trajectory topic ({", ".join(TRAJECTORY_SOURCES)}) '
                        f'with messages; the bag has {", ".join(sorted(reader.topics)) or "none"}')


def read_trajectory(reader: BagReader, topic: str | None = None) -> Trajectory:
    """The trajectory of the preferred (or given) topic, sorted by header stamp."""
    name = _topic_for(reader, topic)
    type_name = reader.topics[name].type
    rows = []
    bad = 0
    for m in reader.messages([name], ordered=False):   # sorted by header stamp below
        try:
            stamp, x, y, qx, qy, qz, qw = parse_pose(m.data, type_name)
        except ValueError:
            bad += 1
            continue
        if stamp == 0:
            stamp = m.log_time_ns
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        rows.append((stamp, x, y, yaw))
    if len(rows) < 10:
        raise AnalysisError(f'{reader.path}: {name} has {len(rows)} usable samples, need >= 10'
                            + (f' ({bad} undecodable)' if bad else ''))
    a = np.array(rows, dtype=np.float64)
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    order = np.argsort(stamps, kind='stable')
    stamps, a = stamps[order], a[order]
    keep = np.concatenate([[True], np.diff(stamps) > 0])
    stamps, a = stamps[keep], a[keep]
    ok = np.isfinite(a[:, 1]) & np.isfinite(a[:, 2])
    stamps, a = stamps[ok], a[ok]
    t0 = int(stamps[0])
    return Trajectory(name, type_name, t0, (stamps - t0) * 1e-9, a[:, 1], a[:, 2], a[:, 3])


def read_spacetime(reader: BagReader) -> list[dict]:
    """Every JSON document published on a `spacetime` topic, in log-time order."""
    names = [n for n, t in reader.topics.items()
             if n.rsplit('/', 1)[-1] == 'spacetime' and t.type == 'std_msgs/msg/String']
    docs = []
    if not names:
        return docs
    for m in reader.messages(names):
        try:
            doc = json.loads(parse_string_message(m.data))
        except ValueError:
            continue
        if isinstance(doc, dict):
            docs.append(doc)
    return docs


def initial_state(traj: Trajectory, fit_s: float = 0.25) -> dict:
    """r₀, φ₀ and the heading (velocity angle ψ₀, and θ₀ = ψ₀ − φ₀ from the outward radial).

    The velocity comes from a quadratic fit of x(t), y(t) over the first fit_s seconds (at least
    5 samples); the recorded yaw is used only if the robot hardly moves in that window.
    """
    n = max(5, int(np.searchsorted(traj.t_s, fit_s)))
    n = min(n, traj.t_s.size)
    t = traj.t_s[:n]
    cx = np.polyfit(t, traj.x_m[:n], 2)
    cy = np.polyfit(t, traj.y_m[:n], 2)
    x0, y0 = float(np.polyval(cx, 0.0)), float(np.polyval(cy, 0.0))
    vx, vy = float(cx[1]), float(cy[1])
    speed = math.hypot(vx, vy)
    psi = math.atan2(vy, vx) if speed > 1e-4 else float(traj.yaw_rad[0])
    phi = math.atan2(y0, x0)
    theta = math.atan2(math.sin(psi - phi), math.cos(psi - phi))
    return {'r0_m': math.hypot(x0, y0), 'phi0_rad': phi, 'psi0_rad': psi, 'heading_rad': theta,
            'speed0_mps': speed, 'fit_samples': n}


def settled_time_s(traj: Trajectory, tables, rel_tol: float = 0.03, hold_s: float = 0.5) -> float:
    """First time after which the measured speed stays within rel_tol of v(r) for hold_s.

    A closed-loop run starts from rest; the geodesic it realises starts once the vehicle holds
    its programmed speed. The speed is a central difference of position over ~0.1 s.
    """
    t, x, y = traj.t_s, traj.x_m, traj.y_m
    if t.size < 10:
        return 0.0
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(0.05 / dt)))
    if 2 * k >= t.size:
        return 0.0
    tc = t[k:-k]
    speed = np.hypot(x[2 * k:] - x[:-2 * k], y[2 * k:] - y[:-2 * k]) / (t[2 * k:] - t[:-2 * k])
    r = np.hypot(x[k:-k], y[k:-k])
    inside = (r >= tables.r_min_m) & (r <= tables.r_max_m)
    v = np.full_like(r, np.nan)
    v[inside] = tables.v_mps(r[inside])
    ok = np.abs(speed - v) <= rel_tol * v
    n_hold = max(1, int(round(hold_s / dt)))
    run = 0
    for i, good in enumerate(ok):
        run = run + 1 if good else 0
        if run >= n_hold:
            first = i - n_hold + 1
            return 0.0 if first == 0 else float(tc[first])   # settled from the first sample
    return 0.0


def predict(tables, state: Mapping, t_end_s: float, n_samples: int) -> dict:
    """The predicted orbit from `state`, rotated into the measured frame."""
    from gr_membrane_model.core.orbits import predict_orbit
    try:
        res = predict_orbit(tables, state['r0_m'], heading_rad=state['heading_rad'],
                            t_end_s=t_end_s, n_samples=n_samples)
    except ValueError as exc:
        raise AnalysisError(f'prediction failed: {exc}') from None
    c, s = math.cos(state['phi0_rad']), math.sin(state['phi0_rad'])
    x = c * res.x_m - s * res.y_m
    y = s * res.x_m + c * res.y_m
    return {'t_s': np.asarray(res.t, dtype=float), 'x_m': x, 'y_m': y, 'model': res.model,
            'message': str(res.message)}


def _per_orbit(stats, t, x, y) -> dict:
    r = np.hypot(x, y)
    tp = np.asarray(stats.periapsis_times_s)
    ta = np.asarray(stats.apoapsis_times_s)
    return {'precession_rad': [float(v) for v in stats.precession_each_rad],
            'radial_period_s': [float(v) for v in np.diff(tp)] if tp.size > 1 else [],
            'periapsis_times_s': [float(v) for v in tp],
            'apoapsis_times_s': [float(v) for v in ta],
            'periapsis_r_m': [float(v) for v in np.interp(tp, t, r)] if tp.size else [],
            'apoapsis_r_m': [float(v) for v in np.interp(ta, t, r)] if ta.size else []}


def orbit_figures(t, x, y) -> dict:
    """analyze_orbit's figures plus per-orbit arrays, as plain JSON-able values."""
    from gr_membrane_model.core.orbits import analyze_orbit
    s = analyze_orbit(t, x, y)
    out = {'precession_rad_per_orbit': s.precession_rad_per_orbit,
           'semi_major_axis_m': s.semi_major_axis_m, 'eccentricity': s.eccentricity,
           'latus_rectum_m': s.latus_rectum_m, 'radial_period_s': s.radial_period_s,
           'azimuthal_period_s': s.azimuthal_period_s, 'r_min_m': s.r_min_m,
           'r_max_m': s.r_max_m, 'n_orbits': s.n_orbits, 'direction': s.direction,
           'smoothed': s.smoothed, 'per_orbit': _per_orbit(s, t, x, y)}
    return _clean(out)


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _rel(a, b):
    if a is None or b is None or b == 0:
        return None
    return abs(a - b) / abs(b)


def _r_s(tables) -> float | None:
    p = getattr(tables, 'params', {}) or {}
    for key in ('spacetime.r_s_m', 'spacetime.metric.r_s_m'):
        if isinstance(p.get(key), (int, float)):
            return float(p[key])
    return None


def analyze_bag(bag_path: str | os.PathLike, out_dir: str | os.PathLike,
                trajectory_topic: str | None = None, spacetime: str | None = None,
                skip_s: float | None = None, label: str | None = None) -> dict:
    """Analyse one bag; writes its overlay and residual figures into out_dir.

    skip_s None: start where the vehicle first holds its programmed speed (`settled_time_s`);
    a number: ignore that many seconds from the first sample.
    """
    bag_path = Path(bag_path)
    out_dir = Path(out_dir)
    with BagReader(bag_path) as reader:
        traj = read_trajectory(reader, trajectory_topic)
        docs = read_spacetime(reader)
    doc = docs[0] if docs else None
    try:
        tables, found = tables_for_document(doc, spacetime)
    except (ValueError, FileNotFoundError) as exc:
        raise AnalysisError(f'{bag_path}: {exc}') from None
    auto_skip = skip_s is None
    if auto_skip:
        skip_s = settled_time_s(traj, tables)
    if skip_s > 0:
        keep = traj.t_s >= skip_s
        if keep.sum() < 10:
            raise AnalysisError(f'{bag_path}: fewer than 10 samples after skip_s={skip_s} s')
        t0 = traj.t_s[keep][0]
        traj = Trajectory(traj.topic, traj.type, traj.t0_ns + int(round(t0 * 1e9)),
                          traj.t_s[keep] - t0, traj.x_m[keep], traj.y_m[keep],
                          traj.yaw_rad[keep])
    state = initial_state(traj)
    duration = float(traj.t_s[-1])
    n_pred = int(min(200_000, max(4000, 50 * duration)))
    pred = predict(tables, state, duration, n_pred)
    try:
        measured = orbit_figures(traj.t_s, traj.x_m, traj.y_m)
        predicted = orbit_figures(pred['t_s'], pred['x_m'], pred['y_m'])
    except ValueError as exc:
        raise AnalysisError(f'{bag_path}: orbit analysis failed: {exc}') from None
    inside = traj.t_s <= pred['t_s'][-1]
    px = np.interp(traj.t_s[inside], pred['t_s'], pred['x_m'])
    py = np.interp(traj.t_s[inside], pred['t_s'], pred['y_m'])
    dpos = np.hypot(traj.x_m[inside] - px, traj.y_m[inside] - py)
    dr = np.hypot(traj.x_m[inside], traj.y_m[inside]) - np.hypot(px, py)
    prec_err = _rel(measured['precession_rad_per_orbit'], predicted['precession_rad_per_orbit'])
    period_err = _rel(measured['radial_period_s'], predicted['radial_period_s'])
    label = label or bag_path.name
    comparison = {
        'precession_rel_error': prec_err, 'radial_period_rel_error': period_err,
        'rms_position_residual_m': float(np.sqrt(np.mean(dpos ** 2))) if dpos.size else None,
        'max_position_residual_m': float(np.max(dpos)) if dpos.size else None,
        'rms_radial_residual_m': float(np.sqrt(np.mean(dr ** 2))) if dr.size else None,
        'tolerances': TOLERANCES,
        'within_tolerances': bool(prec_err is not None and period_err is not None and
                                  prec_err <= TOLERANCES['precession_rel'] and
                                  period_err <= TOLERANCES['radial_period_rel']),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = _safe_stem(label)
    figures = _run_figures(out_dir, stem, traj, pred, inside, dpos, dr, tables.name)
    spacetime_info = {'name': tables.name, 'content_hash': tables.content_hash(),
                      'found': found, 'r_s_m': _r_s(tables),
                      'documents_in_bag': len(docs),
                      'recorded': doc}
    return _clean({'bag': str(bag_path), 'label': label, 'trajectory_topic': traj.topic,
                   'trajectory_type': traj.type, 'samples': int(traj.t_s.size),
                   'start_time_ns': traj.t0_ns, 'duration_s': duration,
                   'spacetime': spacetime_info, 'initial_state': state,
                   'skipped_s': float(skip_s), 'skip_automatic': auto_skip,
                   'prediction_model': pred['model'], 'measured': measured,
                   'predicted': predicted, 'comparison': comparison, 'figures': figures})


def _safe_stem(label: str) -> str:
    s = ''.join(c if c.isalnum() or c in '._-' else '_' for c in label).strip('._')
    return s or 'run'


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _every(n: int, limit: int = 20_000) -> slice:
    """A stride that keeps at most ~limit points of n for a figure (plotting is the slow part)."""
    return slice(None, None, max(1, n // limit))


def _run_figures(out_dir, stem, traj, pred, inside, dpos, dr, name) -> dict:
    plt = _pyplot()
    files = {}
    fig, ax = plt.subplots(figsize=(6, 6))
    sp, sm = _every(pred['x_m'].size), _every(traj.x_m.size)
    ax.plot(pred['x_m'][sp], pred['y_m'][sp], '-', lw=1.0, color='tab:orange',
            label=f'predicted geodesic ({name})')
    ax.plot(traj.x_m[sm], traj.y_m[sm], '.', ms=1.5, color='tab:blue',
            label=f'measured {traj.topic}')
    ax.plot([0], [0], 'k+')
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'{stem}: trajectory overlay')
    ax.legend(loc='upper right', fontsize=8)
    files['overlay'] = f'{stem}_overlay.png'
    fig.savefig(out_dir / files['overlay'], dpi=110, bbox_inches='tight')
    plt.close(fig)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    t = traj.t_s[inside]
    sr = _every(t.size)
    a1.plot(t[sr], dpos[sr] * 1e3, lw=0.8)
    a1.set_ylabel('|position residual| [mm]')
    a2.plot(t[sr], dr[sr] * 1e3, lw=0.8, color='tab:green')
    a2.set_ylabel('r measured − r predicted [mm]')
    a2.set_xlabel('t [s]')
    a1.set_title(f'{stem}: residuals against the predicted geodesic')
    files['residual'] = f'{stem}_residual.png'
    fig.savefig(out_dir / files['residual'], dpi=110, bbox_inches='tight')
    plt.close(fig)
    return files


def _summary_figures(out_dir: Path, runs: list[dict]) -> dict:
    plt = _pyplot()
    files = {}
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for key, marker, label in (('measured', 'o', 'measured'), ('predicted', 'x', 'predicted')):
        xs = [1.0 / r[key]['latus_rectum_m'] for r in runs if r[key]['latus_rectum_m']]
        ys = [r[key]['precession_rad_per_orbit'] for r in runs if r[key]['latus_rectum_m']]
        ax.plot(xs, ys, marker, ls='none', label=label)
    r_s = {r['spacetime']['r_s_m'] for r in runs if r['spacetime']['r_s_m']}
    xs = [1.0 / r['measured']['latus_rectum_m'] for r in runs
          if r['measured']['latus_rectum_m']]
    if len(r_s) == 1 and xs:
        grid = np.linspace(0, max(xs) * 1.1, 50)
        ax.plot(grid, 3 * math.pi * r_s.pop() * grid, 'k--', lw=0.8,
                label='3π r_s/ℓ (weak-field GR)')
    ax.set_xlabel('1/ℓ [1/m]')
    ax.set_ylabel('precession per orbit [rad]')
    ax.set_title('precession vs 1/ℓ across runs')
    ax.legend(fontsize=8)
    files['precession_vs_inv_latus'] = 'precession_vs_inv_latus.png'
    fig.savefig(out_dir / files['precession_vs_inv_latus'], dpi=110, bbox_inches='tight')
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for key, marker in (('measured', 'o'), ('predicted', 'x')):
        pts = [(r[key]['semi_major_axis_m'] ** 3, r[key]['radial_period_s'] ** 2) for r in runs
               if r[key]['radial_period_s'] and r[key]['semi_major_axis_m']]
        if pts:
            ax.plot(*zip(*pts), marker, ls='none', label=key)
    r_s = {r['spacetime']['r_s_m'] for r in runs if r['spacetime']['r_s_m']}
    a3 = [r['measured']['semi_major_axis_m'] ** 3 for r in runs
          if r['measured']['semi_major_axis_m']]
    if len(r_s) == 1 and a3:
        grid = np.linspace(0, max(a3) * 1.1, 50)
        ax.plot(grid, 4 * math.pi ** 2 * grid / (r_s.pop() / 2), 'k--', lw=0.8,
                label='Kepler T² = 4π² A³/(r_s/2)')
    ax.set_xlabel('A³ [m³]')
    ax.set_ylabel('T² [s²]')
    ax.set_title("Kepler's third law across runs")
    ax.legend(fontsize=8)
    files['kepler'] = 'kepler.png'
    fig.savefig(out_dir / files['kepler'], dpi=110, bbox_inches='tight')
    plt.close(fig)
    return files


def _fmt(v, unit='', scale=1.0, digits=4):
    if v is None:
        return '—'
    return f'{v * scale:.{digits}g}{unit}'


def _html(out_dir: Path, report: dict) -> Path:
    def img(name):
        data = base64.b64encode((out_dir / name).read_bytes()).decode()
        return f'<img src="data:image/png;base64,{data}" alt="{html.escape(name)}">'
    rows = []
    for r in report['runs']:
        m, p, c = r['measured'], r['predicted'], r['comparison']
        rows.append('<tr>' + ''.join(f'<td>{html.escape(str(x))}</td>' for x in (
            r['label'], r['spacetime']['name'], r['trajectory_topic'], m['n_orbits'],
            _fmt(m['precession_rad_per_orbit'], ' rad'),
            _fmt(p['precession_rad_per_orbit'], ' rad'),
            _fmt(c['precession_rel_error'], ' %', 100, 3), _fmt(m['radial_period_s'], ' s'),
            _fmt(p['radial_period_s'], ' s'), _fmt(c['radial_period_rel_error'], ' %', 100, 3),
            _fmt(m['semi_major_axis_m'], ' m'), _fmt(m['eccentricity']),
            _fmt(m['latus_rectum_m'], ' m'), _fmt(c['rms_position_residual_m'], ' mm', 1e3, 3),
            'yes' if c['within_tolerances'] else 'no')) + '</tr>')
    head = ''.join(f'<th>{h}</th>' for h in (
        'run', 'spacetime', 'trajectory', 'orbits', 'precession meas.', 'precession pred.',
        'Δ prec.', 'T meas.', 'T pred.', 'Δ T', 'A', 'e', 'ℓ', 'rms residual',
        'within 3 % / 1 %'))
    figs = []
    for r in report['runs']:
        figs.append(f'<h3>{html.escape(r["label"])}</h3>' +
                    ''.join(img(f) for f in r['figures'].values()))
    summary = ''.join(img(f) for f in report['figures'].values())
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>gr-analyze report</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}
table{{border-collapse:collapse;font-size:12px}}td,th{{border:1px solid #aaa;padding:3px 6px}}
img{{max-width:48%;margin:4px}}</style></head><body>
<h1>Recorded runs vs predicted geodesics</h1>
<p>{len(report['runs'])} run(s). Tolerances: precession {TOLERANCES['precession_rel']:.0%},
radial period {TOLERANCES['radial_period_rel']:.0%}. Numbers in report.json.</p>
<table><tr>{head}</tr>{''.join(rows)}</table>
<h2>Across runs</h2>{summary}
<h2>Each run</h2>{''.join(figs)}
</body></html>
"""
    path = out_dir / 'report.html'
    path.write_text(page)
    return path


def analyze_bags(bag_paths: Iterable[str | os.PathLike], out_dir: str | os.PathLike,
                 trajectory_topic: str | None = None, spacetime: str | None = None,
                 skip_s: float | None = None) -> dict:
    """Analyse every bag; write figures, `report.json` and `report.html` into out_dir.

    Returns the report: `runs` (one entry per bag with `measured`, `predicted`, per-orbit
    arrays, `comparison`), `figures` (across runs); for a single bag also `measured` and
    `predicted` at the top level. Raises AnalysisError / BagError with one-line messages.
    """
    paths = [Path(p) for p in bag_paths]
    if not paths:
        raise AnalysisError('no bag given')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels = [p.name for p in paths]
    if len(set(labels)) != len(labels):
        labels = [f'{i}_{p.name}' for i, p in enumerate(paths)]
    runs = [analyze_bag(p, out, trajectory_topic, spacetime, skip_s, label)
            for p, label in zip(paths, labels)]
    report: dict[str, Any] = {'runs': runs, 'tolerances': TOLERANCES}
    report['figures'] = _summary_figures(out, runs)
    if len(runs) == 1:
        report['measured'] = runs[0]['measured']
        report['predicted'] = runs[0]['predicted']
        report['comparison'] = runs[0]['comparison']
    tmp = out / '.report.json.tmp'
    tmp.write_text(json.dumps(report, indent=2) + '\n')
    os.replace(tmp, out / 'report.json')
    report['html'] = str(_html(out, report))
    return report


__all__ = ['AnalysisError', 'BagError', 'Trajectory', 'analyze_bag', 'analyze_bags',
           'initial_state', 'read_spacetime', 'read_trajectory']
