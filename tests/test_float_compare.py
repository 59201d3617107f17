"""The tolerance every regeneration test uses (tests/float_compare.py): it passes the last-bit
differences of another CPU's numpy kernels and fails on anything a reader would call a change."""
import re

from float_compare import assert_documents_match, mismatches
import numpy as np
import pytest

DOC = {'name': 'x', 'kind': 'schwarzschild_isotropic', 'n': 3, 'flag': True,
       'table': [0.02, 0.1, 0.2991, 1.2], 'nested': {'r_s_m': 0.02, 'label': 'a'}}


def _bumped(ulps: int) -> dict:
    doc = {**DOC, 'table': list(DOC['table']), 'nested': dict(DOC['nested'])}
    t = np.array(doc['table'])
    for _ in range(ulps):
        t = np.nextafter(t, np.inf)
    doc['table'] = t.tolist()
    return doc


def test_a_few_ulps_in_every_float_pass():
    assert_documents_match(_bumped(3), DOC)


@pytest.mark.parametrize('change, match', [
    (lambda d: d['table'].__setitem__(2, 0.2991 * (1 + 1e-9)), r'table\[2\].*relative 1e-09'),
    (lambda d: d['table'].append(1.3), r'table: 5 entries, expected 4'),
    (lambda d: d.__setitem__('name', 'y'), r"name: 'y' != 'x'"),
    (lambda d: d.__setitem__('n', 4), r'n: 4 != 3'),
    (lambda d: d.__setitem__('flag', 1), r'flag: 1 != True'),
    (lambda d: d['nested'].pop('label'), r"nested: keys differ.*only in expected \['label'\]"),
    (lambda d: d['nested'].__setitem__('r_s_m', '0.02'), r"nested.r_s_m: '0.02' is not"),
])
def test_a_real_change_fails_and_is_named(change, match):
    doc = _bumped(1)
    change(doc)
    found = mismatches(doc, DOC)
    assert len(found) == 1, found
    assert re.search(match, found[0]), found[0]
    with pytest.raises(AssertionError, match='1 differences'):
        assert_documents_match(doc, DOC)
