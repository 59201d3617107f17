"""The Foxglove server's Parameters capability: a client's get or set of the graph's
parameters, answered in this process directly and for other processes' nodes through their
parameter services (each remote node validates its own sets)."""
from __future__ import annotations

import time

import foxglove
from gr_live_view.core.live_view import coerce_for, to_native
from rclpy.parameter import Parameter

# how long a parameter request waits for the parameter services of the nodes it names (or, for
# "all", of every node seen, and at least until the server is this old) to be matched: a server
# that just started, or a node that just appeared, has not discovered them yet. Longer than
# Fast DDS's 3 s announcement period (a CI run missed the controller at 2 s), and well under
# REQUEST_TIMEOUT_S.
PARAM_DISCOVERY_S = 4.5
PARAM_RETRY_S = 0.1


def to_foxglove_parameter(name: str, value) -> foxglove.Parameter:
    v = to_native(value)
    if isinstance(v, float):
        return foxglove.Parameter(name, value=v, type=foxglove.ParameterType.Float64)
    if isinstance(v, bytes):
        return foxglove.Parameter(name, value=v, type=foxglove.ParameterType.ByteArray)
    if isinstance(v, list) and v and all(isinstance(x, float) for x in v):
        return foxglove.Parameter(name, value=v, type=foxglove.ParameterType.Float64Array)
    if v is None:
        return foxglove.Parameter(name)
    return foxglove.Parameter(name, value=v)


class ParameterAnswer:
    """One client parameter request: the in-process part is done; the nodes of other processes
    are asked through their parameter services (asynchronously, in the executor), and the
    answer goes back when every part is in. A set is validated by the remote node itself."""

    def __init__(self, server, kind: str, payload, local: list, box, done):
        self.server, self.kind, self.payload = server, kind, payload
        self.out = list(local)
        self.box, self.done = box, done
        self.waiting = 0

    def start(self, deadline: float | None = None) -> None:
        now = time.monotonic()
        deadline = now + PARAM_DISCOVERY_S if deadline is None else deadline
        try:   # nodes whose parameter services this server has matched
            seen = self.server.remote_nodes()
            remote = [n for n in seen if self.server.param_client(n).services_are_ready()]
        except Exception:  # noqa: B902 - the graph query failed: answer with what we have
            seen, remote = [], []
        if now < deadline and self._still_discovering(seen, remote):
            self._retry(deadline)      # ask again shortly, without blocking the executor
            return
        if self.kind == 'get':
            wanted = self._by_node([(n, None) for n in self.payload], remote)
            for fqn in remote:
                if not self.payload:
                    self._call(self.server.param_client(fqn).list_parameters(),
                               lambda f, fqn=fqn: self._got_list(fqn, f))
                elif fqn in wanted:
                    self._get(fqn, [p for p, _ in wanted[fqn]])
        else:
            for fqn, items in self._by_node(self.payload, remote).items():
                self._get(fqn, [p for p, _ in items], then_set=dict(items))
        self._maybe_finish()

    def _still_discovering(self, seen: list[str], remote: list[str]) -> bool:
        """A node the request names (or, asking for all, any node seen on the graph) whose
        parameter services are not matched yet."""
        if self.kind == 'get' and not self.payload:
            young = time.monotonic() - self.server.started_mono_s < PARAM_DISCOVERY_S
            return young or len(remote) < len(seen)
        names = self.payload if self.kind == 'get' else [full for full, _ in self.payload]
        local = self.server._graph_nodes
        return any(fqn not in local and fqn not in remote
                   for fqn in {full.partition('.')[0] for full in names})

    def _retry(self, deadline: float) -> None:
        timer = None

        def again():
            timer.cancel()
            self.server.destroy_timer(timer)
            if not self.done.is_set():
                self.start(deadline)
        timer = self.server.create_timer(PARAM_RETRY_S, again)

    @staticmethod
    def _by_node(items, remote) -> dict:
        out: dict = {}
        for full, value in items:
            fqn, _, pname = full.partition('.')
            if fqn in remote:
                out.setdefault(fqn, []).append((pname, value))
        return out

    def _call(self, future, callback) -> None:
        self.waiting += 1

        def finished(f):
            try:
                callback(f)
            except Exception as exc:  # noqa: B902 - one node failing leaves the others
                self.server.get_logger().warning(f'remote parameters: {exc!r}',
                                                 throttle_duration_sec=2.0)
            finally:
                self.waiting -= 1
                self._maybe_finish()
        future.add_done_callback(finished)

    def _got_list(self, fqn: str, future) -> None:
        names = list(future.result().result.names)
        if names:
            self._get(fqn, names)

    def _get(self, fqn: str, names: list[str], then_set: dict | None = None) -> None:
        def got(f):
            from rclpy.parameter import parameter_value_to_python
            values = [parameter_value_to_python(v) for v in f.result().values]
            if then_set is None:
                self.out += [to_foxglove_parameter(f'{fqn}.{n}', v) for n, v in zip(names, values)]
                return
            current = dict(zip(names, values))
            params = [Parameter(n, value=coerce_for(current.get(n), v))
                      for n, v in then_set.items()]
            self._call(self.server.param_client(fqn).set_parameters(params),
                       lambda f2: self._set_done(fqn, list(then_set), params, f2))
        self._call(self.server.param_client(fqn).get_parameters(names), got)

    def _set_done(self, fqn: str, names: list[str], params, future) -> None:
        for p, r in zip(params, future.result().results):
            if not r.successful:
                self.server.get_logger().warning(f'set {fqn}.{p.name} = {p.value!r} '
                                                 f'rejected: {r.reason}')
        self._get(fqn, names)

    def _maybe_finish(self) -> None:
        if self.waiting or self.done.is_set():
            return
        self.box['result'] = self.out
        if self.kind == 'set' and self.out:
            self.server.server.publish_parameter_values(self.out)
        self.done.set()
