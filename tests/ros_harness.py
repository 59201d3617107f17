"""Test helpers for real ROS 2 graphs on loopback DDS.

- `DomainLease`: a ROS_DOMAIN_ID no other test process on this machine holds (flock-based), so
  concurrent pytest runs never see each other's nodes.
- `InProcessGraph`: an rclpy context on that domain with an executor spinning in a thread; add
  node objects, wait for predicates, shut down cleanly.
- `NodeProcess`: a node in its own process (`python -m module --ros-args ...`), stdout/stderr to
  files, SIGINT on stop, exit code checked.
- `wait_for`: poll a predicate until it holds or a timeout passes.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Callable, Iterable, Sequence

LOCK_DIR = Path(tempfile.gettempdir()) / 'gr_robot_ros_domains'
# Fast DDS maps domains above 232 to invalid ports; 0 is everyone's default, so avoid it.
# 100-109: the domains engineers run manual graphs on today; a test landing there met them.
DOMAIN_RANGE = [d for d in range(1, 232) if not 100 <= d < 110]
CLEAN_EXIT_CODES = (0, -signal.SIGINT, 130)


class DomainLease:
    """Hold an exclusive ROS_DOMAIN_ID for as long as this object lives."""

    def __init__(self, start: int | None = None):
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        ids = list(DOMAIN_RANGE)
        # Start at a per-process offset so parallel processes rarely contend for one lock.
        offset = (start if start is not None else os.getpid()) % len(ids)
        for domain_id in ids[offset:] + ids[:offset]:
            fd = os.open(LOCK_DIR / f'{domain_id}.lock', os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self.domain_id = domain_id
            self._fd = fd
            return
        raise RuntimeError(f'no free ROS_DOMAIN_ID in {DOMAIN_RANGE}')

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def ros_env(domain_id: int, extra: dict | None = None) -> dict:
    """The environment for a node process: this one's, on `domain_id`, loopback only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.pop('ROS_STATIC_PEERS', None)
    if extra:
        env.update({k: str(v) for k, v in extra.items()})
    return env


def wait_for(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.01,
             what: str = 'condition') -> None:
    """Return once predicate() is true; raise AssertionError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s:.1f} s waiting for {what}')
        time.sleep(interval_s)


class InProcessGraph:
    """Nodes in this process on their own context and domain, spun by a background executor."""

    def __init__(self, domain_id: int, multithreaded: bool = False):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        executor_cls = MultiThreadedExecutor if multithreaded else SingleThreadedExecutor
        self.executor = executor_cls(context=self.context)
        self.nodes = []
        self.errors: list[BaseException] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='graph-spin', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # a callback raised: the test must fail
                self.errors.append(exc)
                if len(self.errors) > 100:
                    return

    def create_node(self, name: str, **kwargs):
        import rclpy
        node = rclpy.create_node(name, context=self.context, **kwargs)
        self.add_node(node)
        return node

    def add_node(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float,
                 what: str = 'condition') -> None:
        wait_for(lambda: bool(self.errors) or predicate(), timeout_s, what=what)
        self.raise_errors()

    def raise_errors(self) -> None:
        if self.errors:
            raise AssertionError(f'a callback raised: {self.errors[0]!r}') from self.errors[0]

    def shutdown(self) -> None:
        import rclpy
        self._stop.set()
        self._thread.join(timeout=5.0)
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=self.context)


class NodeProcess:
    """One node (or any Python module) in its own process on a given domain."""

    def __init__(self, module: str, domain_id: int, log_dir: Path,
                 args: Sequence[str] = (), ros_args: Sequence[str] = (),
                 env: dict | None = None, name: str | None = None):
        self.module = module
        self.name = name or module.rsplit('.', 1)[-1]
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f'{self.name}.out'
        self.stderr_path = log_dir / f'{self.name}.err'
        cmd = [sys.executable, '-m', module, *args]
        if ros_args:
            cmd += ['--ros-args', *ros_args]
        self.cmd = cmd
        self._stdout = open(self.stdout_path, 'wb')
        self._stderr = open(self.stderr_path, 'wb')
        self.proc = subprocess.Popen(cmd, env=ros_env(domain_id, env), stdout=self._stdout,
                                     stderr=self._stderr, stdin=subprocess.DEVNULL,
                                     start_new_session=True)
        self.killed_on_purpose = False

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stdout(self) -> str:
        if not self._stdout.closed:
            self._stdout.flush()
        return self.stdout_path.read_text(errors='replace')

    def stderr(self) -> str:
        if not self._stderr.closed:
            self._stderr.flush()
        return self.stderr_path.read_text(errors='replace')

    def send_signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def kill(self) -> None:
        """SIGKILL, as a crash would: the process gets no chance to clean up."""
        self.killed_on_purpose = True
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT (like Ctrl-C), then SIGKILL after timeout_s; returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        self._stdout.close()
        self._stderr.close()
        return self.proc.returncode

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout=timeout_s)

    def describe(self) -> str:
        return (f'{self.name} ({" ".join(self.cmd)}) exited {self.returncode}\n'
                f'--- stderr ---\n{self.stderr()[-4000:]}')


def stop_all(processes: Iterable[NodeProcess]) -> list[str]:
    """Stop every process; describe each one that crashed.

    Crashed: exited by itself with a non-zero code, or did not exit cleanly on SIGINT. A process
    the test SIGKILLed on purpose (`kill()`) is not a crash.
    """
    problems = []
    for p in processes:
        code = p.stop()
        if not p.killed_on_purpose and code not in CLEAN_EXIT_CODES:
            problems.append(p.describe())
    return problems
