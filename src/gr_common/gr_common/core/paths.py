"""Where configuration files live: resolve `schwarzschild_isotropic` to its YAML file.

Search order for a bare name of kind ``spacetimes``, ``membranes``, ``robots`` or ``truth``
(the simulated world's mismatch, docs/truth.md):
1. ``$GR_CONFIG_DIR/<kind>/<name>.yaml``
2. the repository's ``config/<kind>/`` (source checkout, colcon ``--symlink-install``)
3. ``<prefix>/share/gr_common/config/<kind>/`` for each prefix on ``AMENT_PREFIX_PATH``
   (an installed workspace or a system install).
A value that names an existing file is used as it is.
"""
from __future__ import annotations

import os
from pathlib import Path

KINDS = ('spacetimes', 'membranes', 'robots', 'dds', 'foxglove', 'truth')


def _repo_config() -> Path | None:
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / 'config' / 'spacetimes').is_dir() and (parent / 'src').is_dir():
            return parent / 'config'
    return None


def config_dirs() -> list[Path]:
    """Every config directory searched, in order."""
    dirs = []
    if os.environ.get('GR_CONFIG_DIR'):
        dirs.append(Path(os.environ['GR_CONFIG_DIR']))
    repo = _repo_config()
    if repo is not None:
        dirs.append(repo)
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        d = Path(prefix) / 'share' / 'gr_common' / 'config'
        if d.is_dir():
            dirs.append(d)
    return dirs


def resolve_config(kind: str, name_or_path: str | os.PathLike) -> Path:
    """Path of a config file from its path or bare name; FileNotFoundError lists the search."""
    if kind not in KINDS:
        raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
    candidate = Path(name_or_path)
    if candidate.is_file():
        return candidate
    name = candidate.name if candidate.suffix in ('.yaml', '.yml') else f'{candidate.name}.yaml'
    searched = []
    for d in config_dirs():
        p = d / kind / name
        searched.append(str(p))
        if p.is_file():
            return p
    what = kind[:-1] if kind.endswith('s') else kind
    raise FileNotFoundError(f'no {what} file {str(name_or_path)!r}; looked in: '
                            + ', '.join(searched or ['(no config directory found)']))


def available(kind: str) -> list[str]:
    """Bare names of every config file of a kind."""
    names = set()
    for d in config_dirs():
        names.update(p.stem for p in (d / kind).glob('*.yaml'))
    return sorted(names)
