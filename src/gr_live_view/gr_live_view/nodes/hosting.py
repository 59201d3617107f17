"""Where the live view runs: serving a Bringup's graph (from a child process by default, or in
its own process) and gr-bag play --foxglove's replay viewer."""
from __future__ import annotations

import sys
import threading

from gr_live_view.nodes.foxglove_link import FoxgloveLink
from gr_live_view.nodes.foxglove_server import FoxgloveServer
from rclpy.parameter import Parameter


def serve(bringup, host: str | None = None, port: int | None = None,
          client_publish: bool = False, in_process: bool = False, **extra):
    """Serve a Bringup's graph: by default from a child process (nodes/foxglove_link.py: the
    FoxgloveLink node that runs it, with .port); in_process: a FoxgloveServer in the Bringup's
    own process (its executor, clock, namespace) serving the parameters of its nodes."""
    values = {'use_sim_time': bringup.opts.sim_time, 'client_publish': bool(client_publish),
              **extra}
    if host is not None:
        values['host'] = host
    if port is not None:
        values['port'] = int(port)
    if not in_process:
        link = FoxgloveLink(bringup, values)
        if not bringup.parameter_services:
            link.host_parameters(bringup.nodes)
        bringup.add_node(link, aside=True)     # never in the control loop's executor
        bringup.add_pump(link.pump, link.period_s)   # the link's cycle, between callbacks
        bringup.nodes['foxglove_server'] = link   # Bringup.shutdown stops the child
        return link
    node = FoxgloveServer(context=bringup.context, namespace=bringup.opts.namespace,
                          parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
                          use_global_arguments=False,
                          start_parameter_services=bringup.parameter_services)
    # the EventsExecutor cannot wait on the server's guard condition (rclpy 7.1): the server
    # then spins on the side thread with the recorder, out of the control loop's executor
    bringup.add_node(node, aside=getattr(bringup, 'executor_name', '') == 'events')
    node.attach_nodes(bringup.nodes)
    bringup.nodes['foxglove_server'] = node    # Bringup.shutdown stops the server with the rest
    return node


class ReplayViewer:
    """gr-bag play --foxglove: a FoxgloveServer (and, for a bag recorded without markers, a
    PredictionMarkers per recorded `spacetime`) spun in a thread beside the player."""

    def __init__(self, args, bag_topics: list[str]):
        from rclpy.executors import SingleThreadedExecutor
        sim_time = Parameter('use_sim_time', value=bool(args.clock))
        self.nodes = [FoxgloveServer(parameter_overrides=[
            sim_time, Parameter('host', value=args.foxglove_host),
            Parameter('port', value=int(args.foxglove_port)),
            Parameter('client_publish', value=bool(args.foxglove_client_publish)),
            Parameter('max_rate_hz', value=float(getattr(args, 'foxglove_max_rate_hz', 0.0)))])]
        self.server = self.nodes[0]
        from gr_live_view.nodes.prediction_markers import PredictionMarkers
        for topic in bag_topics:
            ns = topic[:-len('/spacetime')]
            if topic.endswith('/spacetime') and f'{ns}/viz/markers' not in bag_topics:
                self.nodes.append(PredictionMarkers(namespace=ns or '/',
                                                    parameter_overrides=[sim_time]))
        self.server.attach_nodes(self.nodes)
        self.executor = SingleThreadedExecutor()
        for n in self.nodes:
            self.executor.add_node(n)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='foxglove', daemon=True)
        self._thread.start()
        print(f'gr-bag: Foxglove server on ws://{args.foxglove_host}:{self.server.port}',
              file=sys.stderr, flush=True)

    def _spin(self) -> None:
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: B902 - shutting down under us
                if self._stop.is_set():
                    return
                raise

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for n in self.nodes:
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
