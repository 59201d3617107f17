"""A NatNet server on UDP for tests, rehearsals and replays (reference natnet.md §2).

It answers NAT_CONNECT with SERVERINFO, NAT_REQUEST_MODELDEF with MODELDEF, NAT_ECHOREQUEST with
ECHORESPONSE (its own tick clock), NAT_REQUEST 'FrameRate' with a float, other requests with
NAT_UNRECOGNIZED_REQUEST, and streams frames of the selected version at `rate_hz`, either unicast
to every client that connected and keeps sending keepalives (from its command socket, like Motive)
or multicast to (group, data_port). Frame contents come from `trajectory(t_s)` → rigid bodies, or
from the latest `push(bodies)`. `send_packet()` sends raw packets (captures) to the clients.
"""
from __future__ import annotations

import select
import socket
import struct
import threading
import time
from typing import Callable, Sequence

from . import protocol as p
from .decoder import RigidBody
from .encoder import (BodyDef, encode_echo_response, encode_frame, encode_modeldef,
                      encode_server_info, FrameExtras)


class NatNetEmulator:
    """Serve NatNet `version` on `bind_address:command_port` (0 = pick a free port)."""

    def __init__(self, version: p.Version = (4, 1), bind_address: str = '127.0.0.1',
                 command_port: int = 0, bodies: Sequence[BodyDef] = (),
                 trajectory: Callable[[float], Sequence[RigidBody]] | None = None,
                 rate_hz: float = 120.0, multicast: bool = False,
                 multicast_group: str = p.DEFAULT_MULTICAST_GROUP,
                 data_port: int = p.DEFAULT_DATA_PORT, clock_frequency_hz: int = 10_000_000,
                 latency_s: float = 0.004, extras: bool = True, client_timeout_s: float = 5.0,
                 clock_offset_s: float = 1000.0, multicast_ttl: int = 0):
        self.version = (int(version[0]), int(version[1]))
        self.bind_address = bind_address
        self.bodies = list(bodies)
        self.trajectory = trajectory
        self.rate_hz = float(rate_hz)
        self.multicast = multicast
        self.multicast_group = multicast_group
        self.data_port = data_port
        self.clock_frequency_hz = int(clock_frequency_hz)
        self.latency_s = latency_s
        self.extras = extras
        self.client_timeout_s = client_timeout_s
        self.clock_offset_s = clock_offset_s
        self.frame_number = 0
        self.modeldef_raw: bytes | None = None     # replay: serve the capture's own MODELDEF
        self.frames_sent = 0
        self.requests: dict[int, int] = {}
        self.clients: dict[tuple[str, int], float] = {}     # address -> last heard (monotonic)
        self._pushed: list[RigidBody] = []
        self._models_changed = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self.sock.bind((bind_address, command_port))
        if multicast:
            self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                 socket.inet_aton(bind_address))
            self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL,
                                 int(multicast_ttl))   # 0: never leaves this host
        self._thread: threading.Thread | None = None

    @property
    def command_port(self) -> int:
        return self.sock.getsockname()[1]

    # ------------------------------------------------------------------ control
    def start(self) -> 'NatNetEmulator':
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='natnet-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def push(self, bodies: Sequence[RigidBody]) -> None:
        """The rigid bodies of the next frames (when no trajectory is set)."""
        with self._lock:
            self._pushed = list(bodies)

    def set_bodies(self, bodies: Sequence[BodyDef]) -> None:
        """Change the model; the next frame carries params 0x02 (tracked-model list changed)."""
        with self._lock:
            self.bodies = list(bodies)
            self._models_changed = True

    def ticks(self) -> int:
        """The emulated Motive host clock (ticks at clock_frequency_hz)."""
        return int((time.monotonic() - self._t0 + self.clock_offset_s) * self.clock_frequency_hz)

    def server_info_packet(self) -> bytes:
        return encode_server_info(self.version, clock_frequency_hz=self.clock_frequency_hz,
                                  data_port=self.data_port, is_multicast=self.multicast,
                                  multicast_group=self.multicast_group)

    def modeldef_packet(self) -> bytes:
        if self.modeldef_raw is not None:
            return self.modeldef_raw
        return encode_modeldef(self.bodies, self.version)

    def frame_packet(self, bodies: Sequence[RigidBody], t_s: float) -> bytes:
        """The next frame (frame number advances)."""
        self.frame_number += 1
        tx = self.ticks()
        mid = tx - int(self.latency_s * self.clock_frequency_hz)
        params = 0
        with self._lock:
            if self._models_changed:
                params |= p.FRAME_MODELS_CHANGED
                self._models_changed = False
        extras = FrameExtras.populated(self.frame_number) if self.extras else None
        return encode_frame(self.frame_number, bodies, self.version, timestamp_s=t_s,
                            mid_exposure_ticks=mid, data_received_ticks=(mid + tx) // 2,
                            transmit_ticks=tx, params=params, extras=extras)

    def send_packet(self, packet: bytes) -> None:
        """Send one raw packet to the stream's destinations (multicast group or clients)."""
        if self.multicast:
            self.sock.sendto(packet, (self.multicast_group, self.data_port))
            return
        now = time.monotonic()
        for addr, last in list(self.clients.items()):
            if now - last > self.client_timeout_s:
                self.clients.pop(addr, None)      # no keepalive: Motive drops the client too
                continue
            try:
                self.sock.sendto(packet, addr)
            except OSError:
                pass

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        period = 1.0 / self.rate_hz if self.rate_hz > 0 else None
        next_frame = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = 0.05 if period is None else max(0.0, min(0.05, next_frame - now))
            try:
                ready, _, _ = select.select([self.sock], [], [], timeout)
                if ready:
                    data, addr = self.sock.recvfrom(p.RECV_BUFFER_BYTES)
                    self._handle_request(data, addr)
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if period is not None and time.monotonic() >= next_frame:
                next_frame += period
                if next_frame < time.monotonic() - 1.0:
                    next_frame = time.monotonic()       # fell far behind: do not burst
                if self.multicast or self.clients:
                    self._stream_one()

    def _stream_one(self) -> None:
        t_s = time.monotonic() - self._t0
        if self.trajectory is not None:
            bodies = list(self.trajectory(t_s))
        else:
            with self._lock:
                bodies = list(self._pushed)
        self.send_packet(self.frame_packet(bodies, t_s))
        self.frames_sent += 1

    def _handle_request(self, data: bytes, addr: tuple[str, int]) -> None:
        if len(data) < 4:
            return
        message_id, _n = p.HEADER.unpack_from(data, 0)
        self.requests[message_id] = self.requests.get(message_id, 0) + 1
        reply = None
        if message_id == p.NAT_CONNECT:
            self.clients[addr] = time.monotonic()
            reply = self.server_info_packet()
        elif message_id == p.NAT_KEEPALIVE:
            if addr in self.clients:
                self.clients[addr] = time.monotonic()
        elif message_id == p.NAT_DISCONNECT:
            self.clients.pop(addr, None)
        elif message_id == p.NAT_REQUEST_MODELDEF:
            with self._lock:
                reply = self.modeldef_packet()
        elif message_id == p.NAT_ECHOREQUEST and len(data) >= 12:
            (stamp,) = struct.unpack_from('<Q', data, 4)
            reply = encode_echo_response(stamp, self.ticks())
        elif message_id == p.NAT_REQUEST:
            text = data[4:].split(b'\0', 1)[0].decode('ascii', errors='replace')
            if text == 'FrameRate':
                reply = p.packet(p.NAT_RESPONSE, struct.pack('<f', self.rate_hz))
            else:
                reply = p.packet(p.NAT_UNRECOGNIZED_REQUEST)
        else:
            reply = p.packet(p.NAT_UNRECOGNIZED_REQUEST)
        if reply is not None:
            try:
                self.sock.sendto(reply, addr)
            except OSError:
                pass
