"""The natnet_bridge node's parameter schema: names, defaults, bounds, descriptions with units."""
from __future__ import annotations

from dataclasses import dataclass, field, fields
import ipaddress
import math
from typing import Any, Mapping

from . import protocol as p
from .client import ClientConfig, STAMP_SOURCES
from .frames import MembraneCalibration, UP_AXES

TRANSPORTS = ('multicast', 'unicast')


def _f(default, description, *, lo=None, hi=None, choices=None, runtime=False):
    return field(default=default, metadata={'description': description, 'lo': lo, 'hi': hi,
                                            'choices': choices, 'runtime': runtime})


def _checked_fields(cls, values: Mapping[str, Any]) -> dict:
    """Type, bounds and choices of every given field of a schema dataclass."""
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f'unknown parameter {unknown[0]!r}')
    kwargs = {}
    for name, f in known.items():
        if name not in values:
            continue
        v = values[name]
        typ = type(f.default)
        if typ is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if typ is str and name.startswith('version') and isinstance(v, (int, float)) \
                and not isinstance(v, bool):
            v = f'{v:.1f}' if isinstance(v, int) else repr(float(v))   # YAML `4.1` → '4.1'
        if typ is bool and not isinstance(v, bool):
            raise ValueError(f'{name} must be true or false, got {v!r}')
        if typ in (int, float) and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f'{name} must be a number, got {v!r}')
        if typ is int and not isinstance(v, int):
            raise ValueError(f'{name} must be an integer, got {v!r}')
        if typ is str and not isinstance(v, str):
            raise ValueError(f'{name} must be a string, got {v!r}')
        md = f.metadata
        if typ is float and not math.isfinite(v):
            raise ValueError(f'{name} must be finite, got {v!r}')
        if md['lo'] is not None and v < md['lo']:
            raise ValueError(f'{name} must be >= {md["lo"]}, got {v!r}')
        if md['hi'] is not None and v > md['hi']:
            raise ValueError(f'{name} must be <= {md["hi"]}, got {v!r}')
        if md['choices'] is not None and v not in md['choices']:
            raise ValueError(f'{name} must be one of {md["choices"]}, got {v!r}')
        kwargs[name] = v
    return kwargs


def _check_ipv4(name: str, value: str) -> None:
    try:
        ipaddress.IPv4Address(value)
    except ValueError:
        raise ValueError(f'{name} must be an IPv4 address, got {value!r}') from None


@dataclass(frozen=True)
class BridgeConfig:
    server_address: str = _f('127.0.0.1', 'IPv4 address of the Motive host; packets from any '
                             'other address are dropped')
    local_interface: str = _f('127.0.0.1', "IPv4 address of this host's NIC on the Motive "
                              'network (multicast join and command socket)')
    transport: str = _f('unicast', "multicast | unicast; must match Motive's Transmission "
                        'Type or no data arrives', choices=TRANSPORTS)
    multicast_group: str = _f(p.DEFAULT_MULTICAST_GROUP, 'multicast group Motive streams to')
    command_port: int = _f(p.DEFAULT_COMMAND_PORT, 'Motive command port (UDP)', lo=1, hi=65535)
    data_port: int = _f(p.DEFAULT_DATA_PORT, 'Motive data port (UDP, multicast)', lo=1,
                        hi=65535)
    version_override: str = _f('', 'decode as this NatNet version MAJOR.MINOR instead of the '
                               'one SERVERINFO reports; empty = from SERVERINFO')
    up_axis: str = _f('y', 'Motive streaming Up Axis: y (Motive default) or z', choices=UP_AXES,
                      runtime=True)
    membrane_origin_x_m: float = _f(0.0, 'membrane centre in the Z-up mocap world, x (m)',
                                    lo=-100.0, hi=100.0, runtime=True)
    membrane_origin_y_m: float = _f(0.0, 'membrane centre in the Z-up mocap world, y (m)',
                                    lo=-100.0, hi=100.0, runtime=True)
    membrane_origin_z_m: float = _f(0.0, 'membrane rim height in the Z-up mocap world, z (m)',
                                    lo=-100.0, hi=100.0, runtime=True)
    membrane_yaw_rad: float = _f(0.0, 'yaw of the membrane x axis in the Z-up mocap world (rad)',
                                 lo=-math.pi, hi=math.pi, runtime=True)
    calibration_body: str = _f('', 'rigid body placed at the membrane centre, x along membrane '
                               'x; when set it replaces the origin/yaw parameters')
    calibration_samples: int = _f(30, 'valid calibration-body frames averaged before the frame '
                                  'is fixed', lo=1, hi=10000)
    vehicle_body: str = _f('robot', 'Motive rigid-body name of the vehicle, published on '
                           'mocap/pose', runtime=True)
    publish_other_bodies: bool = _f(True, 'publish every other body on mocap/<name>/pose')
    frame_id: str = _f('membrane', 'header.frame_id of every pose')
    stamp_source: str = _f('receipt', 'receipt | receipt_minus_latency | capture (echo clock '
                           'sync)', choices=STAMP_SOURCES)
    staleness_timeout_s: float = _f(0.5, 'a body not validly tracked for this long is reported '
                                    'stale (s)', lo=0.01, hi=60.0, runtime=True)
    server_timeout_s: float = _f(2.0, 'no packet from the server for this long: reconnect (s)',
                                 lo=0.1, hi=60.0)
    keepalive_s: float = _f(0.5, 'unicast keepalive period (s); Motive needs <= 1 s', lo=0.05,
                            hi=1.0)
    echo_period_s: float = _f(0.5, 'clock-sync echo period (s); 0 = off', lo=0.0, hi=10.0)
    diagnostics_period_s: float = _f(1.0, '/diagnostics and staleness check period (s)',
                                     lo=0.1, hi=60.0)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'BridgeConfig':
        """Build and validate; ValueError('<field> must be ..., got <value>') otherwise."""
        cfg = cls(**_checked_fields(cls, values))
        for name in ('server_address', 'local_interface', 'multicast_group'):
            _check_ipv4(name, getattr(cfg, name))
        if not ipaddress.IPv4Address(cfg.multicast_group).is_multicast:
            raise ValueError(f'multicast_group must be a multicast address, got '
                             f'{cfg.multicast_group!r}')
        if cfg.version_override:
            v = p.parse_version(cfg.version_override)
            if v < (3, 0):
                raise ValueError(f'version_override must be >= 3.0, got '
                                 f'{cfg.version_override!r}')
        if not cfg.frame_id:
            raise ValueError("frame_id must be non-empty, got ''")
        return cfg

    @classmethod
    def field_specs(cls):
        """(name, default, metadata) per parameter, for the node's descriptors."""
        return [(f.name, f.default, f.metadata) for f in fields(cls)]

    def client_config(self) -> ClientConfig:
        return ClientConfig(
            server_address=self.server_address, local_interface=self.local_interface,
            multicast=self.transport == 'multicast', multicast_group=self.multicast_group,
            command_port=self.command_port, data_port=self.data_port,
            version_override=(p.parse_version(self.version_override)
                              if self.version_override else None),
            stamp_source=self.stamp_source, keepalive_s=self.keepalive_s,
            echo_period_s=self.echo_period_s, server_timeout_s=self.server_timeout_s)

    def calibration(self) -> MembraneCalibration:
        return MembraneCalibration((self.membrane_origin_x_m, self.membrane_origin_y_m,
                                    self.membrane_origin_z_m), self.membrane_yaw_rad)


def sanitise_name(name: str) -> str:
    """A Motive body name as a ROS topic token: [A-Za-z0-9_], not starting with a digit."""
    out = ''.join(c if (c.isascii() and c.isalnum()) or c == '_' else '_' for c in name)
    out = out.strip('_') or 'body'
    while '__' in out:
        out = out.replace('__', '_')
    return ('b' + out) if out[0].isdigit() else out


EMULATOR_SOURCES = ('ground_truth', 'pose')


@dataclass(frozen=True)
class EmulatorConfig:
    """The natnet_emulator node: serve NatNet from a pose topic (hardware-mode rehearsal)."""

    bind_address: str = _f('127.0.0.1', 'address the emulated Motive serves on')
    command_port: int = _f(p.DEFAULT_COMMAND_PORT, 'command port (UDP); 0 = any free port',
                           lo=0, hi=65535)
    transport: str = _f('unicast', 'multicast | unicast', choices=TRANSPORTS)
    multicast_group: str = _f(p.DEFAULT_MULTICAST_GROUP, 'multicast group (TTL 0)')
    data_port: int = _f(p.DEFAULT_DATA_PORT, 'multicast data port (UDP)', lo=1, hi=65535)
    version: str = _f('4.1', 'NatNet version streamed', choices=tuple(
        f'{a}.{b}' for a, b in p.SUPPORTED_VERSIONS))
    rate_hz: float = _f(120.0, 'frame rate (Hz)', lo=1.0, hi=1000.0)
    source: str = _f('ground_truth', 'ground_truth (nav_msgs/Odometry) | pose (PoseStamped)',
                     choices=EMULATOR_SOURCES)
    input_topic: str = _f('sim/ground_truth', 'topic the body pose comes from (membrane frame)')
    body_name: str = _f('robot', 'rigid-body name in MODELDEF')
    body_id: int = _f(1, 'rigid-body streaming id', lo=0, hi=2**31 - 1)
    up_axis: str = _f('y', 'Up Axis of the served stream', choices=UP_AXES)
    latency_s: float = _f(0.004, 'emulated camera + Motive latency (s)', lo=0.0, hi=1.0)
    input_timeout_s: float = _f(0.5, 'no input for this long: the body is streamed as lost (s)',
                                lo=0.01, hi=60.0)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'EmulatorConfig':
        cfg = cls(**_checked_fields(cls, values))
        _check_ipv4('bind_address', cfg.bind_address)
        _check_ipv4('multicast_group', cfg.multicast_group)
        if not cfg.input_topic:
            raise ValueError("input_topic must be non-empty, got ''")
        return cfg

    @classmethod
    def field_specs(cls):
        return [(f.name, f.default, f.metadata) for f in fields(cls)]
