"""gr-bringup's side of the Foxglove server: the server runs in a child process of its own.

    serve(bringup, port=0)        (nodes/foxglove_server.py; gr-bringup/gr-demo --foxglove)

Forwarding every topic costs a raw take and a hand-over to the SDK per message, ~1000 a sim
second in the sim at x2, all under the Python GIL of the simulation: measured, the in-process
server cost the sim 17 % of its real-time factor (benchmarks/bench_foxglove.py). The child is the
standalone `foxglove_server` (its own rclpy context, GIL and nice level) on the same domain and
namespace: it subscribes to the graph over DDS like any viewer, and this process only pays the
delivery of each message to one more reader.

The link keeps every in-process property:
- every topic, discovered as it appears, and the e-stop and other client channels: the child
  publishes them over DDS (reliable, volatile, depth 10), an e-stop publisher like any other;
- the graph's time: a thread here writes the sim time to the child's stdin every
  TIME_PERIOD_S; the child broadcasts it (Time capability) and serves it as `/clock`, so nothing
  subscribes to /clock (the plant publishes /clock on every tick only when someone listens);
- parameters: the child reads and sets them through each node's own parameter services; nodes
  started without them (gr-demo's fast mode) get theirs hosted on this node
  (rclpy.parameter_service.ParameterService, answered on Bringup's side executor thread), so the
  node's own validation applies either way;
- the child dies with this process: stdin ends when this process ends, however it ends (also
  SIGKILL), and the child also asked for SIGTERM on its parent's death (prctl PDEATHSIG);
  destroy_node (Bringup.shutdown) closes stdin and sends SIGTERM, SIGKILL after 1 s;
- serve() returns at once (a port in use is a RuntimeError there, as in process: checked by a
  bind before the start); the port the child listens on comes back through a report pipe
  ({"port": N}, then the counters once a second): `FoxgloveLink.port` waits for it.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

from rclpy.node import Node
from rclpy.parameter import Parameter

TIME_PERIOD_S = 0.04      # the graph's time to the child (server time, /clock) every 40 ms wall
START_TIMEOUT_S = 60.0    # the child imports rclpy and foxglove: seconds on a loaded machine
STOP_WAIT_S = 1.0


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
        host = values.get('host', '127.0.0.1')
        cmd = [sys.executable, '-m', 'gr_robot_control.nodes.foxglove_server', '--ros-args',
               '-r', f'__ns:=/{bringup.opts.namespace.strip("/")}']
        for k, v in values.items():
            if k != 'use_sim_time':    # the child's time comes from the link (or the wall)
                cmd += ['-p', f'{k}:={_ros_value(v)}']
        self._host_port = (host, int(values.get('port', 8765)))
        _check_bind(*self._host_port)     # a port in use fails here, at once, as in process
        report_r, report_w = os.pipe()
        from gr_robot_control.nodes import foxglove_server as fs
        env = dict(os.environ, ROS_DOMAIN_ID=str(bringup.context.get_domain_id()),
                   **{fs.LINK_REPORT_FD_ENV: str(report_w), fs.LINK_PARENT_ENV: str(os.getpid()),
                      fs.LINK_CLOCK_ENV: '1' if sim_time else '0'})
        try:
            self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE,
                                         pass_fds=(report_w,))
        finally:
            os.close(report_w)
        self._report = os.fdopen(report_r, 'r', buffering=1)
        os.set_blocking(self.proc.stdin.fileno(), False)   # a stalled child never blocks us
        # the child needs seconds to import and bind: the graph spins meanwhile (the port
        # property waits for it; the child logs its own "Foxglove WebSocket server on" line)
        self._port: int | None = None
        self._listening = threading.Event()
        self._ended = False
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_reports, name='foxglove-reports',
                                        daemon=True)
        self._reader.start()
        self._feeder = threading.Thread(target=self._feed_time, name='foxglove-time',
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

    def _feed_time(self) -> None:
        fd = self.proc.stdin.fileno()
        while not self._stop.wait(TIME_PERIOD_S):
            if not self.sim_time:
                continue    # the child reads the wall clock itself; stdin is the death watch
            try:
                os.write(fd, b'%d\n' % self.get_clock().now().nanoseconds)
            except BlockingIOError:
                pass        # the child is behind: it gets a later time
            except (OSError, ValueError):
                return      # the child is gone (stopped by a signal of its own)

    # -- shutdown -----------------------------------------------------------------------------
    def _stop_child(self) -> None:
        """EOF and SIGTERM (the child's clean stop, as for a Ctrl-C), then SIGKILL after
        STOP_WAIT_S: the exit budget of gr-bringup (2 s) leaves no longer wait."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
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
            self._feeder.join(timeout=1.0)
        self._stop_child()
        if getattr(self, '_reader', None) is not None:
            self._reader.join(timeout=1.0)    # EOF once the child is gone
        try:
            self._report.close()
        except OSError:
            pass
        return super().destroy_node()
