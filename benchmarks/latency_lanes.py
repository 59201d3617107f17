"""Two copies of a control graph measured in turns, seconds apart: a paired latency design.

This machine's speed drifts by ±25 % over tens of seconds, and a graph's pose→cmd latency with
it. Runs of one condition after another (even ABBA) then differ by more than the 10 % a goal asks
to resolve: two runs of the *same* graph, 6 pairs of 12 s, differed by 6-7 % in p50 and p99.
Here both graphs run at once, each in its own ROS domain with its own pose source and cmd_vel
tap, and the pose stream goes to one graph at a time, alternating every `segment_s`. The graph
that gets no poses idles (its processes sleep), so each condition is measured alone, and the
two conditions see the same machine within seconds of each other.

A lane's first `settle_s` after it resumes is not measured (the controller comes back from its
stale-state mode on the first estimates).

The two lanes are not quite equal. In two A/A runs of the three-process graph (no server in
either lane), the second lane's p99 came out 13-14 % lower, with the cause not found. So a
caller counterbalances: half the time with the two conditions' lanes swapped (bench_foxglove).
"""
from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_control  # noqa: E402
import benchlib  # noqa: E402


class _GatedEmulator:
    """A NatNetEmulator that streams only while `active` (NatNetFlips' frames)."""

    @staticmethod
    def make(**kwargs):
        from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator

        class Gated(NatNetEmulator):
            active = False

            def _stream_one(self):
                if self.active:
                    super()._stream_one()
        return Gated(**kwargs)


class NatNetFlips:
    """Motive's side of the hardware graph: NatNet 4.1 at 240 Hz on 127.0.0.1 (the emulator,
    unicast) of the body at x = 0.3 m, θ flipping every `flip_every_s`; a flip's time is taken
    as its first frame is encoded, just before the sendto. A flip still unanswered at the next
    one keeps its wait so far (a lower bound, counted in Tap.censored). The interface
    bench_control.Tap needs (node, sign, recording)."""

    def __init__(self, node, flip_every_s: float, rate_hz: float = 240.0):
        import math
        from gr_tracking_bridge.core.natnet.encoder import BodyDef, rigid_body
        from gr_tracking_bridge.core.natnet.frames import from_z_up
        self.node, self.sign, self.recording = node, 1.0, False
        self.tap_: bench_control.Tap | None = None
        self.i = 0
        self.flip_every = max(2, int(round(rate_hz * flip_every_s)))
        # Motive streams Y-up (the bridge's default up_axis)

        def body(s):     # yaw s·π/2
            q = (0.0, 0.0, math.sin(s * math.pi / 4), math.cos(s * math.pi / 4))
            return [rigid_body(1, *from_z_up((0.3, 0.0, 0.0), q, 'y'), 0.0002)]
        self._bodies = {s: body(s) for s in (1.0, -1.0)}
        self.emulator = _GatedEmulator.make(
            version=(4, 1), bind_address='127.0.0.1', command_port=0,
            bodies=[BodyDef('robot', 1)], trajectory=self._frame, rate_hz=rate_hz)
        self.emulator.start()

    def set_active(self, on: bool) -> None:
        self.emulator.active = on

    def _frame(self, _t_s: float):      # the emulator's thread, once per frame sent
        self.i += 1
        if self.i % self.flip_every == 0:
            self.sign = -self.sign
            if self.tap_ is not None:
                self.tap_.flip(time.perf_counter(), censor=True)
        return self._bodies[self.sign]

    def stop(self) -> None:
        self.emulator.stop()


class PoseFlips:
    """mocap/pose at 240 Hz from a thread of this process (bench_control.FlipSource's message),
    while active, for the three-process graph."""

    def __init__(self, node, flip_every_s: float, rate_hz: float = 240.0):
        self.src = bench_control.FlipSource(node, 'mocap/pose', rate_hz, flip_every_s,
                                            censor=True)
        self.node, self.rate_hz = node, rate_hz
        self._active = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def set_active(self, on: bool) -> None:
        (self._active.set if on else self._active.clear)()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        t_next = time.perf_counter()
        while not self._stop.is_set():
            if not self._active.wait(0.1):
                t_next = time.perf_counter()
                continue
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                t_next = time.perf_counter()
            self.src.tick()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class Lane:
    """One graph in ROS domain `domain_id`: its processes, its pose source, its cmd_vel tap
    (a reliable reader in this process), its own rclpy context and executor thread."""

    def __init__(self, name: str, domain_id: int, kind: str, flip_every_s: float):
        import rclpy
        from geometry_msgs.msg import TwistStamped
        from rclpy.executors import SingleThreadedExecutor
        self.name, self.domain_id, self.kind = name, domain_id, kind
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node('bench_source', namespace='/bench', context=self.ctx)
        if kind == 'bringup':
            self.source = NatNetFlips(self.node, flip_every_s)
            holder = self.source
        else:
            self.source = PoseFlips(self.node, flip_every_s)
            holder = self.source.src
        self.tap = bench_control.Tap(holder, 'cmd_vel', TwistStamped, echo=False)
        if kind == 'bringup':
            self.source.tap_ = self.tap
        else:
            self.source.src.taps['graph'] = self.tap
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: list[Path] = []
        self.samples: list[list[float]] = []     # per measured segment, seconds
        self.censored = 0
        self._ex = SingleThreadedExecutor(context=self.ctx)
        self._ex.add_node(self.node)
        self._stop = threading.Event()
        self._spinner = threading.Thread(target=self._spin, daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            try:
                self._ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: B902 - the context is shutting down
                return

    def env(self) -> dict:
        return dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id), PYTHONUNBUFFERED='1')

    def start(self, name: str, cmd: list[str]) -> Path:
        log = Path(tempfile.NamedTemporaryFile('w+', suffix=f'.{self.name}.{name}.log',
                                               delete=False).name)
        with open(log, 'w') as f:
            self.procs[name] = subprocess.Popen(cmd, env=self.env(), stdout=f, stderr=f,
                                                start_new_session=True)
        self.logs.append(log)
        return log

    def natnet_port(self) -> int:
        return self.source.emulator.command_port

    def set_active(self, on: bool) -> None:
        self.tap.flip_t = None
        self.source.set_active(on)

    def begin(self) -> None:
        self.tap.latencies.clear()
        self.tap.censored = 0

    def end(self) -> None:
        self.samples.append(list(self.tap.latencies))
        self.censored += self.tap.censored

    def stop(self) -> None:
        import rclpy
        self.set_active(False)
        bench_control.stop_all(self.procs.values(), 15.0)
        self._stop.set()
        self._spinner.join(timeout=2.0)
        self.source.stop()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def cpu_s(lane: Lane) -> dict:
    """CPU seconds so far of the lane's processes and their children (the server gr-bringup
    --foxglove starts), by name."""
    out = {}
    for name, p in lane.procs.items():
        if p.poll() is None:
            out[name] = bench_control._cpu_s(p.pid)
            for kid in benchlib.children(p.pid):
                out[f'{name}.child'] = out.get(f'{name}.child', 0.0) + bench_control._cpu_s(kid)
    return out


def alternate(lanes: list[Lane], seconds: float, segment_s: float, settle_s: float,
              on_segment=None) -> dict:
    """Feed the lanes in turns (A B B A A B ...: neither always follows the other) for
    `seconds` in all; per lane the latencies of each segment after its first settle_s, and the
    CPU each lane's processes used while it was fed."""
    n = max(2, int(round(seconds / segment_s)))
    cpu = {lane.name: {} for lane in lanes}
    order = benchlib.turns(lanes, n)
    for lane in order:
        lane.set_active(True)
        time.sleep(settle_s)
        lane.begin()
        c0 = cpu_s(lane)
        time.sleep(segment_s - settle_s)
        c1 = cpu_s(lane)
        lane.end()
        lane.set_active(False)
        for k in c1:
            if k in c0:
                cpu[lane.name][k] = cpu[lane.name].get(k, 0.0) + c1[k] - c0[k]
        if on_segment is not None:
            on_segment(lane)
    measured = (segment_s - settle_s) * len(order) / len(lanes)
    return {lane.name: {'segments_s': lane.samples, 'censored': lane.censored,
                        'cpu_percent': {k: 100.0 * v / measured
                                        for k, v in cpu[lane.name].items()}}
            for lane in lanes}
