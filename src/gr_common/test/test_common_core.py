"""gr_common's ROS-free core: config lookup, parameter schemas, QoS profiles, .msg definitions."""
from __future__ import annotations

from dataclasses import dataclass

from gr_common.core import msgdefs
from gr_common.core import qos_profiles as qos
from gr_common.core.param_schema import from_mapping, param, validate_fields
from gr_common.core.paths import available, resolve_config
import pytest


def test_shipped_configs_resolve_by_bare_name_and_a_missing_one_lists_the_search():
    assert 'schwarzschild_isotropic' in available('spacetimes')
    path = resolve_config('spacetimes', 'schwarzschild_isotropic')
    assert path.name == 'schwarzschild_isotropic.yaml' and path.is_file()
    assert resolve_config('spacetimes', path) == path          # a path is used as it is
    with pytest.raises(FileNotFoundError, match='no spacetime file .nope.; looked in: .*'):
        resolve_config('spacetimes', 'nope')
    with pytest.raises(ValueError, match="kind must be one of .*got 'spacetime'"):
        resolve_config('spacetime', 'flat')


@dataclass(frozen=True)
class _Example:
    rate_hz: float = param(50.0, 'Hz', 'a rate', min=0.0, min_open=True)
    mode: str = param('run', '', 'a mode', choices=('run', 'hold'))

    def __post_init__(self):
        validate_fields(self)


def test_a_schema_names_the_field_and_the_value_it_refuses():
    assert from_mapping(_Example, {'rate_hz': 10}).rate_hz == 10.0     # an int becomes a float
    with pytest.raises(ValueError, match=r'rate_hz must be > 0.0, got -1.0'):
        from_mapping(_Example, {'rate_hz': -1})
    with pytest.raises(ValueError, match=r"mode must be one of run\|hold, got 'fly'"):
        from_mapping(_Example, {'mode': 'fly'})
    with pytest.raises(ValueError, match='rate_hz must be a number, got .fast.'):
        from_mapping(_Example, {'rate_hz': 'fast'})
    with pytest.raises(ValueError, match='speed is not a parameter of _Example'):
        from_mapping(_Example, {'speed': 1.0})


def test_qos_profiles_round_trip_through_rosbag2_yaml_and_replay_adapts_to_the_offers():
    latched = qos.profile(history='keep_last', depth=1, reliability='reliable',
                          durability='transient_local')
    sensor = qos.profile(history='keep_last', depth=5, reliability='best_effort',
                         durability='volatile')
    for p in ([latched], [latched, sensor]):
        assert qos.from_yaml(qos.to_yaml(p)) == [qos.normalise(x) for x in p]
    assert qos.playback_profile([latched])['durability'] == 'transient_local'
    mixed = qos.playback_profile([latched, sensor])      # disagreeing offers: the defaults
    assert (mixed['reliability'], mixed['durability']) == ('reliable', 'volatile')


def test_message_definitions_come_from_the_installed_msg_files():
    encoding, text = msgdefs.message_definition('geometry_msgs/msg/PoseStamped')
    assert encoding == 'ros2msg'
    assert 'std_msgs/Header header' in text and 'MSG: geometry_msgs/Pose' in text
    assert msgdefs.type_hash('std_msgs/msg/String').startswith('RIHS01_')
    with pytest.raises(ValueError):
        msgdefs.split_type('not a type')
