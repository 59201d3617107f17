"""The vehicle link protocol, version 1: frames between the host and the robot's microcontroller.

Byte-by-byte specification: docs/vehicle_link.md. Every frame, on every transport::

    offset  size  field
    0       2     magic b'GV'
    2       1     protocol version (1)
    3       1     message type (MsgType)
    4       4     sequence number, u32 LE, per sender, +1 per frame (wraps)
    8       2     payload length n, u16 LE
    10      n     payload (little-endian, layout per type below)
    10 + n  4     CRC-32 (IEEE 802.3, zlib.crc32) of bytes 0 .. 10 + n − 1, u32 LE

UDP carries one frame per datagram; a serial line carries COBS-encoded frames, each followed by
a 0x00 delimiter (`cobs_encode`, `CobsStream`). `decode(frame)` raises only `FrameError` (a
ValueError) whose `reason` is one of FRAME_ERRORS, so a receiver counts drops by reason.

This module is the host's implementation. The firmware (firmware/vehicle/grfw/protocol.py) has
its own, written for MicroPython; the tests check each decodes the other's frames.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
import struct
import zlib

MAGIC = b'GV'
VERSION = 1
HEADER = struct.Struct('<2sBBIH')
CRC = struct.Struct('<I')
HEADER_SIZE = HEADER.size          # 10
OVERHEAD = HEADER_SIZE + CRC.size  # 14
MAX_PAYLOAD = 1024
MAX_IMU_BATCH = 32
FRAME_ERRORS = ('short', 'magic', 'version', 'length', 'crc', 'type', 'payload')


class FrameError(ValueError):
    """A frame that cannot be decoded; `reason` is one of FRAME_ERRORS."""

    def __init__(self, reason: str, message: str):
        super().__init__(f'{reason}: {message}')
        self.reason = reason


class MsgType(enum.IntEnum):
    HELLO = 0x01          # host → vehicle
    IDENTITY = 0x02       # vehicle → host (answer to HELLO, and announced at boot)
    HEARTBEAT = 0x03      # both
    ECHO_REQUEST = 0x04   # host → vehicle
    ECHO_REPLY = 0x05     # vehicle → host
    SETPOINT = 0x10       # host → vehicle
    IMU_BATCH = 0x20      # vehicle → host
    TELEMETRY = 0x21      # vehicle → host


class Status(enum.IntFlag):
    """TELEMETRY / HEARTBEAT status bits (vehicle)."""

    MOTORS_ENABLED = 0x0001    # a fresh, non-zero setpoint is being driven
    WATCHDOG_STOP = 0x0002     # no setpoint for watchdog_ms: motors stopped
    LOW_BATTERY_STOP = 0x0004  # battery below battery_low_v: motors stopped (latched)
    HOST_STOP = 0x0008         # the last setpoint carried the STOP flag
    HOST_CONNECTED = 0x0010    # a HELLO was accepted and the host is heard
    IMU_OK = 0x0020            # the IMU answered its last read


class Fault(enum.IntFlag):
    """TELEMETRY / HEARTBEAT fault bits (vehicle)."""

    IMU = 0x0001           # IMU not found or read failed
    ENCODER = 0x0002       # a wheel driven hard shows no encoder counts
    BATTERY_CRITICAL = 0x0004
    BAD_FRAMES = 0x0008    # frames dropped since the last telemetry
    CONFIG = 0x0010        # config file missing or invalid: defaults in use
    LOOP_OVERRUN = 0x0020  # the main loop missed its IMU period


SETPOINT_STOP = 0x01       # SETPOINT flags bit 0: stop now (e-stop, stale, low battery)
IMU_MODELS = {0: 'none', 1: 'mpu6050', 2: 'icm20948', 3: 'bmi270'}


@dataclass(frozen=True)
class Hello:
    host_time_ns: int
    nonce: int
    watchdog_ms: int
    telemetry_rate_hz: int
    FORMAT = struct.Struct('<QIHH')


@dataclass(frozen=True)
class Identity:
    nonce: int
    boot_id: int
    vehicle_time_us: int
    firmware: str
    name: str
    imu_model: int
    imu_rate_hz: int
    counts_per_rev: float
    wheel_radius_m: float
    wheel_separation_m: float
    max_wheel_speed_radps: float
    watchdog_ms: int
    battery_low_v: float
    imu_batch: int
    FORMAT = struct.Struct('<IIQ16s16sBHffffHfB')


@dataclass(frozen=True)
class Heartbeat:
    time: int            # host: ns; vehicle: µs since boot
    status: int
    faults: int
    FORMAT = struct.Struct('<QHH')


@dataclass(frozen=True)
class EchoRequest:
    t0_ns: int           # host time at send, echoed unchanged
    FORMAT = struct.Struct('<Q')


@dataclass(frozen=True)
class EchoReply:
    t0_ns: int
    t1_us: int           # vehicle time when the request was read
    t2_us: int           # vehicle time when this reply was written
    FORMAT = struct.Struct('<QQQ')


@dataclass(frozen=True)
class Setpoint:
    send_ns: int         # host time at send
    cmd_stamp_ns: int    # stamp of the command it came from (0: none)
    left_radps: float
    right_radps: float
    flags: int
    FORMAT = struct.Struct('<QQffB')


@dataclass(frozen=True)
class ImuSample:
    t_us: int                                # vehicle time of capture
    accel_mps2: tuple[float, float, float]   # specific force, body frame (REP 145)
    gyro_radps: tuple[float, float, float]


@dataclass(frozen=True)
class ImuBatch:
    samples: tuple[ImuSample, ...]
    HEAD = struct.Struct('<QB')
    SAMPLE = struct.Struct('<I6f')


@dataclass(frozen=True)
class Telemetry:
    t_us: int
    left_count: int
    right_count: int
    left_radps: float
    right_radps: float
    left_setpoint_radps: float
    right_setpoint_radps: float
    battery_v: float
    status: int
    faults: int
    setpoint_seq: int      # header seq of the last applied setpoint
    setpoint_send_ns: int  # its send_ns, echoed
    FORMAT = struct.Struct('<QiifffffHHIQ')


MESSAGE_TYPES = {Hello: MsgType.HELLO, Identity: MsgType.IDENTITY,
                 Heartbeat: MsgType.HEARTBEAT, EchoRequest: MsgType.ECHO_REQUEST,
                 EchoReply: MsgType.ECHO_REPLY, Setpoint: MsgType.SETPOINT,
                 ImuBatch: MsgType.IMU_BATCH, Telemetry: MsgType.TELEMETRY}
_CLASSES = {v: k for k, v in MESSAGE_TYPES.items()}


@dataclass(frozen=True)
class Frame:
    seq: int
    msg: object

    @property
    def msg_type(self) -> MsgType:
        return MESSAGE_TYPES[type(self.msg)]


def _text(raw: bytes) -> str:
    return raw.split(b'\0', 1)[0].decode('utf-8', 'replace')


def encode_payload(msg) -> bytes:
    if isinstance(msg, Identity):
        return Identity.FORMAT.pack(
            msg.nonce, msg.boot_id, msg.vehicle_time_us, msg.firmware.encode()[:16],
            msg.name.encode()[:16], msg.imu_model, msg.imu_rate_hz, msg.counts_per_rev,
            msg.wheel_radius_m, msg.wheel_separation_m, msg.max_wheel_speed_radps,
            msg.watchdog_ms, msg.battery_low_v, msg.imu_batch)
    if isinstance(msg, ImuBatch):
        if not 0 < len(msg.samples) <= MAX_IMU_BATCH:
            raise ValueError(f'samples must hold 1..{MAX_IMU_BATCH}, got {len(msg.samples)}')
        base = msg.samples[0].t_us
        out = [ImuBatch.HEAD.pack(base, len(msg.samples))]
        for s in msg.samples:
            out.append(ImuBatch.SAMPLE.pack(s.t_us - base, *s.accel_mps2, *s.gyro_radps))
        return b''.join(out)
    cls = type(msg)
    if cls not in MESSAGE_TYPES:
        raise TypeError(f'not a vehicle link message: {msg!r}')
    return cls.FORMAT.pack(*(getattr(msg, f) for f in cls.__dataclass_fields__))


def encode(msg, seq: int) -> bytes:
    """One frame: header, payload, CRC-32."""
    payload = encode_payload(msg)
    head = HEADER.pack(MAGIC, VERSION, MESSAGE_TYPES[type(msg)], seq & 0xFFFFFFFF,
                       len(payload))
    body = head + payload
    return body + CRC.pack(zlib.crc32(body) & 0xFFFFFFFF)


def decode_payload(mtype: MsgType, payload: bytes):
    """The message of one type from its payload; FrameError('payload') if it does not fit."""
    n = len(payload)
    if mtype is MsgType.IMU_BATCH:
        head, rec = ImuBatch.HEAD, ImuBatch.SAMPLE
        if n < head.size:
            raise FrameError('payload', f'IMU_BATCH payload {n} B < {head.size}')
        base, count = head.unpack_from(payload)
        if not 0 < count <= MAX_IMU_BATCH or n != head.size + count * rec.size:
            raise FrameError('payload', f'IMU_BATCH count {count} does not match {n} B')
        samples = []
        for i in range(count):
            dt, ax, ay, az, gx, gy, gz = rec.unpack_from(payload, head.size + i * rec.size)
            samples.append(ImuSample(base + dt, (ax, ay, az), (gx, gy, gz)))
        return ImuBatch(tuple(samples))
    cls = _CLASSES[mtype]
    if n != cls.FORMAT.size:
        raise FrameError('payload', f'{mtype.name} payload must be {cls.FORMAT.size} B, got {n}')
    values = list(cls.FORMAT.unpack(payload))
    if cls is Identity:
        values[3], values[4] = _text(values[3]), _text(values[4])
    return cls(*values)


def decode(frame: bytes) -> Frame:
    """Decode one frame (no COBS); raises FrameError only, whatever the bytes."""
    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise FrameError('short', f'a frame is bytes, got {type(frame).__name__}')
    frame = bytes(frame)
    if len(frame) < OVERHEAD:
        raise FrameError('short', f'{len(frame)} B < {OVERHEAD} B of header and CRC')
    magic, version, mtype, seq, length = HEADER.unpack_from(frame)
    if magic != MAGIC:
        raise FrameError('magic', f'magic {magic!r} != {MAGIC!r}')
    if version != VERSION:
        raise FrameError('version', f'protocol version {version} != {VERSION}')
    if length != len(frame) - OVERHEAD or length > MAX_PAYLOAD:
        raise FrameError('length', f'payload length field {length} but {len(frame) - OVERHEAD} '
                         'B present')
    (crc,) = CRC.unpack_from(frame, len(frame) - CRC.size)
    if zlib.crc32(frame[:-CRC.size]) & 0xFFFFFFFF != crc:
        raise FrameError('crc', f'CRC-32 mismatch (frame says 0x{crc:08x})')
    try:
        mt = MsgType(mtype)
    except ValueError:
        raise FrameError('type', f'unknown message type 0x{mtype:02x}') from None
    return Frame(seq, decode_payload(mt, frame[HEADER_SIZE:-CRC.size]))


# --- COBS (Cheshire & Baker 1999) for byte streams: no 0x00 inside an encoded frame ---------
def cobs_encode(data: bytes) -> bytes:
    """COBS-encode `data` (no trailing delimiter); byte-identical to the `cobs` package."""
    out = bytearray()
    block = bytearray()
    full = False          # the last block written was a full 254-byte one (code 0xFF)
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
            full = False
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
                full = True
    if block or not full:
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; FrameError('short') on a malformed block."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise FrameError('short', f'COBS: zero byte at {i}')
        end = i + code
        if end > n:
            raise FrameError('short', f'COBS: block of {code} at {i} runs past {n} B')
        out += data[i + 1:end]
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


class CobsStream:
    """Split a serial byte stream into frames: feed() bytes, get whole decoded frames back.

    Bytes of a frame longer than max_frame are discarded up to the next delimiter (a line that
    started mid-frame resynchronises at the first 0x00)."""

    def __init__(self, max_frame: int = 2 * (MAX_PAYLOAD + OVERHEAD)):
        self.max_frame = max_frame
        self._buf = bytearray()
        self._overflow = False
        self.errors = 0

    def feed(self, data: bytes) -> list[bytes]:
        frames = []
        parts = bytes(data).split(b'\0')
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if not self._overflow:
                self._buf += part
                if len(self._buf) > self.max_frame:
                    self._overflow = True
                    self._buf.clear()
            if last:
                break
            if self._overflow:
                self._overflow = False
                self.errors += 1
            elif self._buf:
                try:
                    frames.append(cobs_decode(bytes(self._buf)))
                except FrameError:
                    self.errors += 1
            self._buf.clear()
        return frames
