"""flake8 with ament_flake8's settings (.flake8) over every Python file, as ament_lint does.

flake8 is CPU-bound (~20 s on two cores) and most other tests wait on DDS, processes and wall
clocks, so it starts when this module is collected, at the lowest CPU priority (nice 19: a test
that needs the CPU gets it first), and the test collects its result. A session that does not run
the test kills it at exit.
"""
import atexit
import os
from pathlib import Path
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parents[1]
PATHS = ('src', 'tests', 'benchmarks', 'tools')


def _start_flake8() -> tuple[subprocess.Popen, object]:
    out = tempfile.TemporaryFile()
    proc = subprocess.Popen([sys.executable, '-m', 'flake8', *PATHS], cwd=ROOT, stdout=out,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            preexec_fn=lambda: os.nice(19))
    atexit.register(lambda: proc.poll() is None and proc.kill())
    return proc, out


FLAKE8, FLAKE8_OUT = _start_flake8()


def test_flake8_reports_nothing():
    code = FLAKE8.wait(timeout=300)
    FLAKE8_OUT.seek(0)
    out = FLAKE8_OUT.read().decode(errors='replace')
    assert code == 0, out[-7000:]
