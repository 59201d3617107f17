"""rclpy side of the parameter schemas in `gr_common.core.param_schema`.

`SchemaParameters(node, Schema)` declares every schema field with a ParameterDescriptor (range,
description with the unit), builds the validated config, and validates every later change in an
on-set callback (rejected with the schema's error message); accepted changes are handed to
`apply(config, changed_names, prepared)` after they are set. `run_node(NodeClass, args)` is the
`main()` every node of this workspace uses: bad configuration at start-up gives one fatal line
and exit code 1, Ctrl-C a clean exit.  Every signal pattern a lab sends (SIGINT, SIGINT twice,
`timeout -s INT`, SIGINT during cleanup, SIGTERM, launch's SIGINT-then-SIGTERM) ends in exit code
0 without a traceback: `shutdown.StopSignals` turns the first signal into a stop request and
ignores the rest, so destroy_node() always runs to its end.
"""
from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable

from gr_common.core.param_schema import _default, schema_fields
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

SPIN_PERIOD_S = 0.1   # longest wait between a stop signal and the end of spinning


def quiet_pub() -> PublisherEventCallbacks:
    """No default QoS-event handlers: each one is a waitable the executor polls on every wait,
    which costs a high-rate in-process graph about a third of its time."""
    return PublisherEventCallbacks(use_default_callbacks=False)


def quiet_sub(**callbacks) -> SubscriptionEventCallbacks:
    return SubscriptionEventCallbacks(use_default_callbacks=False, **callbacks)


class ConfigError(ValueError):
    """Start-up configuration is invalid (message names the field)."""


def descriptor_for(f: dataclasses.Field) -> ParameterDescriptor:
    m = f.metadata
    unit = f' [{m["unit"]}]' if m['unit'] else ''
    extra = []
    if m['choices']:
        extra.append('one of ' + '|'.join(m['choices']))
    if m['min'] is not None:
        extra.append(f'{">" if m["min_open"] else ">="} {m["min"]}')
    if m['max'] is not None:
        extra.append(f'<= {m["max"]}')
    d = ParameterDescriptor(description=m['description'] + unit,
                            additional_constraints=', '.join(extra), read_only=m['read_only'],
                            dynamic_typing=True)
    default = _default(f)
    if m['min'] is not None and m['max'] is not None and not m['min_open']:
        if isinstance(default, float):
            d.floating_point_range = [FloatingPointRange(
                from_value=float(m['min']), to_value=float(m['max']), step=0.0)]
        elif isinstance(default, int) and not isinstance(default, bool):
            d.integer_range = [IntegerRange(from_value=int(m['min']), to_value=int(m['max']),
                                            step=1)]
    return d


class SchemaParameters:
    """Declares a schema on a node, keeps the validated config, validates and applies changes."""

    def __init__(self, node, schema, apply: Callable[[Any, set, Any], None] | None = None,
                 prepare: Callable[[Any, set], Any] | None = None):
        self._node = node
        self._schema = schema
        self._names = [f.name for f in schema_fields(schema)]
        for f in schema_fields(schema):
            default = _default(f)
            try:
                node.declare_parameter(f.name, list(default) if isinstance(default, tuple)
                                       else default, descriptor_for(f))
            except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
                # the descriptor's range rejected an override: say it in the schema's words
                value = getattr(exc, 'value', None)
                try:
                    schema.from_mapping({f.name: value})
                except ValueError as schema_exc:
                    raise ConfigError(str(schema_exc)) from None
                raise ConfigError(f'{f.name}: {exc}') from None
        values = {n: node.get_parameter(n).value for n in self._names}
        try:
            self.config = schema.from_mapping(values)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self._apply = apply
        self._prepare = prepare
        self._pending = None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _on_set(self, params) -> SetParametersResult:
        changed = {p.name for p in params if p.name in self._names}
        if not changed:
            return SetParametersResult(successful=True)
        values = dataclasses.asdict(self.config)
        values = {n: values[n] for n in self._names}
        for p in params:
            if p.name in self._names:
                values[p.name] = p.value
        try:
            cfg = self._schema.from_mapping(values)
            prepared = self._prepare(cfg, changed) if self._prepare else None
        except Exception as exc:  # noqa: B902 - any failure rejects the change, never escapes
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = (cfg, changed, prepared)
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        if self._pending is None:
            return
        cfg, changed, prepared = self._pending
        self._pending = None
        self.config = cfg
        if self._apply:
            self._apply(cfg, changed, prepared)


def run_node(node_cls, args=None, name: str | None = None,
             config_errors: tuple[type[BaseException], ...] = ()) -> int:
    """Standard node main: init, construct (fatal line + exit 1 on bad config), spin, shut down.

    Bad configuration is ValueError, OSError, rclpy's ParameterException (e.g. a value outside
    its declared range) or any of `config_errors`; it ends in one FATAL line and exit code 1.
    """
    from gr_common.ros.qos_guard import watch_qos
    from gr_common.ros.shutdown import exit_now, StopSignals
    stop = StopSignals().install()   # before the first signal can find rclpy's handler
    node = None
    executor = None
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = node_cls()
        except (ValueError, OSError, ParameterException, *config_errors) as exc:
            print(f'[FATAL] [{name or node_cls.__name__}]: invalid configuration: {exc}',
                  file=sys.stderr, flush=True)
            return 1
        stop.defer()
        watch_qos(node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: B902 - e.g. an rcl error racing a Ctrl-C shutdown
        if rclpy.ok() and not stop.requested:
            print(f'[FATAL] [{name or node_cls.__name__}]: {exc!r}', file=sys.stderr,
                  flush=True)
            return 1
    finally:
        stop.defer()
        if executor is not None:
            try:
                executor.shutdown(timeout_sec=1.0)
            except Exception:  # noqa: B902 - best effort on the way out
                pass
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: B902 - already torn down by the shutdown
                pass
        rclpy.try_shutdown()
    if stop.requested:
        exit_now(0)   # signalled, cleanup complete: end now (see shutdown.exit_now)
    return 0
