"""NatNet client: handshake, MODELDEF, unicast/multicast, clock sync, counters, watchdog.

One receive thread blocks in `select()` on the command socket (replies, and unicast frames) and,
in multicast, the data socket, with a short timeout: event-driven, no polling of an idle socket.
Frames go to `on_frame(frame, stamp_ns, receipt_ns)` from that thread; every time is on the
caller's clock `clock_ns()` (the node passes its ROS clock), so `stamp_source` works with any
clock. Nothing raised by decoding or a callback stops the thread: it is counted instead.

Sequence (reference natnet.md §2): NAT_CONNECT (repeated every `connect_retry_s` until a
SERVERINFO arrives) → NAT_REQUEST_MODELDEF → frames; NAT_KEEPALIVE every `keepalive_s` in unicast;
NAT_ECHOREQUEST every `echo_period_s` for the clock model; MODELDEF re-requested when a frame has
params bit 0x02 or an unknown rigid-body id; no packet from the server for `server_timeout_s` →
reconnect. Packets whose source address is not `server_address` are dropped and counted.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, field
import select
import socket
import struct
import threading
import time
from typing import Callable

from . import protocol as p
from .decoder import CountingDecoder, EchoResponse, FrameOfData, ModelDef, ServerInfo
from .encoder import encode_connect, encode_request

STAMP_SOURCES = ('receipt', 'receipt_minus_latency', 'capture')


@dataclass(frozen=True)
class ClientConfig:
    server_address: str = '127.0.0.1'
    local_interface: str = '127.0.0.1'
    multicast: bool = False
    multicast_group: str = p.DEFAULT_MULTICAST_GROUP
    command_port: int = p.DEFAULT_COMMAND_PORT
    data_port: int = p.DEFAULT_DATA_PORT
    version_override: p.Version | None = None
    stamp_source: str = 'receipt'
    keepalive_s: float = 0.5
    echo_period_s: float = 0.5
    connect_retry_s: float = 1.0
    server_timeout_s: float = 2.0
    modeldef_min_interval_s: float = 0.5
    recv_timeout_s: float = 0.05
    rcvbuf_bytes: int = 1 << 20


class EchoClock:
    """Server clock → client clock from NAT_ECHOREQUEST/RESPONSE pairs (Cristian with skew).

    A sample (t0, t2 on the client, T server ticks) says: server time T/f was current at client
    time t2 − RTT/2. Only samples with RTT within `rtt_slack` of the running minimum are kept; the
    skew comes from kept samples ≥ `skew_span_s` apart: t_client = t_ref + (s − s_ref)/(1 + skew).
    """

    def __init__(self, rtt_slack_ns: int = 500_000, skew_span_s: float = 1.0,
                 history: int = 64):
        self.rtt_slack_ns = rtt_slack_ns
        self.skew_span_s = skew_span_s
        self.samples: collections.deque = collections.deque(maxlen=history)
        self.min_rtt_ns: int | None = None
        self.skew = 0.0
        self.accepted = 0
        self.rejected = 0

    @property
    def synced(self) -> bool:
        return bool(self.samples)

    def add(self, t0_ns: int, t2_ns: int, server_ticks: int, frequency_hz: int) -> bool:
        rtt = t2_ns - t0_ns
        if rtt < 0 or not frequency_hz:
            self.rejected += 1
            return False
        if self.min_rtt_ns is None or rtt < self.min_rtt_ns:
            self.min_rtt_ns = rtt
        else:   # let the minimum drift up slowly so a route change is followed
            self.min_rtt_ns += max(1, (rtt - self.min_rtt_ns) // 64)
        if rtt > self.min_rtt_ns + self.rtt_slack_ns:
            self.rejected += 1
            return False
        self.samples.append((t2_ns - rtt // 2, server_ticks / frequency_hz))
        self.accepted += 1
        t_old, s_old = self.samples[0]
        t_new, s_new = self.samples[-1]
        if (t_new - t_old) * 1e-9 >= self.skew_span_s:
            self.skew = (s_new - s_old) / ((t_new - t_old) * 1e-9) - 1.0
        return True

    def to_client_ns(self, server_s: float) -> int | None:
        if not self.samples:
            return None
        t_ref, s_ref = self.samples[-1]
        return t_ref + int(round((server_s - s_ref) / (1.0 + self.skew) * 1e9))


@dataclass
class ClientStats:
    packets: int = 0
    frames: int = 0
    rejected_source: int = 0
    gaps: int = 0                  # frames missing between consecutive frame numbers
    duplicates: int = 0            # repeated or out-of-order frame numbers
    reconnects: int = 0
    connects_sent: int = 0
    modeldef_requests: int = 0
    keepalives_sent: int = 0
    echoes_sent: int = 0
    callback_errors: int = 0
    socket_errors: int = 0
    last_latency_s: float | None = None
    last_frame_number: int | None = None
    extra: dict = field(default_factory=dict)


class NatNetClient:
    """Connects to one NatNet server and delivers decoded frames from a background thread."""

    def __init__(self, config: ClientConfig,
                 on_frame: Callable[[FrameOfData, int, int], None] | None = None,
                 on_model: Callable[[ModelDef], None] | None = None,
                 on_server_info: Callable[[ServerInfo], None] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns,
                 on_log: Callable[[str, str], None] | None = None):
        if config.stamp_source not in STAMP_SOURCES:
            raise ValueError(f'stamp_source must be one of {STAMP_SOURCES}, '
                             f'got {config.stamp_source!r}')
        self.config = config
        self.on_frame = on_frame
        self.on_model = on_model
        self.on_server_info = on_server_info
        self.clock_ns = clock_ns
        self.on_log = on_log or (lambda level, text: None)
        self.decoder = CountingDecoder(config.version_override,
                                       override=config.version_override is not None)
        self.stats = ClientStats()
        self.echo_clock = EchoClock()
        self.server_info: ServerInfo | None = None
        self.names_by_id: dict[int, str] = {}
        self.connected = False
        self._server_ip = socket.gethostbyname(config.server_address)
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_rx = 0.0
        self._last_connect = -1e9
        self._last_keepalive = -1e9
        self._last_echo = -1e9
        self._last_modeldef = -1e9
        self._modeldef_pending = False

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        self._open_sockets()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='natnet-rx', daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._cmd is not None and self.connected:
            try:
                self._send(encode_request(p.NAT_DISCONNECT))
            except OSError:
                pass
        self._close_sockets()

    @property
    def command_socket_address(self) -> tuple[str, int] | None:
        return self._cmd.getsockname() if self._cmd is not None else None

    def _open_sockets(self) -> None:
        cfg = self.config
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.rcvbuf_bytes)
        cmd.bind((cfg.local_interface, 0))
        self._cmd = cmd
        if cfg.multicast:
            data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            data.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.rcvbuf_bytes)
            try:    # Linux: binding the group address receives only that group's datagrams
                data.bind((cfg.multicast_group, cfg.data_port))
            except OSError:
                data.bind(('', cfg.data_port))
            mreq = socket.inet_aton(cfg.multicast_group) + socket.inet_aton(cfg.local_interface)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            self._data = data

    def _close_sockets(self) -> None:
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    # ---------------------------------------------------------------- sending
    def _send(self, packet: bytes) -> None:
        self._cmd.sendto(packet, (self._server_ip, self.config.command_port))

    def send_command(self, text: str) -> None:
        """A NAT_REQUEST string command (e.g. 'FrameRate'); the reply arrives as a Response."""
        self._send(encode_request(p.NAT_REQUEST, text))

    def request_modeldef(self) -> None:
        self._modeldef_pending = False
        self._last_modeldef = time.monotonic()
        self.stats.modeldef_requests += 1
        self._send(encode_request(p.NAT_REQUEST_MODELDEF))

    def _periodic(self, now: float) -> None:
        cfg = self.config
        if not self.connected:
            if now - self._last_connect >= cfg.connect_retry_s:
                self._last_connect = now
                self.stats.connects_sent += 1
                self._send(encode_connect(cfg.version_override))
            return
        if now - self._last_rx > cfg.server_timeout_s:
            self.stats.reconnects += 1
            self.connected = False
            self.on_log('warn', f'no packet from NatNet server {cfg.server_address} for '
                        f'{cfg.server_timeout_s:.1f} s: reconnecting (is Motive streaming, on '
                        f'{"multicast" if cfg.multicast else "unicast"}, to this interface?)')
            self._last_connect = -1e9
            return
        if self._modeldef_pending and now - self._last_modeldef >= cfg.modeldef_min_interval_s:
            self.request_modeldef()
        if not cfg.multicast and now - self._last_keepalive >= cfg.keepalive_s:
            self._last_keepalive = now
            self.stats.keepalives_sent += 1
            self._send(encode_request(p.NAT_KEEPALIVE))
        if cfg.echo_period_s > 0 and now - self._last_echo >= cfg.echo_period_s:
            self._last_echo = now
            self.stats.echoes_sent += 1
            self._send(p.packet(p.NAT_ECHOREQUEST, struct.pack('<Q', self.clock_ns()
                                                               & (2**64 - 1))))

    # ---------------------------------------------------------------- receiving
    def _run(self) -> None:
        cfg = self.config
        socks = [s for s in (self._cmd, self._data) if s is not None]
        while not self._stop.is_set():
            try:
                self._periodic(time.monotonic())
                ready, _, _ = select.select(socks, [], [], cfg.recv_timeout_s)
                for s in ready:
                    data, addr = s.recvfrom(p.RECV_BUFFER_BYTES)
                    self.handle_packet(data, addr, self.clock_ns())
            except OSError as exc:
                self.stats.socket_errors += 1
                self.on_log('warn', f'NatNet socket error: {exc}')
                time.sleep(0.1)

    def handle_packet(self, data: bytes, addr: tuple[str, int], receipt_ns: int) -> None:
        """One datagram from `addr` received at `receipt_ns` (public for replay and tests)."""
        if addr[0] != self._server_ip:
            self.stats.rejected_source += 1
            return
        self.stats.packets += 1
        self._last_rx = time.monotonic()
        msg = self.decoder.decode(data)
        if msg is None:
            return
        try:
            if isinstance(msg, FrameOfData):
                self._handle_frame(msg, receipt_ns)
            elif isinstance(msg, ServerInfo):
                self._handle_server_info(msg)
            elif isinstance(msg, ModelDef):
                self.names_by_id = msg.names_by_id()
                if self.on_model is not None:
                    self.on_model(msg)
            elif isinstance(msg, EchoResponse):
                f = self.server_info.clock_frequency_hz if self.server_info else None
                self.echo_clock.add(msg.client_stamp, receipt_ns, msg.server_ticks, f or 0)
        except Exception as exc:  # noqa: BLE001 - a callback must not kill the receive thread
            self.stats.callback_errors += 1
            self.on_log('error', f'NatNet callback raised {type(exc).__name__}: {exc}')

    def _handle_server_info(self, info: ServerInfo) -> None:
        first = not self.connected
        self.server_info = info
        self.connected = True
        if first:
            self.stats.last_frame_number = None     # a restarted server counts from anew
            self.on_log('info', f'connected to {info.app_name!r} NatNet '
                        f'{info.version[0]}.{info.version[1]} at {self.config.server_address}'
                        f' (decoding as {self.decoder.version[0]}.{self.decoder.version[1]})')
            self.request_modeldef()
            self._check_transport(info)
        if self.on_server_info is not None:
            self.on_server_info(info)

    def _check_transport(self, info: ServerInfo) -> None:
        """Say so when Motive's streaming settings cannot reach this client."""
        cfg = self.config
        if info.is_multicast is None:
            return
        if info.is_multicast != cfg.multicast:
            self.on_log('warn', f'Motive streams {"multicast" if info.is_multicast else "unicast"}'
                        f' but transport is {"multicast" if cfg.multicast else "unicast"}: '
                        f'no frames will arrive until they match')
        elif cfg.multicast and (info.data_port != cfg.data_port
                                or info.multicast_group != cfg.multicast_group):
            self.on_log('warn', f'Motive streams to {info.multicast_group}:{info.data_port}, '
                        f'this client listens on {cfg.multicast_group}:{cfg.data_port}')

    def _handle_frame(self, frame: FrameOfData, receipt_ns: int) -> None:
        st = self.stats
        st.frames += 1
        last = st.last_frame_number
        if last is not None:
            d = frame.frame_number - last
            if d <= 0:
                st.duplicates += 1
                return
            st.gaps += d - 1
        st.last_frame_number = frame.frame_number
        if self.connected and (frame.models_changed or any(
                rb.id not in self.names_by_id for rb in frame.rigid_bodies)):
            self._modeldef_pending = True       # sent by _periodic, at most every min interval
        f = self.server_info.clock_frequency_hz if self.server_info else None
        latency = frame.latency_s(f)
        st.last_latency_s = latency
        stamp = receipt_ns
        source = self.config.stamp_source
        if source == 'capture' and f and frame.complete and self.echo_clock.synced:
            stamp = self.echo_clock.to_client_ns(frame.mid_exposure_ticks / f)
        elif source != 'receipt' and latency is not None:
            stamp = receipt_ns - int(latency * 1e9)
        if self.on_frame is not None:
            self.on_frame(frame, stamp, receipt_ns)
