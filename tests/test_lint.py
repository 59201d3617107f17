"""flake8 with ament_flake8's settings (.flake8) over every Python file, as ament_lint does."""
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_flake8_reports_nothing():
    out = subprocess.run([sys.executable, '-m', 'flake8', 'src', 'tests', 'benchmarks', 'tools'],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-5000:] + out.stderr[-2000:]
