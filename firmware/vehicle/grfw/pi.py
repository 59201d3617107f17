"""Wheel-speed PI loop on the encoder counts, with feed-forward and anti-windup.

    duty = ff · ω_sp + kp · e + i,   e = ω_sp − ω_meas,   i += ki · e · dt
(i held while saturated or after a pass later than 50 ms, and reset while |e| > 0.2 |ω_sp| +
1 rad/s: no windup during a step or a stall)

ω_meas is the count difference over the loop period, low-passed (speed_filter = weight of the
new sample). A zero setpoint with the wheel at rest gives duty 0 exactly (no creep).
"""
import math


class WheelPI:
    def __init__(self, kp, ki, ff, counts_per_rev, speed_filter=0.5, i_limit=0.5):
        self.kp = kp
        self.ki = ki
        self.ff = ff
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.alpha = speed_filter
        self.i_limit = i_limit
        self.reset()

    def reset(self):
        self.i = 0.0
        self.speed = 0.0
        self.duty = 0.0
        self._count = None

    def measure(self, count, dt_s):
        if self._count is not None and dt_s > 0:
            raw = (count - self._count) * self.rad_per_count / dt_s
            self.speed += self.alpha * (raw - self.speed)
        self._count = count
        return self.speed

    def step(self, setpoint, count, dt_s):
        speed = self.measure(count, dt_s)
        if setpoint == 0.0 and abs(speed) < 0.5:
            self.i = 0.0
            self.duty = 0.0
            return 0.0
        e = setpoint - speed
        u = self.ff * setpoint + self.kp * e + self.i
        # integrate only near the setpoint (the feed-forward does the rise; an integral wound
        # up during it would overshoot) and not into saturation
        near = abs(e) <= 0.2 * abs(setpoint) + 1.0
        if not near:
            self.i = 0.0            # a large error (a step, a stall): the feed-forward leads
        elif dt_s <= 0.05 and (-1.0 < u < 1.0 or (u >= 1.0 and e < 0) or (u <= -1.0 and e > 0)):
            # (a late pass, dt > 50 ms, is not integrated: one hiccup must not wind it up)
            self.i += self.ki * e * dt_s
            self.i = max(-self.i_limit, min(self.i_limit, self.i))
        self.duty = max(-1.0, min(1.0, u))
        return self.duty
