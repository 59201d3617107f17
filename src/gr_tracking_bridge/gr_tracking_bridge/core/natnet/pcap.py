"""pcap / pcapng reader yielding UDP datagrams (IPv4, with fragment reassembly). No dependencies.

Link types: Ethernet (1, with 802.1Q tags), BSD loopback/NULL (0), raw IPv4 (101, 228), Linux
cooked SLL (113) and SLL2 (276). pcap in either byte order, micro- or nanosecond stamps; pcapng
section/interface/enhanced/simple/obsolete-packet blocks, per-interface `if_tsresol`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import socket
import struct
from typing import Iterator

PCAP_MAGICS = {b'\xd4\xc3\xb2\xa1': ('<', 1e-6), b'\xa1\xb2\xc3\xd4': ('>', 1e-6),
               b'\x4d\x3c\xb2\xa1': ('<', 1e-9), b'\xa1\xb2\x3c\x4d': ('>', 1e-9)}
PCAPNG_SHB = 0x0A0D0D0A


class PcapError(ValueError):
    """The file is not a capture this reader understands, or is cut short."""


@dataclass(frozen=True)
class UdpDatagram:
    t_s: float
    src: tuple[str, int]
    dst: tuple[str, int]
    payload: bytes


def is_capture(head: bytes) -> bool:
    return head[:4] in PCAP_MAGICS or (len(head) >= 4 and
                                       struct.unpack('<I', head[:4])[0] == PCAPNG_SHB)


def read_udp(path: str | Path) -> Iterator[UdpDatagram]:
    """Every UDP/IPv4 datagram in a pcap or pcapng file, in file order."""
    data = Path(path).read_bytes()
    frames = _pcap_frames(data) if data[:4] in PCAP_MAGICS else _pcapng_frames(data)
    reasm = _Reassembler()
    for t_s, linktype, frame in frames:
        ip = _ip_payload(linktype, frame)
        if ip is None:
            continue
        dgram = reasm.add(t_s, ip)
        if dgram is not None:
            yield dgram


def _pcap_frames(data: bytes):
    endian, unit = PCAP_MAGICS[data[:4]]
    if len(data) < 24:
        raise PcapError('pcap global header cut short')
    linktype = struct.unpack_from(endian + 'I', data, 20)[0] & 0x0FFFFFFF
    o = 24
    rec = struct.Struct(endian + 'IIII')
    while o + 16 <= len(data):
        sec, frac, incl, _orig = rec.unpack_from(data, o)
        o += 16
        if o + incl > len(data):
            break                       # a capture cut mid-packet: keep what came before
        yield sec + frac * unit, linktype, data[o:o + incl]
        o += incl


def _pcapng_frames(data: bytes):
    o = 0
    endian = '<'
    interfaces: list[tuple[int, float]] = []
    while o + 12 <= len(data):
        btype = struct.unpack_from(endian + 'I', data, o)[0]
        if btype == PCAPNG_SHB:
            bom = data[o + 8:o + 12]
            endian = '<' if bom == b'\x4d\x3c\x2b\x1a' else '>'
            interfaces = []
        blen = struct.unpack_from(endian + 'I', data, o + 4)[0]
        if blen < 12 or o + blen > len(data):
            break
        body = data[o + 8:o + blen - 4]
        if btype == 1:                                  # interface description
            linktype = struct.unpack_from(endian + 'H', body, 0)[0]
            interfaces.append((linktype, _tsresol(body[8:], endian)))
        elif btype == 6 and len(body) >= 20:            # enhanced packet
            iface, hi, lo, cap, _orig = struct.unpack_from(endian + 'IIIII', body, 0)
            if iface < len(interfaces):
                linktype, res = interfaces[iface]
                yield ((hi << 32) | lo) * res, linktype, body[20:20 + cap]
        elif btype == 3 and len(body) >= 4 and interfaces:   # simple packet
            linktype, _res = interfaces[0]
            yield 0.0, linktype, body[4:]
        elif btype == 2 and len(body) >= 20:            # obsolete packet block
            iface, _drops, hi, lo, cap, _orig = struct.unpack_from(endian + 'HHIIII', body, 0)
            if iface < len(interfaces):
                linktype, res = interfaces[iface]
                yield ((hi << 32) | lo) * res, linktype, body[20:20 + cap]
        o += blen


def _tsresol(options: bytes, endian: str) -> float:
    o = 0
    while o + 4 <= len(options):
        code, length = struct.unpack_from(endian + 'HH', options, o)
        if code == 0:
            break
        if code == 9 and length >= 1:
            v = options[o + 4]
            return 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
        o += 4 + ((length + 3) & ~3)
    return 1e-6


def _ip_payload(linktype: int, frame: bytes) -> bytes | None:
    """The IPv4 packet inside a link-layer frame, or None."""
    if linktype == 1:                       # Ethernet
        o, ethertype = 14, struct.unpack_from('>H', frame, 12)[0] if len(frame) >= 14 else 0
        while ethertype in (0x8100, 0x88A8) and len(frame) >= o + 4:
            ethertype = struct.unpack_from('>H', frame, o + 2)[0]
            o += 4
        return frame[o:] if ethertype == 0x0800 else None
    if linktype == 0:                       # BSD loopback: 4-byte host-order family
        if len(frame) < 4:
            return None
        fam = struct.unpack_from('<I', frame, 0)[0]
        if fam not in (2, 0x02000000):
            return None
        return frame[4:]
    if linktype in (101, 228, 12, 14):      # raw IP
        return frame if frame[:1] and frame[0] >> 4 == 4 else None
    if linktype == 113:                     # Linux SLL
        if len(frame) < 16 or struct.unpack_from('>H', frame, 14)[0] != 0x0800:
            return None
        return frame[16:]
    if linktype == 276:                     # Linux SLL2
        if len(frame) < 20 or struct.unpack_from('>H', frame, 0)[0] != 0x0800:
            return None
        return frame[20:]
    return None


class _Reassembler:
    """IPv4 → UDP, reassembling fragments (large NatNet frames exceed the MTU)."""

    def __init__(self):
        self.pending: dict[tuple, dict[int, bytes]] = {}
        self.last: dict[tuple, int] = {}

    def add(self, t_s: float, ip: bytes) -> UdpDatagram | None:
        if len(ip) < 20 or ip[0] >> 4 != 4:
            return None
        ihl = (ip[0] & 0x0F) * 4
        total = struct.unpack_from('>H', ip, 2)[0]
        ident, flags_frag = struct.unpack_from('>HH', ip, 4)
        proto = ip[9]
        if proto != 17 or ihl < 20 or len(ip) < ihl:
            return None
        body = ip[ihl:total] if total >= ihl else ip[ihl:]
        src, dst = socket.inet_ntoa(ip[12:16]), socket.inet_ntoa(ip[16:20])
        more = bool(flags_frag & 0x2000)
        offset = (flags_frag & 0x1FFF) * 8
        if more or offset:
            key = (src, dst, ident)
            parts = self.pending.setdefault(key, {})
            parts[offset] = body
            if not more:
                self.last[key] = offset + len(body)
            if key not in self.last:
                return None
            buf, o = [], 0
            while o in parts:
                buf.append(parts[o])
                o += len(parts[o])
            if o != self.last[key]:
                return None
            del self.pending[key], self.last[key]
            body = b''.join(buf)
            if len(self.pending) > 256:
                self.pending.clear()
                self.last.clear()
        if len(body) < 8:
            return None
        sport, dport, ulen = struct.unpack_from('>HHH', body, 0)
        payload = body[8:ulen] if 8 <= ulen <= len(body) else body[8:]
        return UdpDatagram(t_s, (src, sport), (dst, dport), payload)
