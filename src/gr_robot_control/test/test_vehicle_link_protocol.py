"""Vehicle link protocol on bytes: round trips, the firmware's independent codec, COBS against the
`cobs` package, a hypothesis fuzz of decode(), and the clock model under one-way jitter."""
import importlib
import math
import random
import struct
import sys
import zlib

from cobs import cobs as cobs_ref
from gr_robot_control.core import vehicle_link as vl
from gr_robot_control.core.robot import RobotParams
from gr_robot_control.core.vehicle_emulator import firmware_dir
from gr_robot_control.core.vehicle_session import CommandGate, VehicleClock, VehicleLinkConfig
from hypothesis import given, settings, strategies as st
import pytest

sys.path.insert(0, str(firmware_dir()))
fw_config = importlib.import_module('grfw.config')
fw = importlib.import_module('grfw.protocol')

IMU = vl.ImuBatch(tuple(vl.ImuSample(1_000_000 + 5000 * i, (0.1 * i, -0.2, 9.81),
                                     (0.01, 0.02 * i, -0.5)) for i in range(4)))
MESSAGES = [
    vl.Hello(123456789012345, 0xDEADBEEF, 200, 50),
    vl.Identity(7, 0x01020304, 5_000_000, '1.0.0', 'lab_vehicle', 1, 200, 1400.0, 0.016,
                0.08, 30.0, 200, 3.3, 4),
    vl.Heartbeat(99, 0x11, 0x2),
    vl.EchoRequest(2**63 + 5),
    vl.EchoReply(2**63 + 5, 10, 12),
    vl.Setpoint(1, 2, 3.5, -4.25, vl.SETPOINT_STOP),
    IMU,
    vl.Telemetry(10_000, -5, 7, 1.5, -2.5, 1.0, -2.0, 3.9, 0x31, 0, 42, 1234),
]


def _close(a, b):
    if isinstance(a, float):
        return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if hasattr(a, '__dataclass_fields__'):
        return type(a) is type(b) and all(_close(getattr(a, f), getattr(b, f))
                                          for f in a.__dataclass_fields__)
    return a == b


@pytest.mark.parametrize('msg', MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_survives_a_round_trip(msg):
    frame = vl.encode(msg, 77)
    got = vl.decode(frame)
    assert got.seq == 77 and _close(got.msg, msg)
    assert frame[:2] == b'GV' and frame[2] == vl.VERSION
    assert struct.unpack_from('<I', frame, len(frame) - 4)[0] == zlib.crc32(frame[:-4])


def test_frame_layout_matches_the_documented_header():
    frame = vl.encode(vl.Setpoint(1, 2, 3.0, 4.0, 0), 0x01020304)
    assert frame[:10] == b'GV\x01\x10\x04\x03\x02\x01\x19\x00'    # magic, v1, type, seq, n=25
    assert len(frame) == 10 + 25 + 4


@pytest.mark.parametrize('mutate, reason', [
    (lambda f: f[:9], 'short'),
    (lambda f: b'XX' + f[2:], 'magic'),
    (lambda f: f[:2] + b'\x02' + f[3:], 'version'),
    (lambda f: f[:-5] + bytes([f[-5] ^ 1]) + f[-4:], 'crc'),
    (lambda f: f + b'\x00', 'length'),
])
def test_malformed_frames_raise_frame_error_naming_the_reason(mutate, reason):
    frame = vl.encode(vl.Heartbeat(1, 2, 3), 5)
    with pytest.raises(vl.FrameError, match=f'^{reason}: ') as info:
        vl.decode(mutate(frame))
    assert info.value.reason == reason and isinstance(info.value, ValueError)


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack('<I', zlib.crc32(body))


def test_unknown_type_and_wrong_payload_size_are_rejected_after_the_crc():
    with pytest.raises(vl.FrameError, match='^type: unknown message type 0x7f'):
        vl.decode(_with_crc(struct.pack('<2sBBIH', b'GV', 1, 0x7F, 1, 0)))
    with pytest.raises(vl.FrameError, match='^payload: SETPOINT payload must be 25 B, got 3'):
        vl.decode(_with_crc(struct.pack('<2sBBIH', b'GV', 1, 0x10, 1, 3) + b'abc'))
    bad_count = struct.pack('<QB', 0, 3) + b'\0' * 28          # says 3 samples, holds 1
    with pytest.raises(vl.FrameError, match='^payload: IMU_BATCH count 3'):
        vl.decode(_with_crc(struct.pack('<2sBBIH', b'GV', 1, 0x20, 1, len(bad_count))
                            + bad_count))


@settings(max_examples=1500, deadline=None)
@given(st.binary(max_size=400))
def test_decode_of_arbitrary_bytes_raises_only_frame_error(data):
    try:
        vl.decode(data)
    except vl.FrameError as exc:
        assert exc.reason in vl.FRAME_ERRORS


@settings(max_examples=800, deadline=None)
@given(st.sampled_from(MESSAGES), st.integers(0, 60), st.binary(min_size=1, max_size=4),
       st.booleans())
def test_decode_of_corrupted_valid_frames_raises_only_frame_error(msg, pos, junk, fix_crc):
    frame = bytearray(vl.encode(msg, 3))
    pos = pos % len(frame)
    frame[pos:pos + len(junk)] = junk
    frame = bytes(frame)
    if fix_crc and len(frame) > 4:     # get past the CRC to the payload checks
        frame = _with_crc(frame[:-4])
    try:
        got = vl.decode(frame)
    except vl.FrameError as exc:
        assert exc.reason in vl.FRAME_ERRORS
    else:
        assert got.msg is not None


def test_the_firmware_decodes_what_the_host_sends():
    codec = fw.Codec()
    for msg in (vl.Hello(5, 6, 200, 50), vl.EchoRequest(99), vl.Setpoint(1, 2, 3.5, -1.0, 1),
                vl.Heartbeat(8, 0, 0)):
        mtype, seq, values = codec.decode(vl.encode(msg, 41))
        assert (mtype, seq) == (int(vl.MESSAGE_TYPES[type(msg)]), 41)
        assert _close(values, tuple(getattr(msg, f) for f in msg.__dataclass_fields__))
    assert codec.decode(b'GV\x01\x10' + b'\0' * 30) is None
    assert codec.decode(vl.encode(vl.Identity(*MESSAGES[1].__dict__.values()), 1)) is None
    assert codec.errors == {'length': 1, 'type': 1}


def test_the_host_decodes_what_the_firmware_sends():
    codec = fw.Codec()
    frames = [
        codec.identity(7, 0x0A0B0C0D, 123, '1.0.0', 'v', 1, 200, 1400.0, 0.016, 0.08, 30.0,
                       200, 3.3, 4),
        codec.heartbeat(5, 1, 2), codec.echo_reply(11, 22, 33),
        codec.imu_batch([(100, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0), (5100, 1, 2, 3, 4, 5, 6)]),
        codec.telemetry(1, 2, 3, 4.0, 5.0, 6.0, 7.0, 3.7, 8, 9, 10, 11),
    ]
    got = [vl.decode(f) for f in frames]
    assert [g.seq for g in got] == [1, 2, 3, 4, 5]
    assert got[0].msg.boot_id == 0x0A0B0C0D and got[0].msg.name == 'v'
    assert got[2].msg == vl.EchoReply(11, 22, 33)
    assert [s.t_us for s in got[3].msg.samples] == [100, 5100]
    assert got[4].msg.setpoint_seq == 10 and math.isclose(got[4].msg.battery_v, 3.7,
                                                          rel_tol=1e-6)
    assert fw._crc32_soft(b'123456789') == zlib.crc32(b'123456789') == 0xCBF43926


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=1200))
def test_both_cobs_codecs_equal_the_cobs_package(data):
    ref = cobs_ref.encode(data)
    assert vl.cobs_encode(data) == ref == fw.cobs_encode(data)
    assert vl.cobs_decode(ref) == data == fw.cobs_decode(ref)
    assert b'\0' not in ref


def test_cobs_stream_splits_frames_and_resynchronises_after_garbage():
    frames = [vl.encode(m, i) for i, m in enumerate(MESSAGES)]
    wire = b'\x05\x07garbage-without-delimiter' + b'\0' + b''.join(
        vl.cobs_encode(f) + b'\0' for f in frames)
    stream = vl.CobsStream()
    out = []
    rng = random.Random(0)
    i = 0
    while i < len(wire):          # arbitrary read sizes, as a serial port delivers them
        n = rng.randint(1, 40)
        out += stream.feed(wire[i:i + n])
        i += n
    assert out[-len(frames):] == frames
    # the garbage is one bad COBS block or one undecodable frame, never more
    assert len(out) - len(frames) + stream.errors == 1
    for junk in out[:-len(frames)]:
        with pytest.raises(vl.FrameError):
            vl.decode(junk)


def _echo_run(drift: float, jitter_s: float, n: int, rate_hz: float = 10.0, seed: int = 0):
    """Simulated echoes: host t0 → (forward delay) vehicle T1 → T2 → (return delay) host t3."""
    rng = random.Random(seed)
    theta0 = 1.234e9                        # vehicle − host at host time 0, ns

    def vehicle_ns(h):
        return theta0 + h * (1.0 + drift)
    clock = VehicleClock(window_s=20.0)
    h = 0.0
    for _ in range(n):
        h += 1e9 / rate_hz * (0.75 + 0.5 * rng.random())
        fwd = 100e3 + rng.random() * jitter_s * 1e9
        back = 100e3 + rng.random() * jitter_s * 1e9
        t1 = vehicle_ns(h + fwd)
        t2 = t1 + 50e3
        t3 = h + fwd + 50e3 / (1 + drift) + back
        clock.add(int(h), int(t1 // 1000), int(t2 // 1000), int(t3))
    return clock, vehicle_ns, h


@pytest.mark.parametrize('drift', [0.0, 50e-6, -120e-6])
def test_clock_offset_within_1_ms_under_5_ms_one_way_jitter(drift):
    clock, vehicle_ns, h_end = _echo_run(drift, 5e-3, 200)
    for h in (h_end - 5e9, h_end, h_end + 0.5e9):     # in the window and just past it
        v_us = int(vehicle_ns(h) // 1000)
        assert abs(clock.to_host_ns(v_us) - h) < 1e6
    assert abs(clock.skew - drift) < 30e-6


def test_clock_without_skew_estimate_drifts_out_of_the_bound():
    """The bound above can fail: a model that ignores skew is off by drift × age."""
    clock, vehicle_ns, h_end = _echo_run(400e-6, 5e-3, 200)
    clock.skew = 0.0
    clock._fit = lambda ref: None
    v_us = int(vehicle_ns(h_end + 10e9) // 1000)
    assert abs(clock.to_host_ns(v_us) - (h_end + 10e9)) > 1e6


def test_clock_rejects_impossible_echoes():
    clock = VehicleClock()
    assert not clock.add(100, 5, 4, 200)          # vehicle replied before it read
    assert not clock.add(200, 5, 6, 100)          # received before sent
    assert clock.rejected == 2 and not clock.synced


def test_gate_scales_wheels_together_and_ramps_a_stale_command_to_zero():
    robot = RobotParams()
    cfg = VehicleLinkConfig(cmd_timeout_s=0.25, stop_ramp_s=0.1)
    gate = CommandGate(cfg, robot)
    assert gate.setpoint(0.0) == (0.0, 0.0, True)                  # waiting: stop
    assert gate.command_wheels(1.0, 60.0, 30.0)
    left, right, stop = gate.setpoint(1.0)
    assert (left, right, stop) == (30.0, 15.0, False)             # κ kept at the limit
    assert gate.setpoint(1.3)[:2] == (30.0, 15.0)                  # first stale instant
    assert gate.setpoint(1.35)[0] == pytest.approx(15.0)
    assert gate.setpoint(1.45) == (0.0, 0.0, True)
    assert not gate.command_twist(2.0, 1.5, 0.1, 0.0)              # stale on arrival
    assert not gate.command_twist(2.0, None, math.nan, 0.0)
    assert gate.dropped == 2
    assert gate.command_twist(2.0, 2.0, 0.16, 0.0)
    assert gate.setpoint(2.0)[:2] == pytest.approx((10.0, 10.0))
    gate.note_estop(2.01, True)
    gate.note_estop(2.02, False)                                   # a false does not clear
    assert gate.setpoint(2.03) == (0.0, 0.0, True)
    assert gate.reset() == 'e-stop engaged' and gate.setpoint(2.04)[0] == pytest.approx(10.0)


def test_config_names_the_field_and_value():
    with pytest.raises(ValueError, match='watchdog_ms must be >= 20, got 5'):
        VehicleLinkConfig.from_mapping({'watchdog_ms': 5})
    with pytest.raises(ValueError, match='setpoint_rate_hz must re-send within watchdog_ms'):
        VehicleLinkConfig.from_mapping({'setpoint_rate_hz': 4.0})
    with pytest.raises(ValueError, match='transport must be one of'):
        VehicleLinkConfig.from_mapping({'transport': 'tcp'})


def test_firmware_config_keeps_defaults_and_names_bad_values():
    cfg, problems = fw_config.load('{"imu": {"model": "lsm6", "rate_hz": -1}, "foo": 1,'
                                   ' "watchdog_ms": 150}')
    assert cfg['watchdog_ms'] == 150 and cfg['imu']['model'] == 'mpu6050'
    assert problems == ["imu.model must be one of mpu6050|icm20948|bmi270|none, got 'lsm6'",
                        'imu.rate_hz must be > 0, got -1', 'unknown key foo']
    assert fw_config.load('{not json')[1][0].startswith('config.json is not JSON')
    shipped = (firmware_dir() / 'config.json').read_text()
    assert fw_config.load(shipped)[1] == []


def _mpy_cross(source_path, tmp_path):
    mpy_cross = pytest.importorskip('mpy_cross')    # x86-64 wheels only
    import subprocess
    exe = mpy_cross.mpy_cross
    return subprocess.run([exe, '-o', str(tmp_path / 'out.mpy'), str(source_path)],
                          capture_output=True, text=True)


def test_every_firmware_module_compiles_with_micropython(tmp_path):
    files = sorted(firmware_dir().glob('*.py')) + sorted(firmware_dir().glob('grfw/*.py'))
    assert len(files) >= 9
    for f in files:
        res = _mpy_cross(f, tmp_path)
        assert res.returncode == 0, f'{f.name}: {res.stderr}'
    bad = tmp_path / 'bad.py'
    bad.write_text('match 1:\n    case 1:\n        pass\n')     # CPython 3.10+, not MicroPython
    assert _mpy_cross(bad, tmp_path).returncode != 0


def test_wheel_pi_does_not_wind_up_through_a_stall_or_a_step():
    pi_mod = importlib.import_module('grfw.pi')
    pi = pi_mod.WheelPI(kp=0.01, ki=0.2, ff=0.025, counts_per_rev=1400.0)
    count, dt = 0.0, 0.01
    per_rad = 1400.0 / (2 * math.pi)
    speed = 0.0
    for _ in range(300):                      # a first-order wheel, 40 rad/s at duty 1
        duty = pi.step(10.0, int(count), dt)
        speed += (duty * 40.0 - speed) * dt / 0.03
        count += speed * dt * per_rad
    assert abs(speed - 10.0) < 0.3 and abs(pi.i) < 0.05
    count += speed * 5.0 * per_rad            # the loop stalls 5 s, the wheel keeps turning
    pi.step(8.0, int(count), 5.0)             # and the setpoint changed meanwhile
    assert abs(pi.i) < 0.05                   # not wound up by e · 5 s
    for _ in range(300):
        duty = pi.step(8.0, int(count), dt)
        speed += (duty * 40.0 - speed) * dt / 0.03
        count += speed * dt * per_rad
    assert abs(speed - 8.0) < 0.3
