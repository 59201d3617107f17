"""Declared parameter schemas: one frozen dataclass per node, fields with unit, bounds, meaning.

A schema field is made with `param(...)`; the dataclass validates itself in `__post_init__` via
`validate_fields(self)`, so every construction (defaults, `from_mapping`, `replace`) is checked::

    @dataclass(frozen=True)
    class StateConfig:
        rate_hz: float = param(100.0, 'Hz', 'output rate', min=0.0, min_open=True)

        def __post_init__(self):
            validate_fields(self)

        @classmethod
        def from_mapping(cls, mapping):
            return from_mapping(cls, mapping)

Errors read ``ValueError('rate_hz must be > 0, got -1.0')``. `markdown_table(cls)` renders the
schema for the docs. Pure Python: the rclpy side lives in `gr_common.ros.params`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

_TYPES = (bool, int, float, str)


def param(default: Any, unit: str, description: str, *, min: float | None = None,  # noqa: A002
          max: float | None = None, min_open: bool = False,  # noqa: A002
          choices: Sequence[str] | None = None, read_only: bool = False):
    """A schema field: default, unit ('' if none), what it means and what a wrong value breaks."""
    meta = {'unit': unit, 'description': description, 'min': min, 'max': max,
            'min_open': min_open, 'choices': tuple(choices) if choices else None,
            'read_only': read_only}
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default_factory=lambda: tuple(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def schema_fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if 'unit' in f.metadata]


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def defaults(cls) -> dict:
    return {f.name: _default(f) for f in schema_fields(cls)}


def _coerce(name: str, value: Any, default: Any) -> Any:
    """Value converted to the type of the default; ValueError naming the field otherwise."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f'{name} must be true or false, got {value!r}')
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{name} must be a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f'{name} must be finite, got {value!r}')
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ValueError(f'{name} must be an integer, got {value!r}')
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f'{name} must be a string, got {value!r}')
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f'{name} must be a list, got {value!r}')
        return tuple(float(v) for v in value)
    return value


def validate_fields(obj) -> None:
    """Check every schema field of a dataclass instance against its bounds and choices."""
    for f in schema_fields(type(obj)):
        value = _coerce(f.name, getattr(obj, f.name), _default(f))
        object.__setattr__(obj, f.name, value)
        m = f.metadata
        if m['choices'] and value not in m['choices']:
            raise ValueError(f'{f.name} must be one of {"|".join(m["choices"])}, got {value!r}')
        if m['min'] is not None:
            if m['min_open'] and not value > m['min']:
                raise ValueError(f'{f.name} must be > {m["min"]}, got {value!r}')
            if not m['min_open'] and not value >= m['min']:
                raise ValueError(f'{f.name} must be >= {m["min"]}, got {value!r}')
        if m['max'] is not None and not value <= m['max']:
            raise ValueError(f'{f.name} must be <= {m["max"]}, got {value!r}')


def from_mapping(cls, mapping: Mapping[str, Any], strict: bool = True):
    """Build a schema instance from a (possibly partial) mapping; unknown keys are an error."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - names)
    if strict and unknown:
        raise ValueError(f'{unknown[0]} is not a parameter of {cls.__name__} '
                         f'(known: {", ".join(sorted(names))})')
    return cls(**{k: v for k, v in mapping.items() if k in names})


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        return f"'{v}'" if v else "''"
    if isinstance(v, tuple):
        return '[' + ', '.join(_fmt(x) for x in v) + ']'
    return repr(v)


def md_cell(text) -> str:
    """Text safe inside a Markdown table cell: a bare '|' would start a new column."""
    return str(text).replace('\\|', '|').replace('|', '\\|')


def markdown_table(cls) -> str:
    """The schema as a Markdown table: name, default, unit, bounds, meaning."""
    lines = ['| parameter | default | unit | allowed | meaning |', '|---|---|---|---|---|']
    for f in schema_fields(cls):
        m = f.metadata
        allowed = []
        if m['choices']:
            allowed.append(' | '.join(m['choices']))
        if m['min'] is not None:
            allowed.append(f'{">" if m["min_open"] else "≥"} {m["min"]}')
        if m['max'] is not None:
            allowed.append(f'≤ {m["max"]}')
        lines.append(f'| `{f.name}` | `{md_cell(_fmt(_default(f)))}` | {m["unit"] or "–"} | '
                     f'{md_cell(", ".join(allowed) or "–")} | {md_cell(m["description"])} |')
    return '\n'.join(lines)
