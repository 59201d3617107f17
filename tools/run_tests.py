"""`make test`: the suite in three phases, so it stays well under 10 minutes on CI's 2 cores.

    python tools/run_tests.py [pytest arguments ...]        (make test PYTEST_ARGS='...')

1. every test not marked `serial`, on TEST_JOBS pytest-xdist workers (default 2; whole files per
   worker, `--dist loadfile`, so a module's fixtures stay in one process): unit tests, physics,
   lockstep sims and anything whose result does not depend on the machine's load;
2. portability: the ROS-free package tests (src/*/test, `--ros-free`) again, with numpy's
   AVX-512 kernels switched off (NPY_DISABLE_CPU_FEATURES=PORTABLE_DISPATCH), so a float
   compared bit for bit across kernels fails here and not on the next machine's CPU
   (docs/testing.md, "Floats"). Only in a whole run (no PYTEST_ARGS), and only on a CPU with
   AVX-512: without it both dispatch settings take the same kernels, and the phase would repeat
   the first one's work (it says so and is skipped); `make test-portability` runs it anyway;
3. the `serial` tests (conftest.SERIAL_FILES: timing-bound multi-process tests, lint) alone.

Tests marked `accuracy` (the reach-map sweeps, the calibration runs, the budget against the
closed loop: minutes of lockstep simulation whose results do not depend on the load) are not in
`make test`; `python tools/run_tests.py --accuracy` (`make test-accuracy`) runs them on the same
workers, and CI (.ci/run) runs both.

Every phase runs even if an earlier one fails (not after an interrupt); the exit code is the
first failure's. A phase that selects nothing (PYTEST_ARGS naming one file) is not a failure;
all selecting nothing is pytest's 5. TEST_JOBS=1, or PYTEST_ARGS with a marker expression (`-m`) or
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
# numpy's names for the AVX-512 dispatch targets (numpy 2.4: X86_V4 and the two AVX512 groups)
PORTABLE_DISPATCH = 'X86_V4 AVX512_ICL AVX512_SPR'
PACKAGE_TESTS = sorted(str(p.relative_to(ROOT)) for p in (ROOT / 'src').glob('*/test'))


def _run(args: list[str], env: dict | None = None) -> int:
    print('+ ' + ''.join(f'{k}="{v}" ' for k, v in (env or {}).items()) + 'pytest '
          + ' '.join(args), flush=True)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, '-m', 'pytest', *args], cwd=ROOT,
                            env={**os.environ, **(env or {})})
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


def portability(jobs: int, argv: list[str]) -> int:
    """The ROS-free package tests under the other numpy dispatch (phase 2)."""
    return _run(['-n', str(jobs), '--dist', 'loadfile', '-m', 'not serial and not accuracy',
                 '--ros-free',
                 *PACKAGE_TESTS, *argv],
                env={'NPY_DISABLE_CPU_FEATURES': PORTABLE_DISPATCH})


def has_avx512() -> bool:
    """Whether numpy dispatches AVX-512 kernels on this CPU (so that PORTABLE_DISPATCH changes
    which kernels run)."""
    out = subprocess.run([sys.executable, '-c',
                          'from numpy._core._multiarray_umath import __cpu_features__ as f; '
                          f'print(any(f.get(k) for k in {PORTABLE_DISPATCH.split()!r}))'],
                         capture_output=True, text=True, timeout=60)
    return out.stdout.strip() != 'False'     # unknown: run the phase


def _jobs() -> int | None:
    raw = os.environ.get('TEST_JOBS', '2') or '2'
    try:
        return int(raw)
    except ValueError:
        print(f'run_tests: TEST_JOBS must be an integer, got {raw!r}', file=sys.stderr)
        return None


def main(argv: list[str]) -> int:
    jobs = _jobs()
    if jobs is None:
        return 2
    if argv[:1] == ['--portability']:
        return portability(max(jobs, 1), argv[1:])
    if argv[:1] == ['--accuracy']:
        return _run((['-n', str(jobs), '--dist', 'loadfile'] if jobs > 1 else [])
                    + ['-m', 'accuracy', *argv[1:]])
    if jobs <= 1 or _own_selection(argv):
        return _run(argv)
    t0 = time.monotonic()
    codes = [_run(['-n', str(jobs), '--dist', 'loadfile', '-m', 'not serial and not accuracy',
                   '--ignore=tests/test_lint.py', *argv])]
    if codes[-1] == INTERRUPTED:
        return INTERRUPTED
    if not argv and has_avx512():
        codes.append(portability(jobs, argv))
        if codes[-1] == INTERRUPTED:
            return INTERRUPTED
    elif not argv:
        print('(portability phase skipped: this CPU has no AVX-512, so NPY_DISABLE_CPU_FEATURES='
              f'"{PORTABLE_DISPATCH}" changes no kernel; make test-portability runs it anyway)',
              flush=True)
    codes.append(_run(['-m', 'serial and not accuracy', *argv]))
    print(f'make test: {len(codes)} phases in {time.monotonic() - t0:.0f} s', flush=True)
    if all(c == NO_TESTS for c in codes):
        return NO_TESTS
    return next((c for c in codes if c not in (0, NO_TESTS)), 0)


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
