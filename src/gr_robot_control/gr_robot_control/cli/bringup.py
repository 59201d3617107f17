"""gr-bringup: run the control graph in one process (how the pip setup runs it).

    gr-bringup sim --spacetime schwarzschild_isotropic [--robot lab_vehicle]
        [--membrane flat_floor] [--namespace gr] [--state-source mocap|tilt] [--record]
        [--real-time-factor 4] [--duration-s 60] [--plant initial_x_m=0.3 ...]
    gr-bringup hardware --spacetime schwarzschild_isotropic

The nodes, parameters and remaps come from `gr_robot_control.core.graph.describe`, the same
description the launch files use; the classes are imported lazily by module path. In sim the plant
publishes an accelerated /clock (`--real-time-factor`) and every node runs on it.
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from typing import Callable

from gr_robot_control.core.graph import describe, GraphOptions, NodeSpec
import yaml


def _node_class(spec: NodeSpec):
    module = importlib.import_module(spec.module)
    cls = getattr(module, spec.class_name, None)
    if cls is None:   # a node another engineer names differently: the module's one Node class
        from rclpy.node import Node
        found = [v for v in vars(module).values() if isinstance(v, type)
                 and issubclass(v, Node) and v is not Node and v.__module__ == module.__name__]
        if len(found) != 1:
            raise ImportError(f'{spec.module} has no class {spec.class_name}')
        cls = found[0]
    return cls


class Bringup:
    """The graph's nodes on one rclpy context and executor."""

    def __init__(self, opts: GraphOptions, context=None, multithreaded: bool = False,
                 domain_id: int | None = None, parameter_services: bool = True):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
        self.opts = opts
        self.parameter_services = parameter_services
        self._own_context = context is None
        if context is None:
            context = Context()
            kwargs = {} if domain_id is None else {'domain_id': domain_id}
            rclpy.init(context=context, **kwargs)
        self.context = context
        self.executor = (MultiThreadedExecutor(context=context) if multithreaded
                         else SingleThreadedExecutor(context=context))
        self.nodes = {}
        self.specs = describe(opts)
        self.stop_requested = False

    def handle_signals(self) -> None:
        """Ctrl-C / SIGTERM end spin_until cleanly (replaces rclpy's handler for this process)."""
        def stop(_sig, _frame):
            self.stop_requested = True
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)

    def start(self) -> dict:
        from rclpy.parameter import Parameter
        for spec in self.specs:
            cls = _node_class(spec)
            overrides = [Parameter(k, value=v) for k, v in spec.parameters.items()]
            cli = []
            for f in spec.parameter_files:
                cli += ['--params-file', str(f)]
            for a, b in spec.remappings:
                cli += ['-r', f'{a}:={b}']
            node = cls(context=self.context, namespace=self.opts.namespace,
                       parameter_overrides=overrides,
                       cli_args=['--ros-args', *cli] if cli else None,
                       use_global_arguments=False,
                       start_parameter_services=self.parameter_services)
            self.nodes[spec.name] = node
            if not self.parameter_services:
                self._drop_event_handlers(node)
            self.executor.add_node(node)
        plant = self.nodes.get('plant')
        if plant is not None and self.opts.sim_time and hasattr(plant, 'drive_clocks'):
            plant.drive_clocks(list(self.nodes.values()))
        return self.nodes

    @staticmethod
    def _drop_event_handlers(node) -> None:
        """Fast mode: no QoS-event waitables (rclpy's default incompatible-QoS handlers) the
        executor would poll on every wait; keeps those with a callback of ours (deadline)."""
        waitables = list(node.waitables)
        for ent in list(node.publishers) + list(node.subscriptions):
            keep = []
            for h in list(getattr(ent, 'event_handlers', ())):
                if 'DEADLINE' in str(getattr(h, 'event_type', '')) or h not in waitables:
                    keep.append(h)
                else:
                    node.remove_waitable(h)
            ent.event_handlers = keep     # destroy_* removes exactly these later

    def add_node(self, node) -> None:
        """An extra node (a test probe, the demo's collector) on the same executor and clock."""
        self.executor.add_node(node)
        plant = self.nodes.get('plant')
        if plant is not None and self.opts.sim_time and hasattr(plant, 'drive_clocks'):
            plant.drive_clocks([node])

    def spin_until(self, done: Callable[[], bool] | None = None,
                   timeout_s: float | None = None) -> bool:
        """Spin until done() (True) or the wall timeout (False)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.context.ok() and not self.stop_requested:
            self.executor.spin_once(timeout_sec=0.05)
            if done is not None and done():
                return True
            if deadline is not None and time.monotonic() > deadline:
                return False
        return False

    def shutdown(self) -> None:
        import rclpy
        for node in list(self.nodes.values()):
            try:
                self.executor.remove_node(node)
                node.destroy_node()
            except Exception:  # noqa: B902 - best effort on the way out
                pass
        self.nodes.clear()
        self.executor.shutdown(timeout_sec=1.0)
        if self._own_context:
            rclpy.try_shutdown(context=self.context)


def _kv(items: list[str] | None) -> dict:
    out = {}
    for item in items or []:
        if '=' not in item:
            raise SystemExit(f'expected NAME=VALUE, got {item!r}')
        k, v = item.split('=', 1)
        out[k] = yaml.safe_load(v)
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-bringup', description=__doc__.splitlines()[0])
    ap.add_argument('mode', choices=('sim', 'hardware'))
    d = GraphOptions()
    ap.add_argument('--spacetime', default=d.spacetime)
    ap.add_argument('--robot', default=d.robot)
    ap.add_argument('--membrane', default=d.membrane)
    ap.add_argument('--namespace', default=d.namespace)
    ap.add_argument('--state-source', default=d.state_source, choices=('mocap', 'tilt'))
    ap.add_argument('--record', action='store_true', help='also run the recorder')
    ap.add_argument('--record-dir', default=d.record_dir)
    ap.add_argument('--real-time-factor', type=float, default=1.0,
                    help='sim seconds per wall second (sim mode)')
    ap.add_argument('--duration-s', type=float, default=None, help='stop after this wall time')
    ap.add_argument('--multithreaded', action='store_true',
                    help='MultiThreadedExecutor (default: SingleThreadedExecutor)')
    ap.add_argument('--vehicle-link', action='store_true',
                    help='hardware: also run vehicle_link (motors and IMU over the vehicle link)')
    ap.add_argument('--vehicle', nargs='*', metavar='NAME=VALUE',
                    help='extra vehicle_link parameters (vehicle_address=..., transport=...)')
    for who in ('plant', 'controller', 'state'):
        ap.add_argument(f'--{who}', nargs='*', metavar='NAME=VALUE',
                        help=f'extra {who} parameters')
    return ap


def options_from_args(a) -> GraphOptions:
    return GraphOptions(mode=a.mode, spacetime=a.spacetime, robot=a.robot, membrane=a.membrane,
                        namespace=a.namespace, state_source=a.state_source, record=a.record,
                        record_dir=a.record_dir, real_time_factor=a.real_time_factor,
                        plant=_kv(a.plant), controller=_kv(a.controller), state=_kv(a.state),
                        vehicle_link=a.vehicle_link, vehicle=_kv(a.vehicle))


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        opts = options_from_args(a)
    except ValueError as exc:
        print(f'gr-bringup: {exc}', file=sys.stderr)
        return 2
    from rclpy.executors import ExternalShutdownException
    bringup = Bringup(opts, multithreaded=a.multithreaded)
    bringup.handle_signals()
    try:
        try:
            bringup.start()
        except (ValueError, OSError, ImportError) as exc:
            print(f'[FATAL] [gr-bringup]: {exc}', file=sys.stderr, flush=True)
            return 1
        print(f'gr-bringup {opts.mode}: ' + ', '.join(bringup.nodes) + f' in /{opts.namespace}',
              flush=True)
        bringup.spin_until(None, a.duration_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        bringup.shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
