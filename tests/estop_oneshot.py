"""The operator's e-stop, tried many times against a moving robot (tests/test_estop_one_shot.py
with a few hundred tries, benchmarks/bench_estop.py with more).

A controller process drives on a fed state (controller_probe.StateProbe). Each try starts one
e-stop command in a new process (nodes/oneshot_forker.py: `ros2 topic pub --once -w 1`
exactly, or `gr-estop`), waits until it has exited, and counts the robot as stopped when a zero
cmd_vel stamped after the command's publish (`sent`) arrives within STOP_WAIT_S of its exit.
Then `~/reset`, and the next try starts once the robot moves again.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path

from controller_probe import NO_SETTLE_ARGS, StateProbe
from process_support import Proc, python_module, script
from ros_harness import wait_for
from std_srvs.srv import Trigger

TESTS_DIR = Path(__file__).resolve().parent
STOP_WAIT_S = 1.0        # after the command exited (gr-estop exits only once confirmed)
COMMANDS = {'gr-estop': 'estop', 'ros2 topic pub --once -w 1': 'once reliable',
            'ros2 topic pub --once -w 1 --qos-reliability best_effort': 'once best_effort'}


@dataclass
class Outcome:
    command: str
    tries: int = 0
    stopped: int = 0
    nonzero_exits: int = 0
    latencies_s: list[float] = field(default_factory=list)   # zero cmd_vel - process start

    @property
    def rate(self) -> float:
        return self.stopped / self.tries if self.tries else float('nan')

    @property
    def p50_s(self) -> float:
        lat = sorted(self.latencies_s)
        return lat[len(lat) // 2] if lat else float('nan')

    @property
    def max_s(self) -> float:
        return max(self.latencies_s, default=float('nan'))


class OneShotRig:
    """The controller process, the probe and the forker, on the test's domain."""

    def __init__(self, ros_graph, domain_id: int, log_dir: Path):
        self.graph = ros_graph
        self.probe = StateProbe(ros_graph)
        self.reset = self.probe.node.create_client(Trigger, '/gr/controller/reset')
        self.ctrl = Proc(script('gr_robot_control', 'controller') + [
            '--ros-args', '-r', '__ns:=/gr', '-p', 'spacetime:=flat', *NO_SETTLE_ARGS],
            domain_id, log_dir, 'controller')
        env = {'PYTHONPATH': os.pathsep.join([str(TESTS_DIR), os.environ.get('PYTHONPATH', '')])}
        self.forker = Proc(python_module('nodes.oneshot_forker') + ['/gr'], domain_id, log_dir,
                           'oneshot_forker', env=env, stdin_pipe=True)
        self._exits = 0
        self.graph.wait_for(self.probe.moving, 60.0, 'the controller driving')

    def _lines(self, word: str) -> list[str]:
        return [ln.split()[1] for ln in self.forker.stdout().splitlines()
                if ln.startswith(word + ' ')]

    def _reset(self) -> None:
        fut = self.reset.call_async(Trigger.Request())
        self.graph.wait_for(fut.done, 10.0, '~/reset answered')

    def try_once(self, command: str, outcome: Outcome) -> None:
        try:
            self.graph.wait_for(self.probe.moving, 3.0, 'driving before the try')
        except AssertionError:
            # a previous try's e-stop that arrived after its reset (a late repair) latched it
            self._reset()
            self.graph.wait_for(lambda: self.probe.moving() or not self.ctrl.alive(), 20.0,
                                'driving before the try')
        assert self.ctrl.alive(), self.ctrl.describe()
        n_sent = len(self._lines('sent'))
        self.forker.write_line(COMMANDS[command])
        self._exits += 1
        wait_for(lambda: len(self._lines('exit')) >= self._exits or not self.forker.alive(),
                 20.0, what=f'{command} to exit')
        code = int(self._lines('exit')[self._exits - 1])
        sent = self._lines('sent')
        outcome.tries += 1
        outcome.nonzero_exits += code != 0
        if len(sent) <= n_sent:
            return                                   # never published (no match)
        t_sent = int(sent[n_sent]) * 1e-9
        t_start = int(self._lines('start')[self._exits - 1]) * 1e-9
        try:
            self.graph.wait_for(lambda: self.probe.first_zero_after(t_sent) is not None,
                                STOP_WAIT_S, 'a zero command')
        except AssertionError:
            return                                   # still moving: the e-stop was lost
        outcome.stopped += 1
        outcome.latencies_s.append(self.probe.first_zero_after(t_sent) - t_start)
        self._reset()

    def close(self) -> list[str]:
        problems = []
        for p in (self.forker, self.ctrl):
            code = p.stop()
            if code not in (0, None):
                problems.append(p.describe())
        return problems


def run(ros_graph, domain_id: int, log_dir: Path, plan: list[str]) -> dict[str, Outcome]:
    """Run the commands of `plan` in its order (interleave them: the same conditions for each)."""
    rig = OneShotRig(ros_graph, domain_id, log_dir)
    out: dict[str, Outcome] = {}
    try:
        for command in plan:
            rig.try_once(command, out.setdefault(command, Outcome(command)))
    finally:
        problems = rig.close()
    assert not problems, '\n'.join(problems)
    return out


def interleaved(n_new: int, n_old: int) -> list[str]:
    """gr-estop n_new times, the README's old one-shot n_old times, spread evenly among them."""
    plan = []
    for i in range(n_new):
        plan.append('gr-estop')
        if n_old and (i * n_old) // n_new != ((i + 1) * n_old) // n_new:
            plan.append('ros2 topic pub --once -w 1')
    return plan
