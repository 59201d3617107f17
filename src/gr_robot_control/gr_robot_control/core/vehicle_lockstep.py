"""The lockstep rehearsal's clock channel: the emulated vehicle's virtual time → the host graph.

In a lockstep rehearsal (`gr-demo --vehicle-link udp|serial`, the default `--vehicle-clock
lockstep`) the emulated vehicle owns time. Its physics, its firmware loop and its NatNet stream
advance on a virtual clock, one control period per step, and the host graph runs with
`use_sim_time` on that clock:

    emulator                                   host (the rehearsal process)
    CLOCK t_k  ─────────────────────────────→  every node's clock := t_k, then ACK t_k
    NatNet frame: the pose at t_k  ─────────→  natnet_bridge (stamp t_k) → state → controller
    waits until the firmware holds a        ←  vehicle_link: SETPOINT (cmd stamp t_k), the real
    SETPOINT whose command stamp is ≥ t_k       protocol on UDP or the pty
    t_k → t_k+1 in 1 ms firmware passes (PI, IMU at 200 Hz, telemetry: the real frames)

A stalled process on either side stops the virtual clock instead of the orbit going on without
it, so a busy machine changes how long the rehearsal takes, not its orbit. This channel carries
only the clock (never a setpoint or a sample): one datagram `<4sQ` = magic, t_ns (u64, the
virtual time in ns), answered by the same 12 bytes with the ACK magic. Loopback only.
"""
from __future__ import annotations

import select
import socket
import struct
import threading
import time
from typing import Callable

CLOCK_MAGIC = b'GRCK'
ACK_MAGIC = b'GRCA'
_FMT = '<4sQ'
PACKET_BYTES = struct.calcsize(_FMT)


def clock_packet(t_ns: int, ack: bool = False) -> bytes:
    if not 0 <= int(t_ns) < 2 ** 64:
        raise ValueError(f't_ns must be a u64, got {t_ns!r}')
    return struct.pack(_FMT, ACK_MAGIC if ack else CLOCK_MAGIC, int(t_ns))


def parse_clock_packet(data: bytes) -> tuple[bool, int] | None:
    """(is_ack, t_ns), or None for anything that is not a clock packet."""
    if len(data) != PACKET_BYTES:
        return None
    magic, t_ns = struct.unpack(_FMT, data)
    if magic not in (CLOCK_MAGIC, ACK_MAGIC):
        return None
    return magic == ACK_MAGIC, t_ns


class ClockFollower:
    """Host side: receives CLOCK t_ns, calls on_clock(t_ns) (never backwards), then ACKs.

    The ACK goes out only after on_clock returned, so the emulator sends the pose of t_k only
    once every node's clock reads t_k."""

    def __init__(self, on_clock: Callable[[int], None], bind_address: str = '127.0.0.1',
                 port: int = 0):
        self.on_clock = on_clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind_address, port))
        self.t_ns: int | None = None
        self.steps = 0
        self.bad = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def start(self) -> 'ClockFollower':
        self._thread = threading.Thread(target=self._run, name='lockstep-clock', daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], 0.1)
                if not ready:
                    continue
                data, addr = self.sock.recvfrom(64)
            except OSError:
                if self._stop.is_set():
                    return
                continue
            got = parse_clock_packet(data)
            if got is None or got[0]:
                self.bad += 1
                continue
            t_ns = got[1]
            if self.t_ns is None or t_ns > self.t_ns:
                self.t_ns = t_ns
                self.steps += 1
                try:
                    self.on_clock(t_ns)
                except Exception:  # noqa: B902 - the clock keeps answering
                    self.bad += 1
            try:
                self.sock.sendto(clock_packet(t_ns, ack=True), addr)
            except OSError:
                pass

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.sock.close()


class ClockLeader:
    """Emulator side: `advance(t_ns)` sends CLOCK t_ns to the host and returns once the host
    acknowledged it (resending every resend_s), or False when `stopped()` turned true."""

    def __init__(self, host: tuple[str, int], resend_s: float = 0.5):
        self.host = host
        self.resend_s = resend_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.resends = 0
        self.wait_s = 0.0

    def advance(self, t_ns: int, stopped: Callable[[], bool]) -> bool:
        pkt = clock_packet(t_ns)
        t0 = time.monotonic()
        try:
            while not stopped():
                try:
                    self.sock.sendto(pkt, self.host)
                except OSError:
                    pass            # the host is not (or no longer) there: keep trying
                deadline = time.monotonic() + self.resend_s
                while time.monotonic() < deadline and not stopped():
                    try:
                        ready, _, _ = select.select([self.sock], [], [], 0.05)
                        data = self.sock.recv(64) if ready else None
                    except OSError:      # ICMP port unreachable from a gone host
                        time.sleep(0.05)
                        continue
                    if data is None:
                        continue
                    got = parse_clock_packet(data)
                    if got is not None and got[0] and got[1] >= t_ns:
                        return True
                self.resends += 1
            return False
        finally:
            self.wait_s += time.monotonic() - t0

    def close(self) -> None:
        self.sock.close()
