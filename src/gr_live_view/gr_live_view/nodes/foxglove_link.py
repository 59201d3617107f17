"""gr-bringup's side of the Foxglove server: the server runs in a child process of its own.

    serve(bringup, port=0)        (nodes/hosting.py; gr-bringup/gr-demo --foxglove)

The child is the standalone `foxglove_server` (its own rclpy context, GIL and nice level: the
WebSocket work, the SDK's threads, parameter requests and client messages are off the graph's
GIL) on the same domain and namespace. What it serves is tapped here, in the graph's process:

- every topic, discovered as it appears, tapped on a node no executor spins
  (nodes/topic_taps.py); a thread of this node takes, every poll_period_s of wall time, the
  newest message of each topic (at most max_rate_hz, default 50 Hz; every message of a latched
  topic) and writes them down the child's stdin as frames (core/live_view.LinkFrames). Why
  here: a subscriber in another process costs every publish of the graph a delivery to it in
  the publisher's thread (~25 µs, ~1000 a sim second: measured 6-10 % of the sim's CPU), an
  in-process keep-last-1 tap ~5 µs and no transport, and the rate limit bounds the takes by
  the wall clock, not by the sim's speed; no executor runs it, so neither the control loop nor
  the recorder's side executor waits for it, nor it for them;
- who runs the link: a cycle (`pump()`) is due every poll period; this node's thread runs it,
  and so does Bringup's control loop between two callbacks (Bringup.add_pump) when it is due:
  a control loop that saturates its core holds the GIL, and a thread that has to win it back
  twice a cycle got ~8 cycles a second, the app a few updates a second per topic; run inline,
  the cycle costs the loop ~0.25 ms and needs no hand-over. A lock makes one run at a time;
  topic discovery (graph queries, a subscription per new topic) runs on the thread only;
- a stalled child never blocks the graph: the pipe is non-blocking, what it cannot take waits
  in a buffer of at most PENDING_MAX bytes, and past that new messages are dropped (counted in
  `dropped`; the (un)advertisements are always kept, the time and the latched topics' messages
  up to twice that), while the taps' keep-last histories simply overwrite. A latched topic's
  message that finds even that full is held, the newest one per topic, and queued first once
  there is room (a newer one queued meanwhile replaces it): after a stall the child, and every
  client that connects later, still gets the newest markers and spacetime;
- the e-stop and other client channels: the child publishes them over DDS (reliable, volatile,
  depth 10), an e-stop publisher like any other;
- the graph's time: the link thread sends the sim time every TIME_PERIOD_S; the child
  broadcasts it (Time capability) and serves it as `/clock`, so nothing subscribes to /clock
  (the plant publishes /clock on every tick only when someone listens);
- parameters: the child reads and sets them through each node's own parameter services; nodes
  started without them (gr-demo's fast mode) get theirs hosted on this node
  (rclpy.parameter_service.ParameterService, answered on Bringup's side executor thread), so the
  node's own validation applies either way;
- the child dies with this process: stdin ends when this process ends, however it ends (also
  SIGKILL), and the child also asked for SIGTERM on its parent's death (prctl PDEATHSIG);
  destroy_node (Bringup.shutdown) sends SIGTERM, SIGKILL after 1 s, then closes stdin;
- serve() returns at once (a port in use is a RuntimeError there, as in process: checked by a
  bind before the start); the port the child listens on comes back through a report pipe
  ({"port": N}, then the counters once a second): `FoxgloveLink.port` waits for it.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import threading
import time

from gr_live_view.core.live_view import FoxgloveConfig, LinkFrames
from gr_live_view.nodes.topic_taps import TopicTaps
from rclpy.node import Node
from rclpy.parameter import Parameter

TIME_PERIOD_S = 0.04      # the graph's time to the child (server time, /clock) every 40 ms wall
START_TIMEOUT_S = 60.0    # the child imports rclpy and foxglove: seconds on a loaded machine
STOP_WAIT_S = 1.0
PIPE_BYTES = 1 << 20          # the pipe's buffer (Linux F_SETPIPE_SZ), where allowed
PENDING_MAX = 4 << 20         # bytes waiting beyond a full pipe (a stalled child): then drop


def _check_bind(host: str, port: int) -> None:
    """RuntimeError now if host:port cannot be bound (in use, not an address here)."""
    if port == 0:
        return
    import socket
    try:
        with socket.socket(socket.AF_INET6 if ':' in host else socket.AF_INET) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except OSError as exc:
        raise RuntimeError(f'Foxglove server cannot listen on {host}:{port}: {exc}') from None


def _ros_value(value) -> str:
    """A parameter value for `--ros-args -p name:=VALUE` (YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(str(value))   # a quoted YAML string: regexes, addresses, empty


class _Hosted:
    """`node` as ParameterService sees it, with its services created on the link node."""

    def __init__(self, host: Node, node: Node):
        self._host = host
        self._node = node

    def get_name(self) -> str:
        return self._node.get_fully_qualified_name()   # absolute service names

    def create_service(self, *args, **kwargs):
        return self._host.create_service(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._node, name)


class FoxgloveLink(Node):
    """Starts, feeds and stops the foxglove_server child of a Bringup (see the module doc)."""

    def __init__(self, bringup, values: dict):
        sim_time = bool(bringup.opts.sim_time)
        super().__init__('foxglove_link', context=bringup.context,
                         namespace=bringup.opts.namespace, use_global_arguments=False,
                         start_parameter_services=False,
                         parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        self.sim_time = sim_time
        self.counters: dict = {}
        self._hosted = []
        fields = {f.name for f in dataclasses.fields(FoxgloveConfig)}
        self.config = FoxgloveConfig.from_mapping({k: v for k, v in values.items()
                                                   if k in fields})
        host = values.get('host', '127.0.0.1')
        cmd = [sys.executable, '-m', 'gr_live_view.nodes.foxglove_server', '--ros-args',
               '-r', f'__ns:=/{bringup.opts.namespace.strip("/")}']
        for k, v in values.items():
            if k != 'use_sim_time':    # the child's time comes from the link (or the wall)
                cmd += ['-p', f'{k}:={_ros_value(v)}']
        self._host_port = (host, int(values.get('port', 8765)))
        _check_bind(*self._host_port)     # a port in use fails here, at once, as in process
        report_r, report_w = os.pipe()
        from gr_live_view.nodes import link_child as fs
        env = dict(os.environ, ROS_DOMAIN_ID=str(bringup.context.get_domain_id()),
                   **{fs.LINK_REPORT_FD_ENV: str(report_w), fs.LINK_PARENT_ENV: str(os.getpid()),
                      fs.LINK_CLOCK_ENV: '1' if sim_time else '0'})
        try:
            self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE,
                                         pass_fds=(report_w,))
        finally:
            os.close(report_w)
        self._report = os.fdopen(report_r, 'r', buffering=1)
        try:
            import fcntl
            fcntl.fcntl(self.proc.stdin.fileno(), 1031, PIPE_BYTES)    # F_SETPIPE_SZ
        except (ImportError, OSError):
            pass     # the default 64 KiB
        self.sent = 0       # frames written (or queued) to the child
        self.dropped = 0    # messages dropped for a child that did not read
        self._fd = self.proc.stdin.fileno()
        os.set_blocking(self._fd, False)
        self._pending = bytearray()
        self._held: dict[int, bytes] = {}   # tap id → its newest latched frame the queue refused
        self._pump_lock = threading.Lock()
        self._closed = False          # the child's stdin is gone: nothing runs a cycle any more
        self._last_pump = -1e18
        self._pumper = 0             # the thread that ran the last cycle
        self._next_discovery = 0.0
        self._last_time = 0.0
        self._tap_ids: dict[str, int] = {}
        self._next_id = 1
        c = self.config
        self._taps = TopicTaps(self, exclude=c.exclude, max_rate_hz=c.max_rate_hz,
                               depth=c.subscription_depth,
                               skip=lambda topic: topic == '/clock' and self.sim_time)
        self._period_s = c.poll_period_s if c.max_rate_hz <= 0 else \
            min(c.poll_period_s, 1.0 / c.max_rate_hz)
        # the child needs seconds to import and bind: the graph spins meanwhile (the port
        # property waits for it; the child logs its own "Foxglove WebSocket server on" line)
        self._port: int | None = None
        self._listening = threading.Event()
        self._ended = False
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_reports, name='foxglove-reports',
                                        daemon=True)
        self._reader.start()
        self._feeder = threading.Thread(target=self._write_frames, name='foxglove-frames',
                                        daemon=True)
        self._feeder.start()

    @property
    def port(self) -> int:
        """The port the child listens on (waits for it; RuntimeError if it did not start)."""
        if not self._listening.wait(START_TIMEOUT_S) or self._port is None:
            code = self.proc.poll()
            host, port = self._host_port
            raise RuntimeError(f'Foxglove server cannot listen on {host}:{port}: the server '
                               'process ' + (f'exited with code {code}' if code is not None else
                                             f'did not start within {START_TIMEOUT_S:g} s')
                               + ' (its log above)')
        return self._port

    @property
    def pending_bytes(self) -> int:
        """Frames waiting for the child to read (a stalled child: up to 2 × PENDING_MAX, and
        the latched topics' held frames)."""
        return len(self._pending) + sum(len(f) for f in list(self._held.values()))

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def forwarded(self) -> int:
        return int(self.counters.get('forwarded', 0))

    def host_parameters(self, nodes) -> None:
        """Parameter services, on this node, for graph nodes started without their own."""
        from rclpy.parameter_service import ParameterService
        for n in (nodes.values() if isinstance(nodes, dict) else nodes):
            if n is self:
                continue
            hosted = _Hosted(self, n)
            self._hosted.append((hosted, ParameterService(hosted)))   # (it keeps a weak ref)

    # -- the child's reports ------------------------------------------------------------------
    def _read_reports(self) -> None:
        for line in self._report:     # blocks without the GIL; ends at the child's exit
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if 'port' in msg:
                self._port = int(msg['port'])
                self._listening.set()
            else:
                self.counters = msg
        self._listening.set()         # (the port stays None if it never listened)
        if not self._stop.is_set():
            code = self.proc.wait()
            self.get_logger().error(f'the Foxglove server process ended (exit code {code}): '
                                    'the graph runs on without the live view')

    # -- the taps and the child's stdin (the link thread) -------------------------------------
    def _discover(self) -> list[bytes]:
        try:
            new, gone = self._taps.discover()
        except Exception as exc:  # noqa: B902 - discovery must never reach the graph
            self.get_logger().error(f'viewer topic discovery failed: {exc!r}',
                                    throttle_duration_sec=5.0)
            return []
        frames = []
        for tap in gone:
            tap_id = self._tap_ids.pop(tap.topic, None)
            if tap_id is not None:
                if self._held.pop(tap_id, None) is not None:
                    self.dropped += 1       # held for a topic that is gone
                frames.append(LinkFrames.unadvertise(tap_id))
        for tap in new:
            self._tap_ids[tap.topic] = tap_id = self._next_id
            self._next_id += 1
            frames.append(LinkFrames.advertise(tap_id, tap.topic, tap.type_name, tap.latched))
        return frames

    def _take(self, now_ns: int) -> tuple[list[tuple[int, bytes]], list[bytes]]:
        """((tap id, frame) of latched topics, frames of the others) taken now."""
        kept, frames = [], []
        try:
            for tap in list(self._taps.taps.values()):
                tap_id = self._tap_ids.get(tap.topic)
                if tap_id is None:
                    continue
                taken = [LinkFrames.message(tap_id, now_ns, data)
                         for data in self._taps.take(tap)]
                if tap.latched:
                    kept.extend((tap_id, f) for f in taken)
                else:
                    frames.extend(taken)
        except Exception as exc:  # noqa: B902 - a viewer problem never reaches the graph
            self.get_logger().error(f'viewer tap failed: {exc!r}', throttle_duration_sec=5.0)
        return kept, frames

    def pump(self) -> None:
        """One cycle if one is due: the graph's time (sim time), the taps' messages, down the
        child's stdin without blocking. Called by this node's thread and by Bringup's control
        loop (whichever comes first; see the module doc); never raises. New and gone topics
        (each discovery_period_s: graph queries, a subscription per new topic) only on this
        node's thread, whether or not a cycle is due: never on the control loop."""
        if self._closed or not self._pump_lock.acquire(blocking=False):
            return
        try:
            now = time.monotonic()
            if self._closed:
                return
            keep = []
            if now >= self._next_discovery and threading.get_ident() == self._feeder.ident:
                self._next_discovery = now + self.config.discovery_period_s
                keep = self._discover()
            if now - self._last_pump < 0.9 * self._period_s:
                if keep:
                    self._send(keep, [], [])
                return
            self._last_pump, self._pumper = now, threading.get_ident()
            now_ns = self.get_clock().now().nanoseconds
            latched, frames = self._take(now_ns)
            if self.sim_time and now - self._last_time >= TIME_PERIOD_S:
                self._last_time = now
                latched.insert(0, (None, LinkFrames.time(now_ns)))   # before what it stamps
            self._send(keep, latched, frames)
        except Exception as exc:  # noqa: B902 - the viewer never reaches the graph
            self.get_logger().error(f'viewer link failed: {exc!r}', throttle_duration_sec=5.0)
        finally:
            self._pump_lock.release()

    def _send(self, keep: list[bytes], latched: list[tuple[int | None, bytes]],
              frames: list[bytes]) -> None:
        """Queue the (un)advertisements always (one per topic); the held latched frames, then
        the time and the new latched ones, while the queue stays under 2 × PENDING_MAX (a
        refused latched message is held instead, the newest per topic); the others under
        PENDING_MAX (frame by frame, dropped when refused). Write what the pipe takes now."""
        pending = self._pending
        for f in keep:
            pending += f
        self.sent += len(keep)
        # whole frames only; one larger than the limit still goes to a child that keeps up (an
        # empty queue)
        held, self._held = self._held, {}
        newer = {tap_id for tap_id, _f in latched}
        self.dropped += sum(1 for tap_id in held if tap_id in newer)     # superseded
        for tap_id, f in [(i, f) for i, f in held.items() if i not in newer] + latched:
            if not pending or len(pending) + len(f) <= 2 * PENDING_MAX:
                pending += f
                self.sent += 1
                # one of this topic refused earlier in this call is older: never after this
                if tap_id is not None and self._held.pop(tap_id, None) is not None:
                    self.dropped += 1
            elif tap_id is None:
                self.dropped += 1       # the time: the next one follows in TIME_PERIOD_S
            else:
                if tap_id in self._held:
                    self.dropped += 1   # an older one of the same cycle
                self._held[tap_id] = f
        for f in frames:
            if not pending or len(pending) + len(f) <= PENDING_MAX:
                pending += f
                self.sent += 1
            else:
                self.dropped += 1
        try:
            while pending:
                del pending[:os.write(self._fd, pending)]
        except BlockingIOError:
            pass          # the child reads it later
        except (OSError, ValueError):
            self._closed = True     # the child is gone (stopped by a signal of its own)
            pending.clear()

    def _write_frames(self) -> None:
        """The link's own thread: a cycle every poll period, until the child is gone. While the
        control loop runs the cycles (a busy loop), it wakes only to see that they go on: each
        wake-up would take the GIL from that loop."""
        me, period, wait_s = threading.get_ident(), self._period_s, self._period_s
        while not self._stop.wait(wait_s) and not self._closed:
            self.pump()
            # the loop ran the last cycle: look again when 4 periods passed without one
            wait_s = period if self._pumper == me else \
                max(period, self._last_pump + 4 * period - time.monotonic())

    # -- shutdown -----------------------------------------------------------------------------
    def _stop_child(self) -> None:
        """SIGTERM (the child's clean stop, as for a Ctrl-C), then SIGKILL after STOP_WAIT_S:
        the exit budget of gr-bringup (2 s) leaves no longer wait. Its stdin is closed after
        (destroy_node), under the cycle's lock with `_closed` set: closed under a cycle about to
        write, the descriptor's number could already belong to a file opened meanwhile."""
        for step in (self.proc.terminate, self.proc.kill):
            try:
                step()
            except OSError:
                pass
            try:
                self.proc.wait(timeout=STOP_WAIT_S)
                return
            except subprocess.TimeoutExpired:
                continue

    def destroy_node(self):
        stop = getattr(self, '_stop', None)
        if stop is not None:
            stop.set()
        self._stop_child()
        if stop is not None:
            self._feeder.join(timeout=1.0)
        lock = getattr(self, '_pump_lock', None)
        if lock is not None:
            with lock:               # no cycle writes from here on, in any thread
                self._closed = True
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        if getattr(self, '_taps', None) is not None:
            self._taps.destroy()
        if getattr(self, '_reader', None) is not None:
            self._reader.join(timeout=1.0)    # EOF once the child is gone
        try:
            self._report.close()
        except OSError:
            pass
        return super().destroy_node()
