"""`Pacer`: when each recorded message is due on the wall clock during a replay.

Message i with log time t_i is due at  wall_0 + (t_i − t_0) / rate  (rosbag2 player semantics:
paced by log time, the first message at once). Pure: the clock and sleep are injectable.
"""
from __future__ import annotations

import time
from typing import Callable


class Pacer:
    """Sleep until a bag time is due at `rate` × real time; `rate` must be > 0."""

    def __init__(self, rate: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if not rate > 0:
            raise ValueError(f'rate must be > 0, got {rate}')
        self.rate = float(rate)
        self.clock = clock
        self._clock = clock
        self._sleep = sleep
        self.bag_t0_ns: int | None = None
        self.wall_t0_s = 0.0
        self.ticker: Ticker | None = None

    def due_s(self, log_time_ns: int) -> float:
        """Wall time (clock units) at which a message of this log time is due."""
        if self.bag_t0_ns is None:
            self.bag_t0_ns = int(log_time_ns)
            self.wall_t0_s = self._clock()
        return self.wall_t0_s + (int(log_time_ns) - self.bag_t0_ns) * 1e-9 / self.rate

    def bag_time_ns(self, wall_s: float | None = None) -> int:
        """The bag time that corresponds to a wall time (now by default)."""
        if self.bag_t0_ns is None:
            return 0
        wall = self._clock() if wall_s is None else wall_s
        return self.bag_t0_ns + int(round((wall - self.wall_t0_s) * self.rate * 1e9))

    def wait(self, log_time_ns: int, stop: Callable[[], bool] = lambda: False,
             max_sleep_s: float = 0.1) -> float:
        """Sleep until the message is due (in slices ≤ max_sleep_s, checking `stop`), calling
        the ticker's callback at its period on the way.

        Returns the lateness in seconds (≥ 0 when late, ~0 when on time).
        """
        due = self.due_s(log_time_ns)
        while not stop():
            now = self._clock()
            if self.ticker is not None:
                self.ticker.run_due(now, self)
            remaining = due - now
            if remaining <= 0:
                return -remaining
            wake = now + min(remaining, max_sleep_s)
            if self.ticker is not None:
                wake = min(wake, self.ticker.next_s)
            self._sleep(max(0.0, wake - now))
        return 0.0


class Ticker:
    """A periodic callback driven from the pacing loop itself (no second thread, so no GIL
    hand-off can delay a due message): used for `/clock` at `rate_hz` with the bag time."""

    def __init__(self, rate_hz: float, callback: Callable[[int], None]):
        if not rate_hz > 0:
            raise ValueError(f'rate_hz must be > 0, got {rate_hz}')
        self.period_s = 1.0 / rate_hz
        self.callback = callback
        self.next_s = float('-inf')

    def run_due(self, now_s: float, pacer: 'Pacer') -> None:
        if now_s >= self.next_s and pacer.bag_t0_ns is not None:
            self.callback(pacer.bag_time_ns(now_s))
            nxt = self.next_s + self.period_s
            self.next_s = nxt if nxt > now_s else now_s + self.period_s   # never a burst
