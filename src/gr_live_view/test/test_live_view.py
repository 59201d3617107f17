"""core/live_view: the server's parameter schema and what the prediction markers draw."""
from __future__ import annotations

import math

from gr_common.core.paths import resolve_config
from gr_live_view.core.live_view import coerce_for, FoxgloveConfig, geodesic_xy, \
    MarkersConfig, membrane_mesh, realizable_band, ros2msg_schema
from gr_membrane_model.core.membrane_profile import flat_floor, MembraneProfile
from gr_membrane_model.core.spacetime_file import load_spacetime
from gr_robot_control.core.controller import ControlLaw, turning_reach
from gr_robot_control.core.robot import load_robot
import numpy as np
import pytest


def _law(name='schwarzschild_isotropic', membrane=None):
    return ControlLaw(load_spacetime(resolve_config('spacetimes', name)),
                      membrane or flat_floor())


def test_server_binds_loopback_with_publishing_off_by_default():
    c = FoxgloveConfig()
    assert (c.host, c.port, c.client_publish) == ('127.0.0.1', 8765, False)


@pytest.mark.parametrize('mapping, match', [
    ({'port': 70000}, 'port must be'), ({'port': -1}, 'port must be'),
    ({'host': ''}, 'host must be a non-empty address'),
    ({'send_queue_messages': 0}, 'send_queue_messages must be'),
    ({'poll_period_s': 0.0}, 'poll_period_s must be')])
def test_bad_server_settings_name_the_field(mapping, match):
    with pytest.raises(ValueError, match=match):
        FoxgloveConfig.from_mapping(mapping)


def test_markers_settings_are_validated():
    with pytest.raises(ValueError, match='horizon_s must be'):
        MarkersConfig.from_mapping({'horizon_s': 0.0})


def test_schema_is_the_installed_definition_named_as_foxglove_bridge_names_it():
    name, encoding, data = ros2msg_schema('nav_msgs/Odometry')
    assert (name, encoding) == ('nav_msgs/msg/Odometry', 'ros2msg')
    assert 'MSG: geometry_msgs/TwistWithCovariance' in data
    with pytest.raises(FileNotFoundError, match='nope_msgs/msg/Nope'):
        ros2msg_schema('nope_msgs/msg/Nope')
    with pytest.raises(ValueError, match='type_name must look like'):
        ros2msg_schema('not a type')


def test_band_partitions_the_table_and_marks_what_turning_reach_rejects():
    law = _law()
    robot = load_robot(resolve_config('robots', 'lab_vehicle'))
    band = realizable_band(law, robot)
    assert band[0][0] == law.tables.r_min_m and band[-1][1] == law.tables.r_max_m
    for (a0, b0, _), (a1, _b1, _) in zip(band, band[1:]):
        assert a1 == b0                      # contiguous, no overlap
    short = [(a, b) for a, b, ok in band if not ok]
    assert short == list(turning_reach(law, robot).short_intervals_m)


def test_band_of_a_gentle_law_is_realizable_everywhere():
    law = _law('flat')
    robot = load_robot(resolve_config('robots', 'lab_vehicle'))
    assert [ok for _a, _b, ok in realizable_band(law, robot)] == [True]


def test_mesh_vertices_lie_on_the_membrane_surface():
    r = np.linspace(0.0, 1.2, 50)
    bowl = MembraneProfile('bowl', r, -0.1 * (1.0 - (r / 1.2) ** 2), 1.2)
    v = membrane_mesh(bowl, 1.0, rings=10, sectors=16)
    assert v.shape == (10 * 16 * 6, 3)
    rv = np.hypot(v[:, 0], v[:, 1])
    np.testing.assert_allclose(v[:, 2], bowl.z_m(rv), atol=1e-12)
    assert rv.max() == pytest.approx(1.0)


def test_flat_law_geodesic_is_a_straight_line_from_the_start():
    law = _law('flat')
    r0, phi0 = 0.3, 0.7
    pts = geodesic_xy(law.tables, r0, phi0, math.pi / 2, horizon_s=2.0, samples=200)
    start = np.array([r0 * math.cos(phi0), r0 * math.sin(phi0)])
    np.testing.assert_allclose(pts[0], start, atol=1e-9)
    d = pts - start                          # flat: every point on the tangent through start
    tangent = np.array([-math.sin(phi0), math.cos(phi0)])
    np.testing.assert_allclose(d @ np.array([math.cos(phi0), math.sin(phi0)]), 0.0, atol=1e-6)
    assert (d @ tangent)[-1] > 0.0           # heading +90°: counter-clockwise


def test_protocol_numbers_take_the_parameter_type():
    assert coerce_for(1.0, 2) == 2.0 and isinstance(coerce_for(1.0, 2), float)
    assert coerce_for(3, 2) == 2 and coerce_for('a', 2) == 2      # the node rejects it
    assert coerce_for([1.0], [2, 3.5]) == [2.0, 3.5]
    assert coerce_for(True, 1) == 1
