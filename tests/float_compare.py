"""Comparing documents whose floats were computed at run time (docs/testing.md, "Floats").

numpy picks its SIMD kernels by the CPU at run time (AVX-512 or not), so the last bits of a
vectorised result can differ between two machines, or between this run and a file another
machine wrote. A test therefore compares such floats with a stated tolerance and everything
else (names, kinds, strings, the length of every table, booleans, integers) exactly.
"""
from __future__ import annotations

from collections.abc import Mapping
import math

# 1e-12 relative is about 4500 ULPs of a double: far above a kernel's last-bit noise (1-2 ULPs
# an operation, a few hundred through a chain of them), far below any change worth seeing in a
# table (its own interpolation bound, spacetime.table_rtol, is 1e-9)
RTOL = 1e-12


def _is_float(x) -> bool:
    return isinstance(x, float) or type(x).__name__ in ('float64', 'float32')


def mismatches(actual, expected, *, rtol: float = RTOL, atol: float = 0.0,
               where: str = '') -> list[str]:
    """Every place where `actual` differs from `expected`: floats beyond rtol·|expected| + atol,
    anything else not equal (a key, a length, a type, a string, a bool, an int)."""
    if isinstance(expected, Mapping):
        if not isinstance(actual, Mapping):
            return [f'{where or "document"}: a mapping was expected, got {type(actual).__name__}']
        out = []
        if set(actual) != set(expected):
            out.append(f'{where or "document"}: keys differ: only in actual '
                       f'{sorted(map(str, set(actual) - set(expected)))}, only in expected '
                       f'{sorted(map(str, set(expected) - set(actual)))}')
        for key in expected:
            if key in actual:
                out += mismatches(actual[key], expected[key], rtol=rtol, atol=atol,
                                  where=f'{where}.{key}' if where else str(key))
        return out
    if isinstance(expected, (list, tuple)) or hasattr(expected, 'tolist'):
        expected = list(expected.tolist() if hasattr(expected, 'tolist') else expected)
        if not (isinstance(actual, (list, tuple)) or hasattr(actual, 'tolist')):
            return [f'{where}: a sequence was expected, got {type(actual).__name__}']
        actual = list(actual.tolist() if hasattr(actual, 'tolist') else actual)
        if len(actual) != len(expected):
            return [f'{where}: {len(actual)} entries, expected {len(expected)}']
        out = []
        for i, (a, e) in enumerate(zip(actual, expected)):
            out += mismatches(a, e, rtol=rtol, atol=atol, where=f'{where}[{i}]')
        return out
    if _is_float(expected) or _is_float(actual):
        if isinstance(actual, bool) or isinstance(expected, bool) or \
                not isinstance(actual, (int, float)) and not _is_float(actual):
            return [f'{where}: {actual!r} is not the number {expected!r}']
        a, e = float(actual), float(expected)
        if math.isnan(a) and math.isnan(e) or a == e:
            return []
        if not abs(a - e) <= rtol * abs(e) + atol:
            return [f'{where}: {a!r} differs from {e!r} by {abs(a - e):.3g} '
                    f'(relative {abs(a - e) / abs(e) if e else math.inf:.3g} > {rtol:g})']
        return []
    if type(actual) is not type(expected) or actual != expected:
        return [f'{where}: {actual!r} != {expected!r}']
    return []


def assert_documents_match(actual, expected, *, rtol: float = RTOL, atol: float = 0.0) -> None:
    """Fail with every difference listed (the first 20) if `mismatches` finds any."""
    found = mismatches(actual, expected, rtol=rtol, atol=atol)
    assert not found, f'{len(found)} differences:\n' + '\n'.join(found[:20])
