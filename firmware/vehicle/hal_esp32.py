"""The firmware HAL on an ESP32 (MicroPython >= 1.22): motors, encoders, I2C IMU, battery, link.

Motors: TB6612FNG (IN1/IN2 direction + PWM, STBY high) or DRV8833 (PWM on IN1 or IN2).
Encoders: machine.Encoder (PCNT hardware, MicroPython >= 1.25 on esp32) when present, else pin
interrupts decoding x2 on channel A. Battery: ADC through a divider (battery.divider).
Link: UDP over WiFi (station mode) or a UART carrying COBS frames (USB-serial or a Bluetooth SPP
module on the UART pins).
"""
import time

from grfw.hal import NullHal
import machine


class _IrqEncoder:
    """x2 quadrature on pin IRQs: count on both edges of A, direction from B."""

    def __init__(self, pin_a, pin_b, invert):
        self.a = machine.Pin(pin_a, machine.Pin.IN)
        self.b = machine.Pin(pin_b, machine.Pin.IN)
        self.sign = -1 if invert else 1
        self.count = 0
        self.a.irq(self._edge, machine.Pin.IRQ_RISING | machine.Pin.IRQ_FALLING)

    def _edge(self, _pin):
        if self.a.value() == self.b.value():
            self.count -= self.sign
        else:
            self.count += self.sign

    def value(self):
        return self.count


class _PcntEncoder:
    def __init__(self, unit, pin_a, pin_b, invert):
        self.enc = machine.Encoder(unit, phase_a=machine.Pin(pin_a), phase_b=machine.Pin(pin_b),
                                   phases=4)
        self.sign = -1 if invert else 1

    def value(self):
        return self.sign * self.enc.value()


class Esp32Hal(NullHal):
    def __init__(self, cfg):
        self.cfg = cfg
        self.link = cfg['link']['transport']
        m = cfg['motors']
        self.driver = m['driver']
        self.pwm = []
        self.dir = []
        self.invert = []
        for side in ('left', 'right'):
            s = m[side]
            self.invert.append(bool(s['invert']))
            if self.driver == 'tb6612':
                self.dir.append((machine.Pin(s['in1'], machine.Pin.OUT),
                                 machine.Pin(s['in2'], machine.Pin.OUT)))
                self.pwm.append(machine.PWM(machine.Pin(s['pwm']), freq=m['pwm_hz'], duty_u16=0))
            else:
                self.pwm.append((machine.PWM(machine.Pin(s['in1']), freq=m['pwm_hz'], duty_u16=0),
                                 machine.PWM(machine.Pin(s['in2']), freq=m['pwm_hz'], duty_u16=0)))
        if self.driver == 'tb6612':
            machine.Pin(m['stby'], machine.Pin.OUT).value(1)
        e = cfg['encoders']
        self.enc = []
        for unit, side in enumerate(('left', 'right')):
            s = e[side]
            if hasattr(machine, 'Encoder'):
                self.enc.append(_PcntEncoder(unit, s['a'], s['b'], s['invert']))
            else:
                self.enc.append(_IrqEncoder(s['a'], s['b'], s['invert']))
        i = cfg['imu']
        self.i2c = machine.I2C(0, sda=machine.Pin(i['sda']), scl=machine.Pin(i['scl']),
                               freq=i['freq'])
        b = cfg['battery']
        self.adc = machine.ADC(machine.Pin(b['adc']), atten=machine.ADC.ATTN_11DB)
        self.divider = b['divider']
        self.sock = None
        self.uart = None
        if self.link == 'udp':
            self._wifi(cfg['wifi'])
            import socket
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(('0.0.0.0', cfg['link']['port']))
            self.sock.setblocking(False)
        else:
            lk = cfg['link']
            self.uart = machine.UART(lk['uart'], baudrate=lk['baud'], tx=lk['tx'], rx=lk['rx'],
                                     rxbuf=2048, txbuf=2048)

    def _wifi(self, w):
        import network
        sta = network.WLAN(network.STA_IF)
        sta.active(True)
        try:
            network.hostname(w['hostname'])
        except (AttributeError, ValueError):
            pass
        sta.config(pm=sta.PM_NONE)          # no power save: it adds 100 ms of latency
        if not sta.isconnected():
            sta.connect(w['ssid'], w['password'])
            t0 = time.ticks_ms()
            while not sta.isconnected():
                if time.ticks_diff(time.ticks_ms(), t0) > w['timeout_s'] * 1000:
                    raise OSError('WiFi %r: no connection after %d s' % (w['ssid'],
                                                                         w['timeout_s']))
                time.sleep_ms(100)
        self.log('WiFi %s: %s' % (w['ssid'], sta.ifconfig()[0]))

    def ticks_us(self):
        return time.ticks_us()

    def ticks_diff(self, a, b):
        return time.ticks_diff(a, b)

    def motor(self, side, duty):
        if self.invert[side]:
            duty = -duty
        u = int(min(1.0, abs(duty)) * 65535)
        if self.driver == 'tb6612':
            in1, in2 = self.dir[side]
            in1.value(1 if duty > 0 else 0)
            in2.value(1 if duty < 0 else 0)
            self.pwm[side].duty_u16(u)
        else:
            a, b = self.pwm[side]
            a.duty_u16(u if duty > 0 else 0)
            b.duty_u16(u if duty < 0 else 0)

    def encoder(self, side):
        return self.enc[side].value()

    def i2c_read(self, addr, reg, n):
        return self.i2c.readfrom_mem(addr, reg, n)

    def i2c_write(self, addr, reg, data):
        self.i2c.writeto_mem(addr, reg, data)

    def battery_v(self):
        return self.adc.read_uv() * 1e-6 * self.divider

    def random_u32(self):
        import os
        b = os.urandom(4)
        return b[0] | b[1] << 8 | b[2] << 16 | b[3] << 24

    def udp_recv(self):
        try:
            return self.sock.recvfrom(1500)
        except OSError:             # EAGAIN: nothing waiting
            return None

    def udp_send(self, data, addr):
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

    def uart_read(self):
        return self.uart.read() if self.uart.any() else None

    def uart_write(self, data):
        self.uart.write(data)

    def log(self, text):
        print(text)
