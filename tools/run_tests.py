"""`make test`: the suite in two phases, so it stays well under 10 minutes on CI's 2 cores.

    python tools/run_tests.py [pytest arguments ...]        (make test PYTEST_ARGS='...')

1. every test not marked `serial`, on TEST_JOBS pytest-xdist workers (default 2; whole files per
   worker, `--dist loadfile`, so a module's fixtures stay in one process): unit tests, physics,
   lockstep sims and anything whose result does not depend on the machine's load;
2. the `serial` tests (conftest.SERIAL_FILES: timing-bound multi-process tests, lint) alone.

Both phases run even if the first fails (not after an interrupt); the exit code is the first
failure's. A phase that selects nothing (PYTEST_ARGS naming one file) is not a failure; both
selecting nothing is pytest's 5. TEST_JOBS=1, or PYTEST_ARGS with a marker expression (`-m`) or
a worker count (`-n`) of their own: one plain pytest run with those arguments.
Ctrl-C reaches pytest (same process group), which tears its tests down; this script waits.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

ROOT = Path(__file__).resolve().parents[1]
NO_TESTS = 5       # pytest's exit code when nothing was selected
INTERRUPTED = 2    # pytest's exit code after Ctrl-C


def _run(args: list[str]) -> int:
    print('+ pytest ' + ' '.join(args), flush=True)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, '-m', 'pytest', *args], cwd=ROOT)
    # the terminal's Ctrl-C goes to pytest too: let it tear its tests down (node processes,
    # Foxglove children, domain leases) instead of being killed by our own KeyboardInterrupt
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        code = proc.wait()
    finally:
        signal.signal(signal.SIGINT, old)
    print(f'(pytest exit {code} after {time.monotonic() - t0:.0f} s)', flush=True)
    return code


def _own_selection(argv: list[str]) -> bool:
    return any(a.startswith(('-m', '-n', '--numprocesses')) for a in argv)


def main(argv: list[str]) -> int:
    raw = os.environ.get('TEST_JOBS', '2') or '2'
    try:
        jobs = int(raw)
    except ValueError:
        print(f'run_tests: TEST_JOBS must be an integer, got {raw!r}', file=sys.stderr)
        return 2
    if jobs <= 1 or _own_selection(argv):
        return _run(argv)
    t0 = time.monotonic()
    first = _run(['-n', str(jobs), '--dist', 'loadfile', '-m', 'not serial',
                  '--ignore=tests/test_lint.py', *argv])
    if first == INTERRUPTED:
        return first
    second = _run(['-m', 'serial', *argv])
    print(f'make test: both phases in {time.monotonic() - t0:.0f} s', flush=True)
    if first == NO_TESTS and second == NO_TESTS:
        return NO_TESTS
    return next((c for c in (first, second) if c not in (0, NO_TESTS)), 0)


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
