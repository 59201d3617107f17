"""One stop request per process, whatever signals a lab sends.

`StopSignals().install()` replaces the SIGINT and SIGTERM handlers (rclpy's own are not
installed: `rclpy.init(signal_handler_options=SignalHandlerOptions.NO)`). The first signal
requests the stop; every later one (a second Ctrl-C, GNU `timeout -s INT` signalling the whole
process group after launch did, launch's SIGTERM escalation, `systemctl stop`) is counted and
otherwise ignored, so cleanup (a recorder writing its metadata.yaml) is never interrupted.

Before `defer()` the first signal also raises KeyboardInterrupt, so a process still starting
(rclpy.init, a node's constructor, an offline computation) unwinds at once; after `defer()` it
only sets `requested` and calls the wake-up callbacks (e.g. a guard condition that ends an
executor's wait). SIGKILL stays what it is: the bag's crash recovery handles it.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from typing import Callable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_installed: 'StopSignals | None' = None


def installed() -> 'StopSignals | None':
    """The StopSignals whose handlers are installed in this process, if any."""
    return _installed


class StopSignals:
    """SIGINT/SIGTERM → one stop request; later signals never raise."""

    def __init__(self, raise_first: bool = True):
        self.requested = False
        self.received: list[int] = []
        self.first_at_s: float | None = None   # time.monotonic() of the first signal
        self._raise = raise_first
        self._wake: list[Callable[[], None]] = []

    def install(self) -> 'StopSignals':
        global _installed
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._on_signal)
        _installed = self
        return self

    def defer(self) -> None:
        """From now on a signal only requests the stop (no KeyboardInterrupt)."""
        self._raise = False

    def on_stop(self, wake: Callable[[], None]) -> None:
        """Call `wake()` (from the signal handler, main thread) when the stop is requested."""
        self._wake.append(wake)
        if self.requested:
            wake()

    @property
    def name(self) -> str:
        return signal.Signals(self.received[0]).name if self.received else ''

    def _on_signal(self, signum, _frame) -> None:
        self.received.append(signum)
        if self.requested:
            return           # cleanup is under way: never interrupt it
        self.requested = True
        self.first_at_s = time.monotonic()
        for wake in self._wake:
            try:
                wake()
            except Exception:  # noqa: B902 - a wake-up must not turn into a traceback
                pass
        if self._raise:
            raise KeyboardInterrupt


def exit_now(code: int = 0) -> None:
    """End a process that a stop signal ended, once its cleanup is complete (nodes destroyed,
    bag closed): flush Python's and C's stdio, then skip interpreter finalization.

    Finalization (module teardown, the rmw participant's destructors) took 0.5-2.7 s more on
    this loaded 2-core machine, which alone broke the 2 s exit budget of gr-bringup. Only for
    a process that is ending because of a signal: never call it from library code a test runs
    in-process.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    try:
        ctypes.CDLL(None).fflush(None)   # rcutils' log lines, if buffered
    except (OSError, AttributeError):
        pass
    os._exit(code)
