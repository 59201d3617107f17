"""NatNet parameter files load into their schemas; bad values are refused with exact wording."""
from __future__ import annotations

from pathlib import Path
import subprocess
import sys

from gr_tracking_bridge.core.natnet.bridge_config import (BridgeConfig, EmulatorConfig,
                                                          sanitise_name)
from gr_tracking_bridge.core.natnet.frames import from_z_up, to_z_up
import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.mark.parametrize('name,schema', [('natnet_bridge.yaml', BridgeConfig),
                                         ('natnet_emulator.yaml', EmulatorConfig)])
def test_parameter_file_loads_into_its_schema(name, schema):
    params = yaml.safe_load((CONFIG / name).read_text())['/**']['ros__parameters']
    cfg = schema.from_mapping(params)
    assert {f for f, _d, _m in schema.field_specs()} == set(params)
    if schema is BridgeConfig:
        assert (cfg.multicast_group, cfg.command_port, cfg.data_port) == (
            '239.255.42.99', 1510, 1511)
        assert cfg.transport == 'multicast' and cfg.frame_id == 'membrane'


@pytest.mark.parametrize('values,message', [
    ({'transport': 'tcp'}, "transport must be one of .*got 'tcp'"),
    ({'command_port': 0}, 'command_port must be >= 1, got 0'),
    ({'keepalive_s': 2.0}, 'keepalive_s must be <= 1.0, got 2.0'),
    ({'server_address': 'motive.local'}, 'server_address must be an IPv4 address'),
    ({'multicast_group': '10.0.0.1'}, 'multicast_group must be a multicast address'),
    ({'version_override': '2.9'}, "version_override must be >= 3.0, got '2.9'"),
    ({'version_override': 'four'}, 'version must look like MAJOR.MINOR'),
    ({'staleness_timeout_s': float('nan')}, 'staleness_timeout_s must be finite'),
    ({'publish_other_bodies': 1}, 'publish_other_bodies must be true or false'),
    ({'no_such': 1}, "unknown parameter 'no_such'"),
])
def test_bad_bridge_values_are_refused(values, message):
    with pytest.raises(ValueError, match=message):
        BridgeConfig.from_mapping(values)


def test_body_names_become_topic_tokens():
    assert sanitise_name('Wand 3') == 'Wand_3'
    assert sanitise_name('3pi-robot') == 'b3pi_robot'
    assert sanitise_name('--') == 'body'


def test_from_z_up_inverts_to_z_up():
    p, q = (0.1, -0.2, 0.3), (0.1, 0.2, 0.3, 0.927)
    for axis in ('y', 'z'):
        assert to_z_up(*from_z_up(p, q, axis), axis) == (p, q)


def test_natnet_core_never_imports_rclpy():
    code = ('import sys, gr_tracking_bridge.core.natnet.client, gr_tracking_bridge.core.natnet.'
            'emulator, gr_tracking_bridge.core.natnet.pcap, gr_tracking_bridge.core.natnet.'
            'bridge_config; assert "rclpy" not in sys.modules')
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)


def test_yaml_numbers_are_taken_for_versions():
    assert BridgeConfig.from_mapping({'version_override': 4.1}).version_override == '4.1'
    assert EmulatorConfig.from_mapping({'version': 3}).version == '3.0'
