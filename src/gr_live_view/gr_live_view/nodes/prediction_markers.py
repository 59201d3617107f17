"""Prediction markers node: what the physics predicts, beside the robot in Foxglove's 3D panel.

    ros2 run gr_live_view prediction_markers --ros-args -r __ns:=/gr -p robot:=lab_vehicle

Publishes `viz/markers` (visualization_msgs/MarkerArray, reliable + transient local: latched, so
a viewer that connects late gets it), frame `membrane`, namespaces:
- `geodesic`: the predicted geodesic (LINE_STRIP) from the run's start, the first state/odom
  after the active spacetime arrived, integrated by gr_membrane_model's predict_orbit;
- `geodesic_start`: a sphere at that start;
- `membrane`: the membrane surface z(r) as a TRIANGLE_LIST mesh (a level disc on flat_floor);
- `band`: the realizable band of the spacetime on the membrane: annuli over [r_min, r_max],
  green where the robot can turn as the law asks, red where its turning limits are exceeded
  (the controller's turning-reach check).
Everything is re-sent when the controller publishes a new `spacetime` (the parameter switched):
the new geodesic starts from the next state. Works the same under foxglove_bridge on a real Jazzy.
"""
from __future__ import annotations

import json
import math
import sys

from geometry_msgs.msg import Point
# imported when the node starts, not at the run's start, where geodesic_xy would import them:
# 0.8 s of scipy (signal, integrate) under the GIL the control loop runs on
from gr_common.core.paths import resolve_config
from gr_common.ros.params import quiet_sub, run_node, SchemaParameters
from gr_live_view.core.live_view import geodesic_xy, MarkersConfig, membrane_mesh, \
    realizable_band
from gr_membrane_model.core import dynamics, orbits  # noqa: F401
from gr_membrane_model.core.membrane_profile import load_membrane_named
from gr_membrane_model.core.spacetime_file import tables_for_document
from gr_robot_control.core.controller import ControlLaw
from gr_robot_control.core.robot import load_robot
from gr_tracking_bridge.core.state_estimator import yaw_from_quaternion
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
OK_RGBA = (0.2, 0.8, 0.3, 0.35)
SHORT_RGBA = (0.9, 0.2, 0.2, 0.5)
MEMBRANE_RGBA = (0.55, 0.6, 0.7, 0.35)
GEODESIC_RGBA = (1.0, 0.75, 0.1, 1.0)


def _color(rgba) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


class PredictionMarkers(Node):
    """Latched MarkerArray: predicted geodesic, membrane surface, realizable band."""

    def __init__(self, **kwargs):
        super().__init__('prediction_markers', **kwargs)
        self.params = SchemaParameters(self, MarkersConfig)
        self.config = self.params.config
        self.robot = load_robot(resolve_config('robots', self.config.robot))
        self.pub = self.create_publisher(MarkerArray, 'viz/markers', LATCHED_QOS)
        self.create_subscription(String, 'spacetime', self._on_spacetime, LATCHED_QOS)
        # state/odom only while waiting for the run's start: not a callback per state (240 Hz)
        # in the graph's executor for the whole run
        self._state_sub = None
        self.law: ControlLaw | None = None
        self.static: list[Marker] = []
        self.anchor: tuple[float, float, float] | None = None   # r, φ, θ of the run's start
        self.published = 0
        self.errors = 0
        self.get_logger().info('prediction markers on viz/markers (latched), waiting for the '
                               'spacetime')

    def _on_spacetime(self, msg: String) -> None:
        try:
            doc = json.loads(msg.data)
            tables, _how = tables_for_document(doc)
            membrane = load_membrane_named(str(doc.get('membrane') or 'flat_floor'))
            self.law = ControlLaw(tables, membrane)
            self.static = self._membrane_markers() + self._band_markers()
        except Exception as exc:  # noqa: B902 - a bad fact draws nothing, never kills the node
            self.errors += 1
            self.get_logger().error(f'cannot draw the spacetime: {exc!r}',
                                    throttle_duration_sec=5.0)
            return
        self.anchor = None    # the geodesic of the new spacetime starts at the next state
        self._publish([])
        if self._state_sub is None:
            self._state_sub = self.create_subscription(
                Odometry, 'state/odom', self._on_state, qos_profile_sensor_data,
                event_callbacks=quiet_sub())
        self.get_logger().info(f'drawing {tables.name}: membrane {membrane.name}, band '
                               f'[{tables.r_min_m:g}, {tables.r_max_m:g}] m')

    def _on_state(self, msg: Odometry) -> None:
        if self.law is None or self.anchor is not None:
            return
        try:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            r, phi = math.hypot(p.x, p.y), math.atan2(p.y, p.x)
            yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
            if not (math.isfinite(r) and math.isfinite(yaw)) or not self.law.contains(r):
                return     # outside the spacetime's table: wait for a state inside
            self.anchor = (r, phi, yaw - phi)
            self._drop_state_sub()
            pts = geodesic_xy(self.law.tables, r, phi, yaw - phi, self.config.horizon_s,
                              self.config.samples)
        except Exception as exc:  # noqa: B902
            self.errors += 1
            self.get_logger().error(f'cannot predict the geodesic: {exc!r}',
                                    throttle_duration_sec=5.0)
            return
        self._publish(self._geodesic_markers(pts, r, phi))

    def _drop_state_sub(self) -> None:
        sub, self._state_sub = self._state_sub, None
        if sub is not None:
            self.destroy_subscription(sub)   # (its handle outlives the running callback)

    # -- markers ------------------------------------------------------------------------------
    def _marker(self, ns: str, mid: int, mtype: int) -> Marker:
        m = Marker()
        m.header.frame_id = self.config.frame_id
        m.header.stamp = self.get_clock().now().to_msg()
        m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.frame_locked = True
        return m

    def _z(self, r_m: float) -> float:
        return float(self.law.membrane.z_m(r_m))

    def _membrane_markers(self) -> list[Marker]:
        c = self.config
        r_max = float(max(self.law.tables.r_max_m, self.law.membrane.radius_m))
        verts = membrane_mesh(self.law.membrane, r_max, c.rings, c.sectors)
        m = self._marker('membrane', 0, Marker.TRIANGLE_LIST)
        m.color = _color(MEMBRANE_RGBA)
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in verts]
        return [m]

    def _band_markers(self) -> list[Marker]:
        out = []
        n = self.config.sectors
        for i, (a, b, ok) in enumerate(realizable_band(self.law, self.robot)):
            m = self._marker('band', i, Marker.TRIANGLE_LIST)
            m.color = _color(OK_RGBA if ok else SHORT_RGBA)
            za, zb = self._z(a) + 0.002, self._z(b) + 0.002   # just above the surface
            for j in range(n):
                p0, p1 = 2 * math.pi * j / n, 2 * math.pi * (j + 1) / n
                qa0 = Point(x=a * math.cos(p0), y=a * math.sin(p0), z=za)
                qa1 = Point(x=a * math.cos(p1), y=a * math.sin(p1), z=za)
                qb0 = Point(x=b * math.cos(p0), y=b * math.sin(p0), z=zb)
                qb1 = Point(x=b * math.cos(p1), y=b * math.sin(p1), z=zb)
                m.points += [qa0, qb0, qb1, qa0, qb1, qa1]
            out.append(m)
        return out

    def _geodesic_markers(self, pts, r0: float, phi0: float) -> list[Marker]:
        line = self._marker('geodesic', 0, Marker.LINE_STRIP)
        line.scale.x = 0.008    # line width [m]
        line.color = _color(GEODESIC_RGBA)
        line.points = [Point(x=float(x), y=float(y), z=self._z(math.hypot(x, y)) + 0.004)
                       for x, y in pts]
        start = self._marker('geodesic_start', 0, Marker.SPHERE)
        start.scale.x = start.scale.y = start.scale.z = 0.03
        start.color = _color(GEODESIC_RGBA)
        start.pose.position = Point(x=r0 * math.cos(phi0), y=r0 * math.sin(phi0),
                                    z=self._z(r0) + 0.004)
        return [line, start]

    def _publish(self, geodesic: list[Marker]) -> None:
        clear = Marker()
        clear.header.frame_id = self.config.frame_id
        clear.action = Marker.DELETEALL    # a new spacetime replaces everything drawn before
        self.pub.publish(MarkerArray(markers=[clear] + self.static + geodesic))
        self.published += 1


def main(args=None) -> int:
    return run_node(PredictionMarkers, args, 'prediction_markers')


if __name__ == '__main__':
    sys.exit(main())
