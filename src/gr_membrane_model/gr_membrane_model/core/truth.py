"""The simulated truth: how the robot and the membrane differ from the files the graph reads.

A lab's robot is never its files. A truth file says by how much the simulated world (the plant,
`gr-vehicle-emulator`, the NatNet emulator) differs, while the controller, the tilt filter and
the state estimate keep believing the robot, membrane and IMU files::

    truth:
      wheel_radius_scale: [1.008, 0.995]   # left, right: true radius / the robot file's
      wheel_separation_scale: 1.02         # true / robot file's
      k_coefficient_scale: 0.93            # true C / the membrane file's
      membrane_depth_scale: 1.04           # true z(r) / the membrane file's
      imu_mount_rpy_rad: [0.01, -0.008, 0.0]
      mocap_latency_s: 0.004               # a pose shows the truth this long before its stamp
      motor_time_constant_scale: 1.3

Every key is optional (absent: as the files say); the same mapping may also sit under
`/**: ros__parameters: truth:`. Unknown keys and out-of-range values are errors that name the
key and the value (a typo must not silently leave the perfect twin in place).

What each one does to the simulated world:
- wheel radii and separation: a command (v, ω) is turned into wheel speeds with the robot
  file's geometry (as the firmware or a diff-drive driver does) and the wheels move the robot
  with the true one: v_l,r = s_l,r (v ∓ ω b/2), v' = (v_l + v_r)/2, ω' = (v_r − v_l)/(s_b b).
  A wheel-speed command (the vehicle's own loop) moves it by the true radii and track.
- C and the depth: the true membrane is z' = s_d z with C' = s_C C, so its own turning is
  k_mem' = s_C s_d k_mem, and its slope (which the tilt estimate reads) is s_d times the file's.
- the IMU mount: the IMU's axes sit rotated by these roll, pitch, yaw in base_link.
- mocap latency: a pose stamped t shows the robot at t − mocap_latency_s (a delay nothing
  models, unlike the plant's `mocap_latency_s` parameter, which stamps at capture).
- the motor lag: the true first-order time constant is s_τ times the robot file's.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
import math
from pathlib import Path
from typing import Any, Mapping

from gr_common.core.paths import resolve_config
import numpy as np
import yaml

from .imu_model import mount_rotation
from .membrane_profile import MembraneProfile


class TruthFileError(ValueError):
    """A truth file is malformed; the message names the key and value."""


_SCALE_RANGE = (0.5, 2.0)     # a factor outside this is a typo, not a tolerance


@dataclass(frozen=True)
class Truth:
    """Mismatch of the simulated world against the files (all 1 / 0: the perfect twin)."""

    wheel_radius_scale: tuple[float, float] = (1.0, 1.0)
    wheel_separation_scale: float = 1.0
    k_coefficient_scale: float = 1.0
    membrane_depth_scale: float = 1.0
    imu_mount_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mocap_latency_s: float = 0.0
    motor_time_constant_scale: float = 1.0
    source: str = field(default='', compare=False)

    def __post_init__(self):
        src = f'{self.source}: ' if self.source else ''
        for key in ('wheel_separation_scale', 'k_coefficient_scale', 'membrane_depth_scale',
                    'motor_time_constant_scale'):
            _check_scale(src, key, getattr(self, key))
        radii = _seq(src, 'wheel_radius_scale', self.wheel_radius_scale, 2)
        for v in radii:
            _check_scale(src, 'wheel_radius_scale', v, radii)
        mount = _seq(src, 'imu_mount_rpy_rad', self.imu_mount_rpy_rad, 3)
        for v in mount:
            if not abs(v) <= 0.5:
                raise TruthFileError(f'{src}truth.imu_mount_rpy_rad must be 3 angles within '
                                     f'±0.5 rad, got {list(self.imu_mount_rpy_rad)!r}')
        lat = self.mocap_latency_s
        if not (isinstance(lat, (int, float)) and 0.0 <= lat <= 0.5):
            raise TruthFileError(f'{src}truth.mocap_latency_s must be in [0, 0.5] s, '
                                 f'got {lat!r}')
        object.__setattr__(self, 'wheel_radius_scale', radii)
        object.__setattr__(self, 'imu_mount_rpy_rad', mount)

    @property
    def is_nominal(self) -> bool:
        return self == Truth()

    def as_dict(self) -> dict:
        """The seven keys (the file's format; summary.json records this)."""
        d = asdict(self)
        d.pop('source')
        d['wheel_radius_scale'] = list(self.wheel_radius_scale)
        d['imu_mount_rpy_rad'] = list(self.imu_mount_rpy_rad)
        return d

    # --- what the truth does -----------------------------------------------------------------
    def true_twist(self, v_mps: float, omega_radps: float,
                   believed_separation_m: float) -> tuple[float, float]:
        """The (v, ω) the wheels produce for a commanded (v, ω) converted to wheel speeds with
        the believed separation."""
        sl, sr = self.wheel_radius_scale
        half = 0.5 * omega_radps * believed_separation_m
        vl, vr = sl * (v_mps - half), sr * (v_mps + half)
        return (0.5 * (vl + vr),
                (vr - vl) / (self.wheel_separation_scale * believed_separation_m))

    def imu_mount_matrix(self) -> np.ndarray | None:
        """R_mount of the true IMU axes in base_link (imu_model.mount_rotation), None if 0."""
        if not any(self.imu_mount_rpy_rad):
            return None
        return mount_rotation(self.imu_mount_rpy_rad)

    def true_membrane(self, membrane: MembraneProfile) -> MembraneProfile:
        """The membrane as it really is: depth × membrane_depth_scale, C × k_coefficient_scale
        (the file's own object when both are 1)."""
        if self.membrane_depth_scale == 1.0 and self.k_coefficient_scale == 1.0:
            return membrane
        z = np.asarray(membrane.z_table_m, dtype=float)
        return replace(membrane, name=f'{membrane.name} (truth)',
                       z_table_m=z * self.membrane_depth_scale,
                       k_coefficient=membrane.k_coefficient * self.k_coefficient_scale)


def _check_scale(src: str, key: str, v: Any, shown: Any = None) -> None:
    lo, hi = _SCALE_RANGE
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and lo <= v <= hi):
        raise TruthFileError(f'{src}truth.{key} must be a factor in [{lo}, {hi}], '
                             f'got {shown if shown is not None else v!r}')


def _seq(src: str, key: str, value: Any, n: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, '__len__') or len(value) != n \
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in value):
        raise TruthFileError(f'{src}truth.{key} must be a list of {n} finite numbers, '
                             f'got {value!r}')
    return tuple(float(v) for v in value)


NOMINAL = Truth()
KEYS = tuple(k for k in Truth.__dataclass_fields__ if k != 'source')


def truth_from_mapping(mapping: Mapping[str, Any] | None, source: str = '') -> Truth:
    """A Truth from the `truth:` mapping (None or empty: nominal); unknown keys are errors."""
    src = f'{source}: ' if source else ''
    if mapping is None:
        return Truth(source=source)
    if not isinstance(mapping, Mapping):
        raise TruthFileError(f'{src}truth must be a mapping, got {mapping!r:.60}')
    unknown = sorted(set(mapping) - set(KEYS))
    if unknown:
        raise TruthFileError(f'{src}unknown key truth.{unknown[0]} (known: '
                             f'{", ".join(KEYS)})')
    return Truth(**dict(mapping), source=source)


def load_truth(path: str | Path | None) -> Truth:
    """Load a truth file (None or '': the perfect twin); TruthFileError names the problem."""
    if path is None or str(path) == '':
        return NOMINAL
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise TruthFileError(f'{path}: cannot read ({exc.strerror})') from None
    except yaml.YAMLError as exc:
        raise TruthFileError(f'{path}: not valid YAML ({exc})') from None
    if isinstance(doc, Mapping) and 'truth' not in doc and len(doc) == 1:
        inner = next(iter(doc.values()))        # /**: ros__parameters: truth:
        if isinstance(inner, Mapping) and isinstance(inner.get('ros__parameters'), Mapping):
            doc = inner['ros__parameters']
    if not isinstance(doc, Mapping) or 'truth' not in doc:
        raise TruthFileError(f'{path}: expected a top-level `truth:` mapping')
    return truth_from_mapping(doc['truth'] or {}, str(path))


def load_truth_named(name_or_path: str | Path | None) -> Truth:
    """A truth file by path or by bare name in config/truth/ (gr_common.core.paths; None or
    '': the perfect twin); TruthFileError names the problem, a missing file included."""
    if name_or_path is None or str(name_or_path) == '':
        return NOMINAL
    try:
        path = resolve_config('truth', name_or_path)
    except FileNotFoundError as exc:
        raise TruthFileError(str(exc)) from None
    return load_truth(path)


def dump_truth(truth: Truth) -> str:
    return yaml.safe_dump({'truth': truth.as_dict()}, sort_keys=False)
