"""The vehicle's main loop: protocol, wheel PI, IMU at 200 Hz, watchdog, low-battery stop.

`Vehicle(hal, cfg).step()` is one pass; main.py calls it forever, the emulator from its thread.
Schedules run on a 64-bit µs clock unwrapped from hal.ticks_us() (so `t_us` never wraps):

    every pass       read the link; watchdog: no setpoint for watchdog_ms → motors off
    1 / imu rate     read the IMU, stamp the sample with t_us at capture; send a batch
    1 / control rate PI per wheel on the encoder counts → motor duty
    1 / telemetry    TELEMETRY (counts, speeds, setpoints, battery, status, faults)
    10 Hz            battery filter; below low_v for filter_s → LOW_BATTERY_STOP (latched)
    1 Hz             IDENTITY announce to the configured host while no host said HELLO

Only frames from the configured host IP are accepted (udp); replies go to the port the HELLO
came from. A host silent for host_timeout_ms is dropped (motors already stopped by then).
"""
from grfw import imu as imu_mod
from grfw import protocol as p
from grfw import VERSION
from grfw.pi import WheelPI


class Vehicle:
    def __init__(self, hal, cfg, config_problems=()):
        self.hal = hal
        self.cfg = cfg
        self.codec = p.Codec()
        self.boot_id = hal.random_u32() & 0xFFFFFFFF
        self._ticks = hal.ticks_us()
        self.boot_ticks = self._ticks   # t_us = 0 here
        self.t_us = 0
        self.faults = p.F_CONFIG if config_problems else 0
        for msg in config_problems:
            hal.log('config: ' + msg)
        link = cfg['link']
        self.serial = link['transport'] == 'serial'
        self.host_ip = link['host']
        self.host = None if self.serial else (link['host'], link['host_port'])
        self.host_heard_us = None
        self.host_timeout_us = link['host_timeout_ms'] * 1000
        self._rx = bytearray()
        ctl = cfg['control']
        cpr = cfg['encoders']['counts_per_rev']
        self.pi = [WheelPI(ctl['kp'], ctl['ki'], ctl['ff'], cpr, ctl['speed_filter']),
                   WheelPI(ctl['kp'], ctl['ki'], ctl['ff'], cpr, ctl['speed_filter'])]
        self.max_speed = ctl['max_wheel_speed_radps']
        self.watchdog_us = cfg['watchdog_ms'] * 1000
        self.sp = [0.0, 0.0]
        self.sp_us = None
        self.sp_seq = 0
        self.sp_send_ns = 0
        self.sp_stamp_ns = 0            # the command's own stamp (cmd_vel header) of sp
        self.host_stop = False
        self.watchdog_trips = 0
        self.last_trip_us = None
        self.watchdog_stopped = True
        self.battery_v = hal.battery_v()
        self.low_since_us = None
        self.low_battery = False
        self.imu_cfg = cfg['imu']
        self.imu = None
        try:
            self.imu = imu_mod.make(hal, self.imu_cfg)
        except (OSError, IndexError, KeyError) as exc:
            self.faults |= p.F_IMU
            hal.log('imu %s: %s' % (self.imu_cfg['model'], exc))
        self.imu_period_us = int(1e6 / self.imu_cfg['rate_hz'])
        self.ctl_period_us = int(1e6 / ctl['rate_hz'])
        self.tel_period_us = int(1e6 / cfg['telemetry_hz'])
        self.batch = max(1, min(32, self.imu_cfg['batch']))
        self.imu_buf = []
        self.next = {'imu': 0, 'ctl': 0, 'tel': 0, 'bat': 0, 'announce': 0}
        self._last_ctl_us = None
        self.counts = [0, 0]
        self.frames_in = 0
        hal.log('gr-vehicle %s %s boot %08x: %s link, imu %s, watchdog %d ms'
                % (VERSION, cfg['name'], self.boot_id, link['transport'],
                   self.imu_cfg['model'], cfg['watchdog_ms']))

    # --- time -----------------------------------------------------------------------------
    def now_us(self):
        t = self.hal.ticks_us()
        self.t_us += self.hal.ticks_diff(t, self._ticks)
        self._ticks = t
        return self.t_us

    # --- link -----------------------------------------------------------------------------
    def send(self, frame):
        if self.serial:
            self.hal.uart_write(p.cobs_encode(frame) + b'\x00')
        elif self.host is not None:
            self.hal.udp_send(frame, self.host)

    def _frames(self):
        if not self.serial:
            while True:
                got = self.hal.udp_recv()
                if got is None:
                    return
                data, addr = got
                if addr[0] != self.host_ip:
                    continue            # not the configured host: ignored
                yield data, addr
        data = self.hal.uart_read()
        if not data:
            return
        self._rx.extend(data)
        while True:
            i = bytes(self._rx).find(b'\x00')      # (MicroPython's bytearray has no find)
            if i < 0:
                if len(self._rx) > 4096:
                    self._rx = bytearray()
                return
            chunk = bytes(self._rx[:i])
            self._rx = self._rx[i + 1:]
            if chunk:
                frame = p.cobs_decode(chunk)
                if frame is None:
                    self.codec._drop('cobs')
                else:
                    yield frame, None

    def receive(self, now):
        for data, addr in self._frames():
            got = self.codec.decode(data)
            if got is None:
                continue
            mtype, seq, v = got
            self.frames_in += 1
            self.host_heard_us = now
            if mtype == p.HELLO:
                if addr is not None:
                    self.host = addr
                wd = v[2]
                if wd:
                    self.watchdog_us = max(20, min(wd, 5000)) * 1000
                self.send(self.identity(v[1]))
            elif mtype == p.ECHO_REQUEST:
                t1 = now
                self.send(self.codec.echo_reply(v[0], t1, self.now_us()))
            elif mtype == p.SETPOINT:
                send_ns, stamp_ns, left, right, flags = v
                stop = bool(flags & p.SETPOINT_STOP) or not (left == left and right == right)
                m = self.max_speed
                self.sp = [0.0, 0.0] if stop else [max(-m, min(m, left)), max(-m, min(m, right))]
                self.host_stop = stop
                self.sp_us = now
                self.sp_seq = seq
                self.sp_send_ns = send_ns
                self.sp_stamp_ns = stamp_ns
            # HEARTBEAT: only keeps the host alive (host_heard_us above)

    def identity(self, nonce):
        c = self.cfg
        model = self.imu.model_id if self.imu is not None else 0
        return self.codec.identity(
            nonce, self.boot_id, self.t_us, VERSION, c['name'], model, self.imu_cfg['rate_hz'],
            c['encoders']['counts_per_rev'], c['geometry']['wheel_radius_m'],
            c['geometry']['wheel_separation_m'], self.max_speed, self.watchdog_us // 1000,
            c['battery']['low_v'], self.batch)

    # --- state ----------------------------------------------------------------------------
    def status(self, now):
        s = 0
        if self.watchdog_stopped:
            s |= p.ST_WATCHDOG_STOP
        elif self.sp != [0.0, 0.0] and not self.low_battery:
            s |= p.ST_MOTORS_ENABLED
        if self.low_battery:
            s |= p.ST_LOW_BATTERY_STOP
        if self.host_stop:
            s |= p.ST_HOST_STOP
        if self.host_heard_us is not None:
            s |= p.ST_HOST_CONNECTED
        if self.imu is not None and self.imu.ok:
            s |= p.ST_IMU_OK
        return s

    def _watchdog(self, now):
        fresh = self.sp_us is not None and now - self.sp_us <= self.watchdog_us
        if not fresh and not self.watchdog_stopped:
            self.watchdog_stopped = True
            self.watchdog_trips += 1
            self.last_trip_us = now
            self._motors_off()
        elif fresh:
            self.watchdog_stopped = False

    def _motors_off(self):
        for side in (0, 1):
            self.pi[side].reset()
            self.hal.motor(side, 0.0)

    def _control(self, now):
        dt = 0.0 if self._last_ctl_us is None else (now - self._last_ctl_us) * 1e-6
        self._last_ctl_us = now
        stopped = self.watchdog_stopped or self.low_battery
        for side in (0, 1):
            count = self.hal.encoder(side)
            self.counts[side] = count
            if stopped:
                self.pi[side].measure(count, dt)
                self.pi[side].i = 0.0
                self.pi[side].duty = 0.0
                self.hal.motor(side, 0.0)
            else:
                self.hal.motor(side, self.pi[side].step(self.sp[side], count, dt))

    def _battery(self, now):
        b = self.cfg['battery']
        alpha = min(1.0, 0.1 / b['filter_s'])
        self.battery_v += alpha * (self.hal.battery_v() - self.battery_v)
        if self.battery_v < b['critical_v']:
            self.faults |= p.F_BATTERY_CRITICAL
        if self.battery_v < b['low_v']:
            if self.low_since_us is None:
                self.low_since_us = now
            if not self.low_battery and now - self.low_since_us >= b['filter_s'] * 1e6:
                self.low_battery = True
                self._motors_off()
                self.hal.log('battery %.2f V < %.2f V: motors stopped until reboot'
                             % (self.battery_v, b['low_v']))
        else:
            self.low_since_us = None

    def _imu(self, now):
        if self.imu is None:
            return
        now = self.now_us()             # the stamp is the capture instant, not the pass start
        v = self.imu.read()
        if v is None:
            self.faults |= p.F_IMU
            return
        self.imu_buf.append((now, v[0], v[1], v[2], v[3], v[4], v[5]))
        if len(self.imu_buf) >= self.batch:
            if self.host_heard_us is not None:
                self.send(self.codec.imu_batch(self.imu_buf))
            self.imu_buf = []

    def _telemetry(self, now):
        faults = self.faults
        if self.codec.bad_since_report:
            faults |= p.F_BAD_FRAMES
            self.codec.bad_since_report = 0
        self.send(self.codec.telemetry(
            now, self.counts[0], self.counts[1], self.pi[0].speed, self.pi[1].speed,
            self.sp[0], self.sp[1], self.battery_v, self.status(now), faults, self.sp_seq,
            self.sp_send_ns))
        self.faults &= ~p.F_LOOP_OVERRUN

    def _due(self, name, now, period):
        t = self.next[name]
        if now < t:
            return False
        if now - t > 2 * period and name == 'imu' and t:
            self.faults |= p.F_LOOP_OVERRUN
        self.next[name] = t + period if now - t < period else now + period
        return True

    def step(self):
        now = self.now_us()
        self.receive(now)
        self._watchdog(now)
        if self.host_heard_us is not None and now - self.host_heard_us > self.host_timeout_us:
            self.host_heard_us = None          # host gone: announce again
            if not self.serial:
                self.host = (self.host_ip, self.cfg['link']['host_port'])
        if self._due('imu', now, self.imu_period_us):
            self._imu(now)
        if self._due('ctl', now, self.ctl_period_us):
            self._control(now)
        if self._due('bat', now, 100000):
            self._battery(now)
        if self.host_heard_us is None:
            if self._due('announce', now, 1000000):
                self.send(self.identity(0))
        elif self._due('tel', now, self.tel_period_us):
            self._telemetry(now)
        return now
