"""Real console-script processes, started and signalled the way launch and scripts do.

- `script(pkg, exe)`: the executable `ros2 run` / launch runs (`ros_ws/install/<pkg>/lib/<pkg>/`),
  `gr_command(name)`: a gr-* command.
- `Proc`: one process in its own process group (start_new_session, as launch starts each
  node), the default SIGINT disposition restored, stdout/stderr to files, optional stdin pipe.
- `apply_pattern(proc, pattern)`: the signal patterns of a lab (issue 10), returns the
  monotonic time of the first signal; `PATTERNS` lists them. The `timeout_int` pattern is real
  GNU `timeout -s INT` (start the process with `timeout_s`), made to expire at once by the
  SIGALRM its own timer would send: it signals its child, then its whole process group.
- `bag_report(bag_dir)`: a finished bag read back by rosbags.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from ros_harness import ros_env

ROOT = Path(__file__).resolve().parents[1]
PATTERNS = ('sigint', 'sigint_twice', 'timeout_int', 'sigint_during_cleanup', 'sigterm',
            'sigint_then_sigterm')
SIGTERM_TIMEOUT_S = 5.0     # launch's default sigterm_timeout


def script(pkg: str, exe: str) -> list[str]:
    path = ROOT / 'ros_ws' / 'install' / pkg / 'lib' / pkg / exe
    assert path.is_file(), f'{path} missing: run make setup'
    return [str(path)]


def gr_command(name: str) -> list[str]:
    path = ROOT / '.bin' / name
    assert path.is_file(), f'{path} missing: run make setup'
    return [str(path)]


def _default_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Proc:
    """A command in its own process group on `domain_id`, logs in `log_dir/<name>.{out,err}`."""

    def __init__(self, cmd, domain_id: int, log_dir: Path, name: str, env: dict | None = None,
                 stdin_pipe: bool = False, timeout_s: float | None = None):
        log_dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        if timeout_s is not None:   # GNU timeout, its child's exit status passed through
            cmd = ['timeout', '--preserve-status', '-s', 'INT', f'{timeout_s:g}', *cmd]
        self.cmd = list(cmd)
        self.out_path = log_dir / f'{name}.out'
        self.err_path = log_dir / f'{name}.err'
        self._out = open(self.out_path, 'wb')
        self._err = open(self.err_path, 'wb')
        self.started_s = time.monotonic()
        self.timeout_s = timeout_s
        self.proc = subprocess.Popen(
            self.cmd, env=ros_env(domain_id, env), stdout=self._out, stderr=self._err,
            stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
            start_new_session=True, preexec_fn=_default_signals)
        self.exited_s: float | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        if self.proc.poll() is None:
            return True
        if self.exited_s is None:
            self.exited_s = time.monotonic()
        return False

    def stdout(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.out_path.read_text(errors='replace')

    def stderr(self) -> str:
        if not self._err.closed:
            self._err.flush()
        return self.err_path.read_text(errors='replace')

    def write_line(self, text: str) -> None:
        self.proc.stdin.write((text + '\n').encode())
        self.proc.stdin.flush()

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def wait_exit(self, timeout_s: float, poll_s: float = 0.005) -> int | None:
        """Poll until exit (exit time to ~5 ms); None if still running after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while self.alive():
            if time.monotonic() > deadline:
                return None
            time.sleep(poll_s)
        return self.proc.returncode

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT, SIGKILL to the group after timeout_s; closes the logs."""
        if self.proc.poll() is None:
            self.signal(signal.SIGINT)
            if self.wait_exit(timeout_s) is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        if self.proc.stdin:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        self._out.close()
        self._err.close()
        return self.proc.returncode

    def describe(self) -> str:
        return (f'{self.name} ({" ".join(self.cmd)}) exited {self.proc.poll()}\n'
                f'--- stderr ---\n{self.stderr()[-3000:]}')


def apply_pattern(proc: Proc, pattern: str) -> float:
    """Signal `proc` as `pattern` says; returns time.monotonic() of the first signal.

    Blocks until the pattern is complete (or the process exited).
    """
    first = time.monotonic()
    if pattern == 'timeout_int':
        # GNU timeout's expiry, now: on SIGALRM (its own timer's signal) it sends SIGINT to its
        # child, then to its whole process group, then SIGCONT (coreutils timeout.c cleanup())
        assert proc.timeout_s is not None, 'start the process with timeout_s'
        proc.signal(signal.SIGALRM)
        return first
    if pattern == 'sigterm':
        proc.signal(signal.SIGTERM)
        return first
    proc.signal(signal.SIGINT)
    if pattern == 'sigint_twice':
        time.sleep(0.03)            # 10-50 ms apart, like a nervous double Ctrl-C
        proc.signal(signal.SIGINT)
    elif pattern == 'sigint_during_cleanup':
        # once spinning has ended (the stop is taken within 0.1 s), keep signalling through
        # the whole cleanup, every 50 ms, until the process is gone
        time.sleep(0.15)
        while proc.alive() and time.monotonic() - first < 3.0:
            proc.signal(signal.SIGINT)
            time.sleep(0.05)
    elif pattern == 'sigint_then_sigterm':
        if proc.wait_exit(SIGTERM_TIMEOUT_S) is None:
            proc.signal(signal.SIGTERM)
    return first


def bag_report(bag_dir: Path) -> dict:
    """{'topics': {topic: count}, 'messages': [...] per topic raw, 'metadata': dict} by rosbags."""
    import yaml
    from rosbags.highlevel import AnyReader
    meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())
    counts: dict[str, int] = {}
    decoded: dict[str, list] = {}
    with AnyReader([bag_dir]) as reader:
        for conn, _t, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic.endswith('/counter'):
                decoded.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return {'topics': counts, 'decoded': decoded, 'metadata': meta}


def python_module(module: str) -> list[str]:
    return [sys.executable, '-m', module]
