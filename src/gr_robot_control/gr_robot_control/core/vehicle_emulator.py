"""The emulated vehicle: the real firmware modules (firmware/vehicle/grfw) on a simulated HAL.

`SimHal` implements the firmware's HAL (grfw/hal.py) on the plant's physics
(gr_membrane_model.core.plant.PlantSim, public API only) and an MPU-6050 register model fed by
gr_membrane_model.core.imu_model; `EmulatedVehicle` runs plant and firmware in one thread at
wall time and speaks the real protocol on loopback UDP or on a pty pair (serial). Optionally it
is the OptiTrack too (a NatNet emulator streaming the plant's pose), so the hardware graph
closes its loop with no plant node:

    NatNet emulator → bridge → state → controller → vehicle_link → link → emulated vehicle

Motors: a DC motor at duty d drives its wheel toward d · no_load_radps with the robot file's
first-order lag (the plant's motor model); the firmware's PI closes the speed loop on encoder
counts quantised at counts_per_rev. The vehicle clock runs at (1 + drift_ppm·1e-6) × wall rate
from 0 at each boot; `host_ns_of(t_us)` is the true host time of a vehicle instant (the tests'
reference for the clock sync). `jitter_s` and `drop_prob` impair both directions of the link.

Truth (`truth`, gr_membrane_model.core.truth; docs/truth.md): the vehicle is the robot file ×
the truth. The firmware's wheel setpoints turn the wheels, which move it with the true radii
and track (PlantSim.set_wheel_command); the encoders count the true wheels' rotation; the IMU
sits on the true membrane at the true mount; the NatNet poses show the truth
`mocap_latency_s` before their stamps (PlantSim.shown_pose). The firmware's config.json
geometry is `firmware_robot`'s ('' = the robot file's), as flashed by the lab.
"""
from __future__ import annotations

import heapq
import json
import math
import os
from pathlib import Path
import random
import select
import socket
import struct
import sys
import threading
import time

FIRMWARE_ENV = 'GR_FIRMWARE_DIR'


def firmware_dir() -> Path:
    """firmware/vehicle of this checkout ($GR_FIRMWARE_DIR overrides)."""
    env = os.environ.get(FIRMWARE_ENV)
    if env:
        return Path(env)
    for parent in Path(__file__).resolve().parents:
        cand = parent / 'firmware' / 'vehicle'
        if (cand / 'grfw' / 'vehicle.py').is_file():
            return cand
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        cand = Path(prefix) / 'share' / 'gr_robot_control' / 'firmware' / 'vehicle'
        if (cand / 'grfw' / 'vehicle.py').is_file():
            return cand
    raise FileNotFoundError('firmware/vehicle/grfw not found: set GR_FIRMWARE_DIR')


def import_firmware():
    """The firmware package `grfw` (CPython runs the same modules the ESP32 runs)."""
    d = str(firmware_dir())
    if d not in sys.path:
        sys.path.insert(0, d)
    import grfw.config
    import grfw.protocol
    import grfw.vehicle
    return grfw


class SimMpu6050:
    """MPU-6050 register model: WHO_AM_I, the config registers, ACCEL/TEMP/GYRO out."""

    def __init__(self, sample):
        self.sample = sample            # () -> (accel body m/s² ×3, gyro body rad/s ×3)
        self.regs = {0x75: 0x68, 0x1B: 0x00, 0x1C: 0x00}

    def write(self, reg: int, data: bytes) -> None:
        for i, b in enumerate(data):
            self.regs[reg + i] = b

    def read(self, reg: int, n: int) -> bytes:
        if reg == 0x3B and n == 14:
            a, g = self.sample()
            a_lsb = 16384.0 / 2 ** ((self.regs[0x1C] >> 3) & 3) / 9.80665
            g_lsb = 131.0 / 2 ** ((self.regs[0x1B] >> 3) & 3) / (math.pi / 180.0)

            def q(x, k):
                return max(-32768, min(32767, int(round(x * k))))
            return struct.pack('>hhhhhhh', q(a[0], a_lsb), q(a[1], a_lsb), q(a[2], a_lsb), 0,
                               q(g[0], g_lsb), q(g[1], g_lsb), q(g[2], g_lsb))
        return bytes(self.regs.get(reg + i, 0) for i in range(n))


class _DelayLine:
    """Datagrams released after delay + U(0, jitter), or dropped with drop_prob."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.delay_s = 0.0
        self.jitter_s = 0.0
        self.drop_prob = 0.0
        self.blocked = False
        self._q: list = []
        self._n = 0

    def put(self, item, now: float) -> None:
        if self.blocked or (self.drop_prob > 0 and self.rng.random() < self.drop_prob):
            return
        due = now + self.delay_s + (self.rng.random() * self.jitter_s if self.jitter_s else 0.0)
        self._n += 1
        heapq.heappush(self._q, (due, self._n, item))

    def due(self, now: float) -> list:
        out = []
        while self._q and self._q[0][0] <= now:
            out.append(heapq.heappop(self._q)[2])
        return out


class SimHal:
    """The firmware HAL on the emulated world (see grfw/hal.py for the interface)."""

    def __init__(self, world: 'EmulatedVehicle', boot_mono_ns: int):
        self.world = world
        self.link = world.transport
        self.boot_mono_ns = boot_mono_ns

    # clock: µs since boot at the vehicle's crystal rate
    def ticks_us(self) -> int:
        return self.world.vehicle_us_at(self.world.now_ns())

    def ticks_diff(self, a: int, b: int) -> int:
        return a - b

    def motor(self, side: int, duty: float) -> None:
        self.world.duty[side] = max(-1.0, min(1.0, float(duty)))

    def encoder(self, side: int) -> int:
        self.world._advance_plant(self.world.now_s())   # the wheels as they are at this read
        return int(math.floor(self.world.wheel_angle_rad[side] * self.world.counts_per_rad))

    def i2c_read(self, addr: int, reg: int, n: int) -> bytes:
        w = self.world
        if not w.imu_present or addr != 0x68:
            raise OSError(19, 'ENODEV')
        if reg == 0x3B:
            mono_ns = w.now_ns()               # the read instant; the physics is brought to it
            w.note_capture(mono_ns)
            w._advance_plant(mono_ns * 1e-9)
        return w.imu_device.read(reg, n)

    def i2c_write(self, addr: int, reg: int, data: bytes) -> None:
        if not self.world.imu_present or addr != 0x68:
            raise OSError(19, 'ENODEV')
        self.world.imu_device.write(reg, bytes(data))

    def battery_v(self) -> float:
        return self.world.battery_v

    def random_u32(self) -> int:
        return self.world.rng.getrandbits(32)

    def udp_recv(self):
        q = self.world.inbox
        return q.pop(0) if q else None

    def udp_send(self, data: bytes, addr) -> None:
        self.world.outbound.put((bytes(data), addr), self.world.now_s())

    def uart_read(self):
        q = self.world.inbox
        if not q:
            return None
        data = b''.join(d for d, _ in q)
        q.clear()
        return data

    def uart_write(self, data: bytes) -> None:
        self.world.outbound.put((bytes(data), None), self.world.now_s())

    def log(self, text: str) -> None:
        self.world.log.append(text)
        if self.world.verbose:
            print(f'[vehicle] {text}', flush=True)


class EmulatedVehicle:
    """Plant + firmware in one thread at wall time, on UDP (bind_address:port) or a pty."""

    def __init__(self, transport: str = 'udp', bind_address: str = '127.0.0.1', port: int = 0,
                 host_address: str = '127.0.0.1', host_port: int = 8871,
                 robot: str = 'lab_vehicle', membrane: str = 'flat_floor',
                 initial_x_m: float = 0.3, initial_y_m: float = 0.0,
                 initial_yaw_rad: float = math.pi / 2, firmware_config: dict | None = None,
                 battery_v: float = 4.0, drift_ppm: float = 30.0, no_load_radps: float = 40.0,
                 imu_noise: dict | None = None, seed: int = 0, natnet_port: int | None = None,
                 natnet_rate_hz: float = 120.0, truth_rate_hz: float = 50.0,
                 verbose: bool = False, lockstep_rate_hz: float = 0.0,
                 lockstep_clock: tuple[str, int] | None = None,
                 real_time_factor: float = 0.0, lockstep_timeout_s: float = 5.0,
                 truth=None, firmware_robot: str = ''):
        from gr_membrane_model.core.imu_model import ImuNoise, ImuSimulator
        from gr_common.core.paths import resolve_config
        from gr_membrane_model.core.plant import PlantConfig, PlantSim, read_wheel_geometry
        from gr_membrane_model.core.membrane_profile import load_membrane_named
        from gr_membrane_model.core.truth import NOMINAL
        if transport not in ('udp', 'serial'):
            raise ValueError(f'transport must be udp or serial, got {transport!r}')
        if not (lockstep_rate_hz >= 0 and math.isfinite(lockstep_rate_hz)):
            raise ValueError(f'lockstep_rate_hz must be >= 0, got {lockstep_rate_hz!r}')
        if not (real_time_factor >= 0 and math.isfinite(real_time_factor)):
            raise ValueError(f'real_time_factor must be >= 0, got {real_time_factor!r}')
        # lockstep: a virtual clock (ns) that advances one step of 1 / lockstep_rate_hz only
        # once the host commanded the step's instant (see core/vehicle_lockstep.py); it starts
        # at 1 s, so no stamp of the run is 0 ("unstamped")
        self.lockstep = lockstep_rate_hz > 0
        self.lockstep_rate_hz = float(lockstep_rate_hz)
        self.real_time_factor = float(real_time_factor)
        self.lockstep_timeout_s = float(lockstep_timeout_s)
        self._virtual_ns = 1_000_000_000
        self.lockstep_stats = {'steps': 0, 'timeouts': 0, 'command_wait_s': 0.0,
                               'clock_wait_s': 0.0, 'clock_resends': 0}
        self.clock = None
        if lockstep_clock is not None:
            from gr_robot_control.core.vehicle_lockstep import ClockLeader
            self.clock = ClockLeader(tuple(lockstep_clock))
        self.grfw = import_firmware()
        self.transport = transport
        self.verbose = verbose
        self.rng = random.Random(seed)
        self.log: list[str] = []
        self.membrane = load_membrane_named(membrane)
        self.wheels = read_wheel_geometry(resolve_config('robots', robot))
        self._plant_cfg = PlantConfig(mocap_rate_hz=500.0, substeps=1, cmd_timeout_s=1e6,
                                      initial_x_m=initial_x_m, initial_y_m=initial_y_m,
                                      initial_yaw_rad=initial_yaw_rad, imu_rate_hz=0.0)
        self.truth = NOMINAL if truth is None else truth
        # the world: the robot file and the membrane file as the truth makes them differ
        self.plant = PlantSim(self._plant_cfg, self.membrane, self.wheels, self.truth)
        noise = {'accel_noise_mps2': 0.0, 'gyro_noise_radps': 0.0,
                 'accel_bias_mps2': (0.0,) * 3, 'gyro_bias_radps': (0.0,) * 3,
                 'accel_range_mps2': math.inf, 'gyro_range_radps': math.inf, 'seed': seed}
        noise.update(imu_noise or {})
        self.imu_sim = ImuSimulator(self.plant.membrane, ImuNoise(**noise),
                                    mount_rpy_rad=self.truth.imu_mount_rpy_rad)
        self.imu_device = SimMpu6050(self._imu_sample)
        self.imu_present = True
        self.no_load_radps = no_load_radps
        self.drift = drift_ppm * 1e-6
        self.battery_v = battery_v
        self.duty = [0.0, 0.0]
        self.wheel_angle_rad = [0.0, 0.0]
        cfg, problems = self.grfw.config.load(None)
        problems = [p for p in problems if not p.startswith('no config.json')]
        cfg['link'].update({'transport': transport, 'host': host_address,
                            'host_port': host_port})
        if firmware_config:
            over, more = self.grfw.config.load(json.dumps(firmware_config))
            problems += more
            cfg = _deep_update(cfg, firmware_config)
        if problems:
            raise ValueError('firmware config: ' + '; '.join(problems))
        flashed = (read_wheel_geometry(resolve_config('robots', firmware_robot))
                   if firmware_robot else self.wheels)
        cfg['geometry'] = {'wheel_radius_m': flashed.wheel_radius_m,
                           'wheel_separation_m': flashed.wheel_separation_m}
        self.fw_config = cfg
        self.counts_per_rad = cfg['encoders']['counts_per_rev'] / (2 * math.pi)
        self.inbox: list = []
        self.inbound = _DelayLine(self.rng)
        self.outbound = _DelayLine(self.rng)
        self.sock = None
        self.pty_path = None
        if transport == 'udp':
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((bind_address, port))
            self.sock.setblocking(False)
        else:
            import tty
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.pty_path = os.ttyname(self._slave)
        self.lock = threading.Lock()
        self.capture_log: list[tuple[int, int]] = []     # (vehicle µs stamp, host ns)
        self.setpoint_log: list[tuple[int, int, int]] = []   # (seq, cmd_stamp_ns, host rx ns)
        self.truth_rows: list[tuple] = []
        self.truth_period_s = 1.0 / truth_rate_hz
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # host time (time.time_ns, or the host's sim clock = the virtual clock) − this clock
        self._wall_minus_mono = 0 if self.lockstep else time.time_ns() - time.monotonic_ns()
        self._prev_v = 0.0
        self._dv_dt = 0.0
        self.t0_mono = self.now_s()
        self.natnet = None
        if natnet_port is not None:
            from gr_tracking_bridge.core.natnet.emulator import NatNetEmulator
            from gr_tracking_bridge.core.natnet.encoder import BodyDef
            self.natnet = NatNetEmulator((4, 1), bind_address=bind_address,
                                         command_port=natnet_port,
                                         bodies=[BodyDef('gr_robot', 1)],
                                         trajectory=self._natnet_bodies,
                                         # lockstep: one frame per step, sent by the step
                                         rate_hz=0.0 if self.lockstep else natnet_rate_hz,
                                         latency_s=0.004,
                                         client_timeout_s=1e9 if self.lockstep else 5.0)
        self.boots = 0
        self._boot()

    # --- time -----------------------------------------------------------------------------
    def now_ns(self) -> int:
        """This world's clock: time.monotonic_ns(), or the virtual clock in lockstep."""
        return self._virtual_ns if self.lockstep else time.monotonic_ns()

    def now_s(self) -> float:
        return self.now_ns() * 1e-9

    def vehicle_us_at(self, mono_ns: int) -> int:
        return int((mono_ns - self.boot_mono_ns) * (1.0 + self.drift)) // 1000

    def host_ns_of(self, vehicle_us: int) -> int:
        """True host (time.time_ns) instant of a vehicle time stamp of the current boot."""
        ticks = vehicle_us + self.vehicle.boot_ticks   # the firmware's t_us counts from init
        mono = self.boot_mono_ns + ticks * 1000 / (1.0 + self.drift)
        return int(round(mono + self._wall_minus_mono))

    def note_capture(self, mono_ns: int) -> None:
        self.capture_log.append((self.vehicle.t_us, mono_ns + self._wall_minus_mono))
        if len(self.capture_log) > 200000:
            del self.capture_log[:100000]

    # --- world ----------------------------------------------------------------------------
    def _boot(self) -> None:
        self.boot_mono_ns = self.now_ns() - self.rng.randrange(0, 10**9)  # boot phase
        self.duty = [0.0, 0.0]
        self.hal = SimHal(self, self.boot_mono_ns)
        self.vehicle = self.grfw.vehicle.Vehicle(self.hal, self.fw_config)
        self.boots += 1

    def reboot(self) -> None:
        """Power-cycle the microcontroller: new boot id, clock from 0, motors off."""
        with self.lock:
            self.inbox.clear()
            self._boot()

    def _imu_sample(self):
        x, y, yaw, v, _w = (float(a) for a in self.plant.y)
        omega = self.plant.truth().omega_radps
        s = self.imu_sim.sample(x, y, yaw, v, self._dv_dt, omega)
        return tuple(s.linear_acceleration_mps2), tuple(s.angular_velocity_radps)

    def _advance_plant(self, now_mono: float) -> None:
        if self.lockstep:      # exact integer ticks: the plant never runs ahead of the clock
            target_ns = self._virtual_ns - int(round(self.t0_mono * 1e9))
        else:
            target_ns = int((now_mono - self.t0_mono) * 1e9)
        steps = 0
        # a starved emulator catches up by integrating every tick with the duty it held (the
        # real wheels keep turning while the firmware is late); only beyond 5 s does it jump
        while self.plant.t_ns < target_ns and steps < 2500:
            left, right = (d * self.no_load_radps for d in self.duty)
            self.plant.set_wheel_command(left, right, self.plant.t_s)
            v0 = float(self.plant.y[3])
            self.plant.tick()
            dt = self.plant.dt_s
            self._dv_dt = (float(self.plant.y[3]) - v0) / dt
            # the encoders count the true wheels' rotation (true radii and track)
            left_radps, right_radps = self.plant.true_wheel_speeds_radps()
            self.wheel_angle_rad[0] += left_radps * dt
            self.wheel_angle_rad[1] += right_radps * dt
            steps += 1
        if self.plant.t_ns < target_ns:
            self.plant.t_ns = target_ns
        t = self.plant.t_s
        if not self.truth_rows or t - self.truth_rows[-1][0] >= self.truth_period_s - 1e-9:
            tr = self.plant.truth()
            fw = getattr(self, 'vehicle', None)
            sp = fw.sp if fw is not None else (0.0, 0.0)
            # + the setpoints the firmware holds and the realised turn rate: commanded vs
            # realised (v, ω) of the rehearsal's analysis
            self.truth_rows.append((t, tr.x_m, tr.y_m, tr.z_m, tr.yaw_rad, tr.v_mps,
                                    float(sp[0]), float(sp[1]), float(self.plant.y[4])))

    def _natnet_bodies(self, _t_s: float):
        from gr_tracking_bridge.core.natnet.encoder import rigid_body
        with self.lock:      # the truth mocap_latency_s before the frame (unmodelled)
            x, y, z, q = self.plant.shown_pose()
        return [rigid_body(1, (x, y, z), q, 0.0002)]

    def _pump_io(self, now: float) -> None:
        if self.sock is not None:
            while True:
                try:
                    data, addr = self.sock.recvfrom(4096)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                self._note_setpoint(data)
                self.inbound.put((data, addr), now)
            for data, addr in self.outbound.due(now):
                try:
                    self.sock.sendto(data, addr)
                except OSError:
                    pass
        else:
            try:
                data = os.read(self._master, 65536)
            except (BlockingIOError, InterruptedError):
                data = b''
            except OSError:
                data = b''
            if data:
                self.inbound.put((data, None), now)
            for data, _ in self.outbound.due(now):
                try:
                    os.write(self._master, data)
                except (BlockingIOError, OSError):
                    pass
        self.inbox.extend(self.inbound.due(now))

    def _note_setpoint(self, data: bytes) -> None:
        # benchmark / test probe: when did a SETPOINT reach the vehicle's socket (host ns)
        if len(data) == 39 and data[3] == 0x10:
            seq, = struct.unpack_from('<I', data, 4)
            stamp, = struct.unpack_from('<Q', data, 18)
            self.setpoint_log.append((seq, stamp, time.time_ns()))
            if len(self.setpoint_log) > 20000:
                del self.setpoint_log[:10000]

    def run_once(self) -> None:
        now = self.now_s()
        with self.lock:
            self._advance_plant(now)
            self._pump_io(now)
            self.vehicle.step()
            self._pump_io(self.now_s())

    # --- lockstep -------------------------------------------------------------------------
    def _lockstep_step(self) -> bool:
        """One step t_k → t_k+1 of the virtual clock; False when stopped."""
        st = self.lockstep_stats
        step_ns = int(round(1e9 / self.lockstep_rate_hz))
        passes = max(1, int(round(step_ns / 1_000_000)))    # the firmware's ~1 kHz main loop
        t_k = self._virtual_ns
        if self.clock is not None:
            if not self.clock.advance(t_k, self._stop.is_set):
                return False
            st['clock_wait_s'] = self.clock.wait_s
            st['clock_resends'] = self.clock.resends
        with self.lock:
            self._advance_plant(0.0)
        if self.natnet is not None and (self.natnet.multicast or self.natnet.clients):
            t_s = t_k * 1e-9
            self.natnet.send_packet(self.natnet.frame_packet(self._natnet_bodies(t_s), t_s))
            self.natnet.frames_sent += 1
        self._await_command(t_k)
        for i in range(passes):
            self._virtual_ns = t_k + (i + 1) * step_ns // passes
            self.run_once()
        st['steps'] += 1
        return not self._stop.is_set()

    def _await_command(self, t_k: int) -> None:
        """Firmware passes at t_k (frames consumed at that instant) until the firmware holds
        a setpoint commanded at t_k or later. Before the host's first command the clock runs
        on (the vehicle stands); a host silent for lockstep_timeout_s of wall time releases
        the step (counted: lockstep_stats['timeouts'])."""
        self.run_once()
        if not self.vehicle.sp_stamp_ns:
            return
        t0 = time.monotonic()
        try:
            while not self._stop.is_set():
                if self.vehicle.sp_stamp_ns >= t_k - 1000:     # (float stamps: 1 µs slack)
                    return
                if time.monotonic() - t0 > self.lockstep_timeout_s:
                    self.lockstep_stats['timeouts'] += 1
                    return
                self.wait_readable(0.002)
                self.run_once()
        finally:
            self.lockstep_stats['command_wait_s'] += time.monotonic() - t0

    def _run_lockstep(self) -> None:
        wall_next = time.monotonic()
        while not self._stop.is_set():
            try:
                if not self._lockstep_step():
                    return
            except Exception as exc:  # noqa: B902 - the emulator thread reports, keeps going
                self.log.append(f'emulator step failed: {exc!r}')
                if self.verbose:
                    print(f'[emulator] step failed: {exc!r}', file=sys.stderr, flush=True)
                time.sleep(0.01)
            if self.real_time_factor > 0:     # paced: at most real_time_factor × wall rate
                wall_next += 1.0 / (self.lockstep_rate_hz * self.real_time_factor)
                lag = wall_next - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
                elif lag < -1.0:
                    wall_next = time.monotonic()
            elif not self.vehicle.sp_stamp_ns:
                time.sleep(1.0 / self.lockstep_rate_hz)   # before the first command: 1×

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.run_once()
            except Exception as exc:  # noqa: B902 - the emulator thread reports, keeps going
                self.log.append(f'emulator step failed: {exc!r}')
                if self.verbose:
                    print(f'[emulator] step failed: {exc!r}', file=sys.stderr, flush=True)
            time.sleep(0.0008)        # a ~1 kHz main loop, as on the ESP32

    def start(self) -> 'EmulatedVehicle':
        self.t0_mono = self.now_s() - self.plant.t_s
        if self.natnet is not None:
            self.natnet.start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_lockstep if self.lockstep else
                                        self._run, name='vehicle-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.natnet is not None:
            self.natnet.stop()
        if self.clock is not None:
            self.clock.close()
        if self.sock is not None:
            self.sock.close()
        else:
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def address(self) -> tuple[str, int] | None:
        return self.sock.getsockname() if self.sock is not None else None

    @property
    def natnet_port(self) -> int | None:
        return self.natnet.command_port if self.natnet is not None else None

    def wheel_speeds_radps(self) -> tuple[float, float]:
        """The true wheels' rotation rates [rad/s] (what the encoders count)."""
        return self.plant.true_wheel_speeds_radps()

    def wait_readable(self, timeout_s: float) -> None:
        fds = [self.sock] if self.sock is not None else [self._master]
        select.select(fds, [], [], timeout_s)


def speed_loop_delay_s(robot: str = 'lab_vehicle', firmware_config: dict | None = None,
                       command_rate_hz: float = 50.0, no_load_radps: float = 40.0,
                       v_mean_mps: float = 0.19, v_amplitude_mps: float = 0.03,
                       period_s: float = 9.7, firmware: bool = True,
                       duration_s: float = 30.0) -> float:
    """The delay [s] of the realised surface speed behind a slowly varying speed law, its
    setpoints held over each command interval, on the emulated vehicle's actuation: the
    firmware's wheel PI (grfw.pi, the config's gains and rate, encoder counts quantised at
    counts_per_rev) on the emulator's motor model (PlantSim at 500 Hz, the robot file's motor
    lag); with firmware=False, the plant node's actuation (the command to the first-order lag
    directly). The law v_mean + v_amplitude sin(2π t / period) is an orbit's speed profile;
    the delay is the shift L minimising the rms of v_real(t) − v_law(t − L) over the last two
    thirds (to 0.25 ms). It is what the controller's lead_s has to predict. The plant node's
    actuation gives its motor lag + half the command interval (0.03 + 0.01 s at 50 Hz); the
    firmware's PI, whose integral drives the *measured* (differenced, filtered: late) wheel
    speed onto the setpoint, makes the real wheel speed run slightly ahead of the law instead
    (about −9 ms; docs/vehicle_link.md, "The membrane case")."""
    import numpy as np

    from gr_common.core.paths import resolve_config
    from gr_membrane_model.core.plant import PlantConfig, PlantSim, read_wheel_geometry
    from gr_membrane_model.core.membrane_profile import load_membrane_named
    if not (command_rate_hz > 0 and duration_s > 3 * period_s / 2):
        raise ValueError(f'command_rate_hz must be > 0 and duration_s > 1.5 period_s, got '
                         f'{command_rate_hz!r}, {duration_s!r}')
    grfw = import_firmware()
    from grfw.pi import WheelPI
    cfg, _ = grfw.config.load(None)
    if firmware_config:
        cfg = _deep_update(cfg, firmware_config)
    ctl, cpr = cfg['control'], float(cfg['encoders']['counts_per_rev'])
    wheels = read_wheel_geometry(resolve_config('robots', robot))
    rw, b = wheels.wheel_radius_m, wheels.wheel_separation_m
    plant = PlantSim(PlantConfig(mocap_rate_hz=500.0, substeps=1, cmd_timeout_s=1e6,
                                 imu_rate_hz=0.0), load_membrane_named('flat_floor'), wheels)
    pis = [WheelPI(ctl['kp'], ctl['ki'], ctl['ff'], cpr, ctl['speed_filter'])
           for _ in range(2)]
    ctl_dt = 1.0 / ctl['rate_hz']

    def law(t):
        return v_mean_mps + v_amplitude_mps * np.sin(2 * np.pi * t / period_s)
    angle, duty = [0.0, 0.0], [0.0, 0.0]
    n = int(round(duration_s / plant.dt_s))
    t_cmd = t_ctl = -1.0
    sp = 0.0
    ts, vs = np.empty(n), np.empty(n)
    for k in range(n):
        t = plant.t_s
        if t >= t_cmd + 1.0 / command_rate_hz - 1e-9:
            t_cmd, sp = t, float(law(t))
        if not firmware:
            plant.set_command(sp, 0.0, t)
        else:
            if t >= t_ctl + ctl_dt - 1e-9:
                for side in (0, 1):
                    count = int(math.floor(angle[side] * cpr / (2 * math.pi)))
                    duty[side] = pis[side].step(sp / rw, count, ctl_dt if t_ctl >= 0 else 0.0)
                t_ctl = t
            plant.set_wheel_command(duty[0] * no_load_radps, duty[1] * no_load_radps, t)
        plant.tick()
        v, w = float(plant.y[3]), float(plant.y[4])
        angle[0] += (v - w * b / 2) / rw * plant.dt_s
        angle[1] += (v + w * b / 2) / rw * plant.dt_s
        ts[k], vs[k] = plant.t_s, v
    m = ts > duration_s / 3
    shifts = np.arange(-0.05, 0.1, 0.00025)
    rms = [float(np.mean((vs[m] - law(ts[m] - L)) ** 2)) for L in shifts]
    return float(shifts[int(np.argmin(rms))])


def _deep_update(base: dict, over: dict) -> dict:
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _deep_update(base[k], v)
        else:
            base[k] = v
    return base
