"""The hardware abstraction every firmware module goes through (and nothing else).

A HAL object provides:

    ticks_us()                    -> int, a µs counter (may wrap, as MicroPython's does)
    ticks_diff(a, b)              -> int, a − b in µs, wrap-safe
    motor(side, duty)             side 0 = left, 1 = right; duty in [-1, 1], + = forward
    encoder(side)                 -> int, cumulative quadrature count, + = forward
    i2c_read(addr, reg, n)        -> bytes (OSError when the device does not answer)
    i2c_write(addr, reg, data)
    battery_v()                   -> float, battery voltage [V]
    random_u32()                  -> int
    udp_recv()                    -> (bytes, (ip, port)) or None, non-blocking   [udp link]
    udp_send(data, (ip, port))
    uart_read()                   -> bytes or None, non-blocking                 [serial link]
    uart_write(data)
    log(text)

`hal_esp32.Esp32Hal` implements it with `machine` and `network` on the vehicle;
`gr_robot_control.core.vehicle_emulator.SimHal` implements it on the plant's physics.
`NullHal` below is the do-nothing base the others extend.
"""


class NullHal:
    link = 'udp'

    def ticks_us(self):
        raise NotImplementedError

    def ticks_diff(self, a, b):
        return a - b

    def motor(self, side, duty):
        pass

    def encoder(self, side):
        return 0

    def i2c_read(self, addr, reg, n):
        raise OSError('no I2C bus')

    def i2c_write(self, addr, reg, data):
        raise OSError('no I2C bus')

    def battery_v(self):
        return 4.0

    def random_u32(self):
        return 1

    def udp_recv(self):
        return None

    def udp_send(self, data, addr):
        pass

    def uart_read(self):
        return None

    def uart_write(self, data):
        pass

    def log(self, text):
        print(text)
