"""gr-estop: stop the robot and confirm it, or clear the latch and confirm that.

    gr-estop [--namespace /gr] [--timeout-s 5] [--standing]     e-stop, confirmed
    gr-estop reset [--namespace /gr] [--timeout-s 10]           ~/reset, confirmed
    gr-estop status [--namespace /gr] [--timeout-s 3]           print the latch state

A one-shot `ros2 topic pub --once` can be lost: it publishes as soon as its writer has matched
the controller's reader, which can be before the controller has matched the writer, and it
exits 0.1 s later, before any repair (docs/closed_loop.md, "Stopping the robot"). gr-estop
does not exit until the controller has said that it is stopped:

- it publishes `true` on `<ns>/estop` as a latched publisher (reliable + transient local, depth
  1): a controller that matches it late still receives it from the writer's history, and every
  `retry_s` it publishes again for the controller's volatile readers;
- it waits for `<ns>/estop/latched` (the controller's latched state, transient local) to say
  `true`, which the controller publishes right after the zero command that latched it;
- exit 0 once confirmed ("stopped: ..."), exit 1 after `timeout_s` without a confirmation:
  then the robot may still be moving, use the hardware stop.

`--standing` keeps the e-stop published after the confirmation until Ctrl-C, as a standing
e-stop: a controller started meanwhile comes up stopped.

`reset` calls `<ns>/controller/reset` (std_srvs/Trigger), each call waiting `call_timeout_s`
and retried until answered (a reset is idempotent; a request or its answer lost on WiFi is
what a plain `ros2 service call` waits on forever), then waits for `estop/latched` to say
`false`. It warns when other e-stop publishers are still on the graph: a standing `true`
latches the controller again.

Exit codes: 0 confirmed, 1 not confirmed in time, 2 bad arguments.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

STOP, RESET, STATUS = 'stop', 'reset', 'status'


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='gr-estop', description=__doc__.split('\n\n')[0])
    p.add_argument('action', nargs='?', default=STOP, choices=(STOP, RESET, STATUS),
                   help='stop (default): e-stop and wait for the controller to confirm; '
                        'reset: clear the latch and confirm; status: print the latch state')
    p.add_argument('--namespace', default='/gr',
                   help='the graph namespace (default /gr): <ns>/estop, <ns>/estop/latched, '
                        '<ns>/controller/reset')
    p.add_argument('--timeout-s', type=float, default=None,
                   help='give up (exit 1) after this long [s]; default 5 (stop), 10 (reset), '
                        '3 (status)')
    p.add_argument('--retry-s', type=float, default=0.25,
                   help='publish the e-stop again every this long until confirmed [s]')
    p.add_argument('--call-timeout-s', type=float, default=1.0,
                   help='reset: wait this long for each service answer before calling again [s]')
    p.add_argument('--standing', action='store_true',
                   help='stop: keep the e-stop published after the confirmation until Ctrl-C')
    return p


def _check(args) -> None:
    defaults = {STOP: 5.0, RESET: 10.0, STATUS: 3.0}
    if args.timeout_s is None:
        args.timeout_s = defaults[args.action]
    for name in ('timeout_s', 'retry_s', 'call_timeout_s'):
        value = getattr(args, name)
        if not value > 0:
            raise ValueError(f'--{name.replace("_", "-")} must be > 0, got {value}')
    if not args.namespace.startswith('/'):
        raise ValueError(f'--namespace must be absolute (start with /), got {args.namespace!r}')
    args.namespace = args.namespace.rstrip('/') or ''


class _Session:
    """The node, the latched-state reader and (for stop) the e-stop writer."""

    def __init__(self, ns: str, publish: bool):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Bool
        self.Bool = Bool
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node = rclpy.create_node(f'gr_estop_{os.getpid()}')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.estop_topic = f'{ns}/estop'
        self.latched: bool | None = None
        self.latched_at_s: float | None = None
        self.node.create_subscription(Bool, f'{ns}/estop/latched', self._on_latched, latched)
        self.pub = self.node.create_publisher(Bool, self.estop_topic, latched) if publish \
            else None

    def _on_latched(self, msg) -> None:
        self.latched = bool(msg.data)
        self.latched_at_s = time.monotonic()

    def spin_for(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.02))

    def other_estop_publishers(self) -> list[str]:
        mine = self.node.get_fully_qualified_name()
        out = []
        for info in self.node.get_publishers_info_by_topic(self.estop_topic):
            name = f'{info.node_namespace.rstrip("/")}/{info.node_name}'
            if name != mine:
                out.append(name)
        return out

    def close(self) -> None:
        import rclpy
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown()


def _stop(s: _Session, args, stop_signals) -> int:
    t0 = time.monotonic()
    sent = 0
    next_send = t0
    while time.monotonic() - t0 < args.timeout_s and not stop_signals.requested:
        if time.monotonic() >= next_send:
            s.pub.publish(s.Bool(data=True))
            sent += 1
            next_send = time.monotonic() + args.retry_s
        s.spin_for(0.01)
        if s.latched:
            print(f'stopped: {args.namespace}/estop/latched is true, '
                  f'{1e3 * (s.latched_at_s - t0):.0f} ms after the first e-stop '
                  f'({sent} sent); the controller commands zero until '
                  f'`gr-estop reset`', flush=True)
            if args.standing:
                print('standing e-stop published until Ctrl-C', flush=True)
                while not stop_signals.requested:
                    s.spin_for(0.1)
            return 0
    if stop_signals.requested:
        print('gr-estop: interrupted before a controller confirmed the e-stop', file=sys.stderr)
        return 1
    print(f'gr-estop: no controller confirmed the e-stop on {args.namespace}/estop within '
          f'{args.timeout_s:g} s ({sent} sent; {args.namespace}/estop/latched: '
          f'{"never received" if s.latched is None else s.latched}). The robot may still be '
          f'moving: use the hardware stop.', file=sys.stderr)
    return 1


def _reset(s: _Session, args, stop_signals) -> int:
    from std_srvs.srv import Trigger
    client = s.node.create_client(Trigger, f'{args.namespace}/controller/reset')
    t0 = time.monotonic()
    answer = None
    calls = 0
    while answer is None and time.monotonic() - t0 < args.timeout_s \
            and not stop_signals.requested:
        if not client.service_is_ready():
            s.spin_for(0.05)
            continue
        calls += 1
        fut = client.call_async(Trigger.Request())
        t_call = time.monotonic()
        while not fut.done() and time.monotonic() - t_call < args.call_timeout_s:
            s.spin_for(0.01)
        if fut.done():
            answer = fut.result()
        else:
            client.remove_pending_request(fut)
    if answer is None:
        print(f'gr-estop: {args.namespace}/controller/reset did not answer within '
              f'{args.timeout_s:g} s ({calls} calls)', file=sys.stderr)
        return 1
    print(f'reset answered: {answer.message} ({calls} call{"s" if calls > 1 else ""})',
          flush=True)
    while time.monotonic() - t0 < args.timeout_s and not stop_signals.requested:
        s.spin_for(0.02)
        if s.latched is False:
            others = s.other_estop_publishers()
            if others:
                print(f'warning: e-stop publishers still on {args.namespace}/estop: '
                      f'{", ".join(sorted(others))}; a standing true latches the controller '
                      f'again', file=sys.stderr)
            print(f'released: {args.namespace}/estop/latched is false', flush=True)
            return 0
    print(f'gr-estop: {args.namespace}/estop/latched did not turn false within '
          f'{args.timeout_s:g} s (last: {s.latched}); a standing e-stop may have latched the '
          f'controller again: {", ".join(s.other_estop_publishers()) or "none seen"}',
          file=sys.stderr)
    return 1


def _status(s: _Session, args, stop_signals) -> int:
    t0 = time.monotonic()
    while s.latched is None and time.monotonic() - t0 < args.timeout_s \
            and not stop_signals.requested:
        s.spin_for(0.02)
    if s.latched is None:
        print(f'gr-estop: no controller publishes {args.namespace}/estop/latched '
              f'(waited {args.timeout_s:g} s)', file=sys.stderr)
        return 1
    print('latched' if s.latched else 'not latched', flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _check(args)
    except ValueError as exc:
        print(f'gr-estop: {exc}', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from gr_common.ros.shutdown import StopSignals
    stop_signals = StopSignals().install()
    session = None
    try:
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        session = _Session(args.namespace, publish=args.action == STOP)
        stop_signals.defer()
        return {STOP: _stop, RESET: _reset, STATUS: _status}[args.action](
            session, args, stop_signals)
    except KeyboardInterrupt:
        print('gr-estop: interrupted', file=sys.stderr)
        return 1
    finally:
        stop_signals.defer()
        if session is not None:
            session.close()
        else:
            rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
