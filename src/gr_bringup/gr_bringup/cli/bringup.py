"""gr-bringup: run the control graph in one process (how the pip setup runs it).

    gr-bringup sim --spacetime schwarzschild_isotropic [--robot lab_vehicle]
        [--membrane flat_floor] [--namespace gr] [--state-source mocap|tilt] [--record]
        [--real-time-factor 4] [--duration-s 60] [--plant initial_x_m=0.3 ...]
        [--truth lab_tolerances] [--believed-robot FILE] [--believed-membrane FILE]
    gr-bringup hardware --spacetime schwarzschild_isotropic [--server-address 127.0.0.1
        --local-interface 127.0.0.1 --transport unicast --command-port 1510]
    gr-bringup sim|hardware --calibration-run [--calibration repeats=2 ...] --record
        (the calibration routine's player drives instead of the controller; docs/tilt.md)
    gr-bringup sim --foxglove [--foxglove-host 127.0.0.1] [--foxglove-port 8765]
        [--foxglove-client-publish]      (watch it live in the Foxglove app: docs/foxglove.md)

The nodes, parameters and remaps come from `gr_bringup.core.graph.describe`, the same
description the launch files use; the classes are imported lazily by module path. In sim the plant
publishes an accelerated /clock (`--real-time-factor`) and every node runs on it.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time
from typing import Callable

from gr_bringup.core.graph import describe, GraphOptions, natnet_overrides, NodeSpec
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


EXECUTORS = ('single', 'multi', 'events')
# graph nodes never in the control loop's executor: the markers node integrates the predicted
# geodesic (scipy, ~1 s of CPU) when the run starts and whenever the spacetime changes; on the
# side executor thread the control loop keeps its period meanwhile (the GIL switches every 5 ms)
ASIDE_NODES = ('prediction_markers',)
SIDE_IDLE_S = 0.5          # the side executor's wait when nothing happens
RECORDER_BATCH_S = 0.005   # the recorder's executor thread sleeps this long between callbacks


def make_executor(name: str, context):
    """An rclpy executor by name: single (SingleThreadedExecutor), multi
    (MultiThreadedExecutor) or events (rclpy.experimental.EventsExecutor, C++ event queue)."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    if name == 'single':
        return SingleThreadedExecutor(context=context)
    if name == 'multi':
        return MultiThreadedExecutor(context=context)
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    raise ValueError(f'executor must be one of {"|".join(EXECUTORS)}, got {name!r}')


class Bringup:
    """The graph's nodes on one rclpy context and executor."""

    def __init__(self, opts: GraphOptions, context=None, multithreaded: bool = False,
                 domain_id: int | None = None, parameter_services: bool = True,
                 executor: str | None = None, recorder_thread: bool | None = None):
        import rclpy
        from rclpy.context import Context
        self.opts = opts
        self.parameter_services = parameter_services
        self._own_context = context is None
        if context is None:
            context = Context()
            kwargs = {} if domain_id is None else {'domain_id': domain_id}
            rclpy.init(context=context, **kwargs)
        self.context = context
        self.executor_name = executor or ('multi' if multithreaded else 'single')
        self.executor = make_executor(self.executor_name, context)
        # the recorder on its own executor thread: needed with the EventsExecutor (whose
        # callbacks cannot take a MessageInfo, rclpy 7.1), and it keeps the recorder's wake-ups
        # out of the control loop's executor
        self.recorder_thread = (self.executor_name == 'events' if recorder_thread is None
                                else bool(recorder_thread))
        self._side = None             # (executor, thread) of the recorder
        self._side_stop = threading.Event()
        self._pumps: list[tuple[Callable[[], None], float]] = []
        self._pump_due = 0.0
        self.nodes = {}
        self.specs = describe(opts)
        self.stop_requested = False

    def handle_signals(self) -> None:
        """Ctrl-C / SIGTERM end spin_until cleanly (replaces rclpy's handler for this process).

        The first SIGINT/SIGTERM requests the stop; later ones (a second Ctrl-C, `timeout -s
        INT` signalling the group, launch's SIGTERM) never interrupt shutdown()
        (`gr_common.ros.shutdown`). A StopSignals the caller installed is reused.
        """
        from gr_common.ros.shutdown import installed, StopSignals
        stop = installed() or StopSignals(raise_first=False).install()
        stop.defer()

        def request() -> None:
            self.stop_requested = True
        stop.on_stop(request)

    def start(self) -> dict:
        from gr_common.ros.qos_guard import watch_qos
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
            watch_qos(node)   # loud QoS mismatches, as under run_node
            if spec.name == 'recorder' and self.recorder_thread or spec.name in ASIDE_NODES:
                self._add_aside(node)
                continue
            self.executor.add_node(node)
        plant = self.nodes.get('plant')
        if plant is not None and self.opts.sim_time and hasattr(plant, 'drive_clocks'):
            plant.drive_clocks(list(self.nodes.values()))
        return self.nodes

    def _add_aside(self, node) -> None:
        if self._side is None:
            self._spin_aside(node)
        else:
            self._side[0].add_node(node)

    def _spin_aside(self, node) -> None:
        """Spin `node` on a SingleThreadedExecutor of its own, in a daemon thread."""
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=self.context)
        ex.add_node(node)

        def spin():
            from rclpy.exceptions import InvalidHandle
            while self.context.ok() and not self._side_stop.is_set():
                try:
                    # idle (markers, the viewer's link): each wake-up rebuilds the wait set
                    # of every node here (hosted parameter services: dozens), so wake for
                    # work or for shutdown (ex.wake()), not 20 times a second
                    ex.spin_once(timeout_sec=SIDE_IDLE_S)
                except InvalidHandle:
                    # an entity destroyed by another thread while this executor waited on it
                    # (a node of this thread's torn down on the way out, a subscription
                    # replaced): the next wait set no longer holds it
                    if self._side_stop.is_set() or not self.context.ok():
                        return
                except Exception:  # noqa: B902 - shutting down under it
                    if self._side_stop.is_set() or not self.context.ok():
                        return
                    raise
                # let messages gather (the recorder drains a subscription per callback, its
                # history holds subscription_depth): one wake-up per batch, not per message,
                # so the control loop keeps the GIL
                time.sleep(RECORDER_BATCH_S)
        thread = threading.Thread(target=spin, name='side-executor', daemon=True)
        self._side = (ex, thread)
        thread.start()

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

    def add_node(self, node, aside: bool = False) -> None:
        """An extra node (a test probe, the demo's collector) on the same executor and clock.

        aside: spin it on the side executor thread (the recorder's) instead, e.g. a node whose
        waitables the EventsExecutor does not support (guard conditions, rclpy 7.1), or one
        that must never hold up the control loop.
        """
        if not aside:
            self.executor.add_node(node)
        else:
            self._add_aside(node)
        plant = self.nodes.get('plant')
        if plant is not None and self.opts.sim_time and hasattr(plant, 'drive_clocks'):
            plant.drive_clocks([node])

    def add_pump(self, pump: Callable[[], None], period_s: float) -> None:
        """Run pump() from the control loop between two callbacks, at most every period_s of
        wall time (the Foxglove link's cycle: a loop that saturates its core holds the GIL a
        thread would wait for). pump() must return at once and never raise."""
        self._pumps.append((pump, float(period_s)))

    def _run_pumps(self) -> None:
        now = time.monotonic()
        if now < self._pump_due:
            return
        self._pump_due = now + min(period for _p, period in self._pumps)
        for pump, _period in self._pumps:
            pump()

    def spin_until(self, done: Callable[[], bool] | None = None,
                   timeout_s: float | None = None) -> bool:
        """Spin until done() (True) or the wall timeout (False)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.context.ok() and not self.stop_requested:
            self.executor.spin_once(timeout_sec=0.05)
            if self._pumps:
                self._run_pumps()
            if done is not None and done():
                return True
            if deadline is not None and time.monotonic() > deadline:
                return False
        return False

    def shutdown(self) -> None:
        import rclpy
        self._pumps.clear()
        aside = []
        if self._side is not None:     # stop the recorder's executor thread first
            self._side_stop.set()
            side, thread = self._side
            side.wake()
            thread.join(timeout=5.0)
            aside = side.get_nodes()
            for node in aside:
                side.remove_node(node)
            self._side = None
        for node in list(self.nodes.values()):
            try:
                if node not in aside:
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
        v = yaml.safe_load(v)
        if isinstance(v, list) and v and all(isinstance(x, (int, float)) and
                                             not isinstance(x, bool) for x in v) \
                and any(isinstance(x, float) for x in v):
            v = [float(x) for x in v]      # [0.01, -0.008, 0]: a double array, not a mix
        out[k] = v
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='gr-bringup', description=__doc__.splitlines()[0])
    ap.add_argument('mode', choices=('sim', 'hardware'))
    d = GraphOptions()
    ap.add_argument('--spacetime', default=d.spacetime)
    ap.add_argument('--robot', default=d.robot,
                    help='robot file (bare name or path): the simulated robot in sim, and what '
                         'the graph reads unless --believed-robot')
    ap.add_argument('--membrane', default=d.membrane,
                    help='membrane file (bare name or path): the simulated membrane in sim, and '
                         'what the graph reads unless --believed-membrane')
    ap.add_argument('--truth', default='', metavar='FILE',
                    help='sim: truth file (path, or bare name in config/truth/, e.g. '
                         'lab_tolerances; docs/truth.md): the simulated world is --robot and '
                         '--membrane as this file makes them differ; default: the perfect twin')
    ap.add_argument('--believed-robot', default='', metavar='FILE',
                    help='robot file the controller, the markers, vehicle_link and the '
                         "plant's motor driver read (e.g. a calibrated one); default --robot")
    ap.add_argument('--believed-membrane', default='', metavar='FILE',
                    help='membrane file the controller and the tilt filter read (e.g. a '
                         'calibrated one); default --membrane')
    ap.add_argument('--namespace', default=d.namespace)
    ap.add_argument('--state-source', default=d.state_source, choices=('mocap', 'tilt'))
    ap.add_argument('--record', action='store_true', help='also run the recorder')
    ap.add_argument('--calibration-run', action='store_true',
                    help='drive the calibration routine (gr_robot_control calibration_run) '
                         'from where the robot stands instead of the controller; record it '
                         '(--record) and fit it (gr-calibrate wheels, docs/tilt.md)')
    ap.add_argument('--calibration', nargs='*', metavar='NAME=VALUE',
                    help='extra calibration_run parameters (repeats=2, speeds_mps=[0.1,0.2], '
                         'start_delay_s=..., r_hard_m=...)')
    ap.add_argument('--record-dir', default=d.record_dir)
    ap.add_argument('--real-time-factor', type=float, default=1.0,
                    help='sim seconds per wall second (sim mode)')
    ap.add_argument('--duration-s', type=float, default=None, help='stop after this wall time')
    ap.add_argument('--multithreaded', action='store_true',
                    help='MultiThreadedExecutor (same as --executor multi)')
    ap.add_argument('--executor', choices=EXECUTORS, default=None,
                    help='rclpy executor of the graph: events (rclpy.experimental.'
                         'EventsExecutor, the default: fastest; the recorder then spins on a '
                         'thread of its own), single or multi')
    from gr_bringup.core.graph import NATNET_ARGUMENTS
    for name, (kind, desc) in NATNET_ARGUMENTS.items():
        ap.add_argument(f'--{name.replace("_", "-")}', dest=f'natnet_{name}', default='',
                        metavar='PORT' if kind is int else 'VALUE',
                        help=f'hardware: natnet_bridge {name}: {desc}')
    ap.add_argument('--vehicle-link', action='store_true',
                    help='hardware: also run vehicle_link (motors and IMU over the vehicle link)')
    ap.add_argument('--vehicle', nargs='*', metavar='NAME=VALUE',
                    help='extra vehicle_link parameters (vehicle_address=..., transport=...)')
    for who in ('plant', 'controller', 'state', 'natnet', 'tilt'):
        ap.add_argument(f'--{who}', nargs='*', metavar='NAME=VALUE',
                        help=f'extra {who} parameters' + (
                            ' (the calibrated mount: mount_rpy_rad=[R,P,Y] of '
                            'calibrated/tilt_mount.yaml)' if who == 'tilt' else ''))
    from gr_live_view.core.live_view import add_foxglove_arguments
    add_foxglove_arguments(ap)
    return ap


def options_from_args(a) -> GraphOptions:
    truth = getattr(a, 'truth', '')
    if truth:     # fail here, naming the file and key, not later inside the plant
        from gr_membrane_model.core.truth import load_truth_named
        truth = load_truth_named(truth).source
    return GraphOptions(mode=a.mode, spacetime=a.spacetime, robot=a.robot, membrane=a.membrane,
                        truth=truth, believed_robot=getattr(a, 'believed_robot', ''),
                        believed_membrane=getattr(a, 'believed_membrane', ''),
                        namespace=a.namespace, state_source=a.state_source, record=a.record,
                        record_dir=a.record_dir, real_time_factor=a.real_time_factor,
                        plant=_kv(a.plant), controller=_kv(a.controller), state=_kv(a.state),
                        tilt=_kv(a.tilt),
                        markers=bool(getattr(a, 'foxglove', False)),
                        natnet={**natnet_overrides({k[len('natnet_'):]: v for k, v in
                                                    vars(a).items() if k.startswith('natnet_')}),
                                **_kv(a.natnet)},
                        vehicle_link=a.vehicle_link, vehicle=_kv(a.vehicle),
                        calibration_run=bool(getattr(a, 'calibration_run', False)),
                        calibration=_kv(getattr(a, 'calibration', None)))


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        opts = options_from_args(a)
    except ValueError as exc:
        print(f'gr-bringup: {exc}', file=sys.stderr)
        return 2
    from gr_common.ros.shutdown import exit_now, StopSignals
    from rclpy.executors import ExternalShutdownException
    executor = a.executor or ('multi' if a.multithreaded else 'events')
    stop = StopSignals().install()   # a signal while rclpy starts: KeyboardInterrupt, below
    bringup = None
    try:
        bringup = Bringup(opts, executor=executor)
        bringup.handle_signals()
        try:
            bringup.start()
            if a.foxglove:
                from gr_live_view.nodes.hosting import serve
                serve(bringup, a.foxglove_host, a.foxglove_port, a.foxglove_client_publish,
                      max_rate_hz=a.foxglove_max_rate_hz)
        except (ValueError, OSError, ImportError, RuntimeError) as exc:
            print(f'[FATAL] [gr-bringup]: {exc}', file=sys.stderr, flush=True)
            return 1
        print(f'gr-bringup {opts.mode}: ' + ', '.join(bringup.nodes) + f' in /{opts.namespace}',
              flush=True)
        bringup.spin_until(None, a.duration_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if bringup is not None:
            bringup.handle_signals()   # (again, if the first signal came before it)
            bringup.shutdown()
    if stop.requested:
        exit_now(0)   # signalled, cleanup complete: end now (see shutdown.exit_now)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
