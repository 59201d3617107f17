"""`make test`: the suite in two phases, so it stays well under 10 minutes on CI's 2 cores.

    python tools/run_tests.py [pytest arguments ...]        (make test PYTEST_ARGS='...')

1. every test not marked `serial`, on TEST_JOBS pytest-xdist workers (default 2; whole files per
   worker, `--dist loadfile`, so a module's fixtures stay in one process): unit tests, physics,
   lockstep sims and anything whose result does not depend on the machine's load;
2. the `serial` tests (conftest.SERIAL_FILES: timing-bound multi-process tests, lint) alone.

Both phases run even if the first fails; the exit code is the first failure's. A phase that
selects nothing (PYTEST_ARGS naming one file) is not a failure. TEST_JOBS=1: one plain pytest
run of everything, in collection order, as before.
"""
from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys
import time

ROOT = Path(__file__).resolve().parents[1]
NO_TESTS = 5   # pytest's exit code when nothing was selected


def _run(args: list[str]) -> int:
    print('+ pytest ' + ' '.join(args), flush=True)
    t0 = time.monotonic()
    code = subprocess.call([sys.executable, '-m', 'pytest', *args], cwd=ROOT)
    print(f'(pytest exit {code} after {time.monotonic() - t0:.0f} s)', flush=True)
    return 0 if code == NO_TESTS else code


def main(argv: list[str]) -> int:
    raw = os.environ.get('TEST_JOBS', '2') or '2'
    try:
        jobs = int(raw)
    except ValueError:
        print(f'run_tests: TEST_JOBS must be an integer, got {raw!r}', file=sys.stderr)
        return 2
    if jobs <= 1:
        return _run(argv)
    t0 = time.monotonic()
    first = _run(['-n', str(jobs), '--dist', 'loadfile', '-m', 'not serial',
                  '--ignore=tests/test_lint.py', *argv])
    second = _run(['-m', 'serial', *argv])
    print(f'make test: both phases in {time.monotonic() - t0:.0f} s', flush=True)
    return first or second


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
