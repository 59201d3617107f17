"""I2C IMU drivers: MPU-6050, ICM-20948, BMI270 → (accel m/s², gyro rad/s) in the body frame.

Every driver configures ±4 g and ±500 °/s with its low-pass filter near 40-50 Hz, and maps the
sensor axes to the body frame (x forward, y left, z up; REP 103) with `axes`, e.g.
['+x', '+y', '+z'] for a chip mounted with its x forward and its top up, ['-y', '+x', '+z']
for one turned 90° clockwise. Accelerometer readings are specific force (REP 145: +9.8 m/s² on
z at rest).
"""
import struct

G = 9.80665
DEG = 0.017453292519943295


def _axis_map(axes):
    out = []
    for a in axes:
        sign = -1.0 if a[0] == '-' else 1.0
        out.append(('xyz'.index(a[-1]), sign))
    return out


class _Imu:
    model_id = 0
    accel_lsb_per_g = 8192.0      # ±4 g
    gyro_lsb_per_dps = 65.5       # ±500 °/s

    def __init__(self, hal, address, axes):
        self.hal = hal
        self.address = address
        self.map = _axis_map(axes)
        self.ok = False
        self.fails = 0

    def _body(self, raw):
        ka = G / self.accel_lsb_per_g
        kg = DEG / self.gyro_lsb_per_dps
        a = [raw[0] * ka, raw[1] * ka, raw[2] * ka]
        g = [raw[3] * kg, raw[4] * kg, raw[5] * kg]
        out = []
        for vec in (a, g):
            for i, s in self.map:
                out.append(s * vec[i])
        return out

    def read(self):
        """[ax, ay, az, gx, gy, gz] in SI, body frame; None when the read failed."""
        try:
            raw = self._raw()
        except OSError:
            self.ok = False
            self.fails += 1
            return None
        self.ok = True
        return self._body(raw)


class Mpu6050(_Imu):
    model_id = 1

    def init(self):
        w = self.hal.i2c_write
        who = self.hal.i2c_read(self.address, 0x75, 1)[0]
        if who not in (0x68, 0x70, 0x72, 0x98):      # MPU-6050 / 6500 / 9250 families
            raise OSError('WHO_AM_I 0x%02x is not an MPU-6050' % who)
        w(self.address, 0x6B, b'\x01')   # PWR_MGMT_1: wake, PLL on gyro X
        w(self.address, 0x1A, b'\x03')   # CONFIG: DLPF 44 Hz
        w(self.address, 0x19, b'\x04')   # SMPLRT_DIV: 1 kHz / 5 = 200 Hz
        w(self.address, 0x1B, b'\x08')   # GYRO_CONFIG: ±500 °/s
        w(self.address, 0x1C, b'\x08')   # ACCEL_CONFIG: ±4 g
        self.ok = True

    def _raw(self):
        d = self.hal.i2c_read(self.address, 0x3B, 14)   # ACCEL_XOUT_H .. GYRO_ZOUT_L
        ax, ay, az, _t, gx, gy, gz = struct.unpack('>hhhhhhh', d)
        return ax, ay, az, gx, gy, gz


class Icm20948(_Imu):
    model_id = 2

    def _bank(self, n):
        self.hal.i2c_write(self.address, 0x7F, bytes([n << 4]))

    def init(self):
        w = self.hal.i2c_write
        self._bank(0)
        who = self.hal.i2c_read(self.address, 0x00, 1)[0]
        if who != 0xEA:
            raise OSError('WHO_AM_I 0x%02x is not an ICM-20948' % who)
        w(self.address, 0x06, b'\x01')   # PWR_MGMT_1: wake, auto clock
        w(self.address, 0x07, b'\x00')   # PWR_MGMT_2: accel and gyro on
        self._bank(2)
        w(self.address, 0x00, b'\x04')   # GYRO_SMPLRT_DIV: 1.1 kHz / 5 ≈ 225 Hz
        w(self.address, 0x01, b'\x1b')   # GYRO_CONFIG_1: ±500 °/s, DLPF 51 Hz
        w(self.address, 0x11, b'\x04')   # ACCEL_SMPLRT_DIV_2
        w(self.address, 0x14, b'\x1b')   # ACCEL_CONFIG: ±4 g, DLPF 50 Hz
        self._bank(0)
        self.ok = True

    def _raw(self):
        d = self.hal.i2c_read(self.address, 0x2D, 12)   # ACCEL_XOUT_H .. GYRO_ZOUT_L
        return struct.unpack('>hhhhhh', d)


class Bmi270(_Imu):
    """Needs Bosch's 8 kB feature-engine blob (bmi270_config_file[] of the BMI270 Sensor API,
    BSD-3) as /bmi270_config.bin on the flash; without it init() raises OSError."""

    model_id = 3
    gyro_lsb_per_dps = 65.536

    def init(self, blob_path='bmi270_config.bin'):
        r, w = self.hal.i2c_read, self.hal.i2c_write
        if r(self.address, 0x00, 1)[0] != 0x24:
            raise OSError('CHIP_ID is not a BMI270')
        try:
            with open(blob_path, 'rb') as f:
                blob = f.read()
        except OSError:
            raise OSError('BMI270 needs %s (Bosch config blob)' % blob_path)
        w(self.address, 0x7C, b'\x00')   # PWR_CONF: advanced power save off
        w(self.address, 0x59, b'\x00')   # INIT_CTRL: start loading
        for i in range(0, len(blob), 32):
            w(self.address, 0x5B, bytes([(i // 2) & 0x0F, (i // 2) >> 4]))   # INIT_ADDR
            w(self.address, 0x5E, blob[i:i + 32])                           # INIT_DATA
        w(self.address, 0x59, b'\x01')   # INIT_CTRL: done
        if r(self.address, 0x21, 1)[0] & 0x0F != 0x01:                     # INTERNAL_STATUS
            raise OSError('BMI270 did not accept its config blob')
        w(self.address, 0x7D, b'\x0e')   # PWR_CTRL: accel, gyro, temperature on
        w(self.address, 0x40, b'\xa9')   # ACC_CONF: 200 Hz, normal filter
        w(self.address, 0x41, b'\x01')   # ACC_RANGE: ±4 g
        w(self.address, 0x42, b'\xa9')   # GYR_CONF: 200 Hz
        w(self.address, 0x43, b'\x02')   # GYR_RANGE: ±500 °/s
        self.ok = True

    def _raw(self):
        return struct.unpack('<hhhhhh', self.hal.i2c_read(self.address, 0x0C, 12))


MODELS = {'mpu6050': Mpu6050, 'icm20948': Icm20948, 'bmi270': Bmi270}


def make(hal, cfg):
    """The configured IMU, initialised; None for model 'none'. Raises OSError on failure."""
    model = cfg['model']
    if model == 'none':
        return None
    imu = MODELS[model](hal, cfg['address'], cfg['axes'])
    imu.init()
    return imu
