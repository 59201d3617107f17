"""Vehicle side of the vehicle link protocol, version 1 (docs/vehicle_link.md).

Written for MicroPython (struct, binascii.crc32; no dataclasses, no typing), independent of the
host's gr_robot_control.core.vehicle_link: the tests check each decodes the other's frames.
Decoding returns None for a frame to drop and counts the reason in `errors`.
"""
import struct

try:
    from binascii import crc32
except ImportError:   # a MicroPython build without MICROPY_PY_BINASCII_CRC32
    crc32 = None

MAGIC = b'GV'
VERSION = 1
HELLO = 0x01
IDENTITY = 0x02
HEARTBEAT = 0x03
ECHO_REQUEST = 0x04
ECHO_REPLY = 0x05
SETPOINT = 0x10
IMU_BATCH = 0x20
TELEMETRY = 0x21

ST_MOTORS_ENABLED = 0x0001
ST_WATCHDOG_STOP = 0x0002
ST_LOW_BATTERY_STOP = 0x0004
ST_HOST_STOP = 0x0008
ST_HOST_CONNECTED = 0x0010
ST_IMU_OK = 0x0020

F_IMU = 0x0001
F_ENCODER = 0x0002
F_BATTERY_CRITICAL = 0x0004
F_BAD_FRAMES = 0x0008
F_CONFIG = 0x0010
F_LOOP_OVERRUN = 0x0020

SETPOINT_STOP = 0x01

_HEAD = '<2sBBIH'
_HEAD_N = 10
_FMT_HELLO = '<QIHH'
_FMT_IDENTITY = '<IIQ16s16sBHffffHfB'
_FMT_HEARTBEAT = '<QHH'
_FMT_ECHO_REQUEST = '<Q'
_FMT_ECHO_REPLY = '<QQQ'
_FMT_SETPOINT = '<QQffB'
_FMT_TELEMETRY = '<QiifffffHHIQ'
_FMT_IMU_HEAD = '<QB'
_FMT_IMU_SAMPLE = '<I6f'
_IMU_SAMPLE_N = 28
_RECEIVED = {HELLO: _FMT_HELLO, HEARTBEAT: _FMT_HEARTBEAT, ECHO_REQUEST: _FMT_ECHO_REQUEST,
             SETPOINT: _FMT_SETPOINT}

_TABLE = []


def _crc32_soft(data, crc=0):
    """Bitwise-table CRC-32 (IEEE), for builds without binascii.crc32."""
    if not _TABLE:
        for i in range(256):
            c = i
            for _ in range(8):
                c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
            _TABLE.append(c)
    crc ^= 0xFFFFFFFF
    for b in data:
        crc = _TABLE[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def crc(data):
    if crc32 is not None:
        return crc32(data) & 0xFFFFFFFF
    return _crc32_soft(data)


class Codec:
    """Frame encoder/decoder with the vehicle's own sequence counter and drop counters."""

    def __init__(self):
        self.seq = 0
        self.errors = {}
        self.bad_since_report = 0

    def _frame(self, mtype, payload):
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        body = struct.pack(_HEAD, MAGIC, VERSION, mtype, self.seq, len(payload)) + payload
        return body + struct.pack('<I', crc(body))

    def _drop(self, reason):
        self.errors[reason] = self.errors.get(reason, 0) + 1
        self.bad_since_report += 1
        return None

    def decode(self, frame):
        """(type, seq, values tuple) of a host frame, or None (dropped, counted)."""
        n = len(frame)
        if n < _HEAD_N + 4:
            return self._drop('short')
        magic, version, mtype, seq, length = struct.unpack_from(_HEAD, frame, 0)
        if magic != MAGIC:
            return self._drop('magic')
        if version != VERSION:
            return self._drop('version')
        if length != n - _HEAD_N - 4:
            return self._drop('length')
        if crc(frame[:n - 4]) != struct.unpack_from('<I', frame, n - 4)[0]:
            return self._drop('crc')
        fmt = _RECEIVED.get(mtype)
        if fmt is None:
            return self._drop('type')
        if struct.calcsize(fmt) != length:
            return self._drop('payload')
        return mtype, seq, struct.unpack_from(fmt, frame, _HEAD_N)

    # --- frames the vehicle sends ---------------------------------------------------------
    def identity(self, nonce, boot_id, t_us, firmware, name, imu_model, imu_rate_hz,
                 counts_per_rev, wheel_radius_m, wheel_separation_m, max_wheel_speed_radps,
                 watchdog_ms, battery_low_v, imu_batch):
        return self._frame(IDENTITY, struct.pack(
            _FMT_IDENTITY, nonce, boot_id, t_us, firmware.encode()[:16], name.encode()[:16],
            imu_model, imu_rate_hz, counts_per_rev, wheel_radius_m, wheel_separation_m,
            max_wheel_speed_radps, watchdog_ms, battery_low_v, imu_batch))

    def heartbeat(self, t_us, status, faults):
        return self._frame(HEARTBEAT, struct.pack(_FMT_HEARTBEAT, t_us, status, faults))

    def echo_reply(self, t0_ns, t1_us, t2_us):
        return self._frame(ECHO_REPLY, struct.pack(_FMT_ECHO_REPLY, t0_ns, t1_us, t2_us))

    def imu_batch(self, samples):
        """samples: list of (t_us, ax, ay, az, gx, gy, gz)."""
        base = samples[0][0]
        parts = [struct.pack(_FMT_IMU_HEAD, base, len(samples))]
        for s in samples:
            parts.append(struct.pack(_FMT_IMU_SAMPLE, s[0] - base, s[1], s[2], s[3], s[4],
                                     s[5], s[6]))
        return self._frame(IMU_BATCH, b''.join(parts))

    def telemetry(self, t_us, left_count, right_count, left_radps, right_radps, left_sp,
                  right_sp, battery_v, status, faults, setpoint_seq, setpoint_send_ns):
        return self._frame(TELEMETRY, struct.pack(
            _FMT_TELEMETRY, t_us, left_count, right_count, left_radps, right_radps, left_sp,
            right_sp, battery_v, status, faults, setpoint_seq, setpoint_send_ns))


def cobs_encode(data):
    out = bytearray()
    block = bytearray()
    full = False
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out.extend(block)
            block = bytearray()
            full = False
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out.extend(block)
                block = bytearray()
                full = True
    if len(block) or not full:
        out.append(len(block) + 1)
        out.extend(block)
    return bytes(out)


def cobs_decode(data):
    """Decoded bytes, or None if malformed."""
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            return None
        out.extend(data[i + 1:i + code])
        i += code
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)
