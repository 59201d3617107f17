"""Host transports of the vehicle link: the same frames over UDP or a COBS-framed serial line.

`recv(timeout_s)` returns the frames that arrived (raw bytes, not yet decoded) and counts, in
`ignored`, datagrams from any address other than the configured vehicle. Serial goes through
pyserial (USB CDC, a UART adapter or Bluetooth SPP's /dev/rfcomm0, or a pty in the emulator).
"""
from __future__ import annotations

import select
import socket
import struct
import sys

from gr_robot_control.core.vehicle_link import cobs_encode, CobsStream


# Linux <asm-generic/socket.h>: SO_TIMESTAMPNS (= SCM_TIMESTAMPNS) 35; Python 3.11 lacks the name
SO_TIMESTAMPNS = getattr(socket, 'SO_TIMESTAMPNS', 35)
SCM_TIMESTAMPNS = SO_TIMESTAMPNS


class UdpTransport:
    name = 'udp'

    def __init__(self, vehicle_address: str, vehicle_port: int, local_address: str = '127.0.0.1',
                 local_port: int = 0):
        try:
            self.vehicle = (socket.gethostbyname(vehicle_address), int(vehicle_port))
        except OSError as exc:
            raise ValueError(f'vehicle_address {vehicle_address!r} does not resolve: {exc}'
                             ) from None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        # kernel receive stamps (CLOCK_REALTIME, the node clock on hardware): the clock sync's
        # t3 without this process's scheduling delay
        if sys.platform.startswith('linux'):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError:
                pass                  # no stamps: receipt time in Python is used
        try:
            self.sock.bind((local_address, int(local_port)))
        except OSError as exc:
            self.sock.close()
            raise OSError(f'cannot bind {local_address}:{local_port}: {exc}') from None
        self.ignored = 0
        self.last_foreign: tuple | None = None

    @property
    def local(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.vehicle)
        except OSError:
            pass                      # the vehicle is gone: the session notices by timeout

    def recv(self, timeout_s: float) -> list[tuple[bytes, int | None]]:
        """(frame, kernel receive time in ns or None) of every datagram from the vehicle."""
        out = []
        ready, _, _ = select.select([self.sock], [], [], timeout_s)
        while ready:
            try:
                data, anc, _flags, addr = self.sock.recvmsg(4096, 64, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break                 # ICMP port unreachable from a previous send
            if addr != self.vehicle:
                self.ignored += 1
                self.last_foreign = addr
                continue
            rx_ns = None
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SCM_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = struct.unpack_from('@qq', raw)
                    rx_ns = sec * 1_000_000_000 + nsec
            out.append((data, rx_ns))
        return out

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    name = 'serial'

    def __init__(self, port: str, baud_rate: int = 921600):
        import serial
        try:
            self.ser = serial.Serial(port, baud_rate, timeout=0, write_timeout=0.05)
        except (serial.SerialException, ValueError) as exc:
            raise OSError(f'serial_port {port!r}: {exc}') from None
        self.stream = CobsStream()
        self.ignored = 0

    def send(self, frame: bytes) -> None:
        import serial
        try:
            self.ser.write(cobs_encode(frame) + b'\0')
        except (serial.SerialException, OSError):
            pass

    def recv(self, timeout_s: float) -> list[tuple[bytes, int | None]]:
        import serial
        try:
            ready, _, _ = select.select([self.ser.fileno()], [], [], timeout_s)
            if not ready:
                return []
            data = self.ser.read(self.ser.in_waiting or 1)
        except (serial.SerialException, OSError, TypeError):
            return []
        return [(f, None) for f in self.stream.feed(data)]

    @property
    def framing_errors(self) -> int:
        return self.stream.errors

    def close(self) -> None:
        self.ser.close()


def open_transport(config) -> 'UdpTransport | SerialTransport':
    if config.transport == 'serial':
        return SerialTransport(config.serial_port, config.baud_rate)
    return UdpTransport(config.vehicle_address, config.vehicle_port, config.local_address,
                        config.local_port)
