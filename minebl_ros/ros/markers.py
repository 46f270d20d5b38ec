"""visualization_msgs/MarkerArray of the anchors, targets and robot pose, for RViz and Foxglove."""

from __future__ import annotations

from collections.abc import Sequence

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Pose, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.transforms import Transform
from minebl_ros.ros.convert import point_msg, transform_to_pose

ANCHOR_RGBA = ColorRGBA(r=0.1, g=0.6, b=1.0, a=0.9)
TARGET_RGBA = ColorRGBA(r=1.0, g=0.5, b=0.0, a=0.9)
ROBOT_RGBA = ColorRGBA(r=0.1, g=0.9, b=0.2, a=0.9)
TEXT_RGBA = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
LIFETIME = Duration(sec=1, nanosec=0)
"""Targets and pose vanish a second after the last update, so stale ones do not linger."""


def _sphere(header: Header, ns: str, mid: int, pos, diameter: float, rgba: ColorRGBA, lifetime=None) -> Marker:
    m = Marker(header=header, ns=ns, id=mid, type=Marker.SPHERE, action=Marker.ADD)
    m.pose = Pose(position=point_msg(pos))
    m.pose.orientation.w = 1.0
    m.scale = Vector3(x=diameter, y=diameter, z=diameter)
    m.color = rgba
    if lifetime is not None:
        m.lifetime = lifetime
    return m


def _text(header: Header, ns: str, mid: int, pos, text: str, lifetime=None) -> Marker:
    m = Marker(header=header, ns=ns, id=mid, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD, text=text)
    m.pose = Pose(position=point_msg([pos[0], pos[1], pos[2] + 0.15]))
    m.pose.orientation.w = 1.0
    m.scale.z = 0.15
    m.color = TEXT_RGBA
    if lifetime is not None:
        m.lifetime = lifetime
    return m


def anchor_markers(anchors: AnchorMap, header: Header) -> MarkerArray:
    """Anchors as spheres of their size (drawn larger to be seen) with their ids; replaces earlier ones."""
    out = MarkerArray(markers=[Marker(header=header, ns="anchors", action=Marker.DELETEALL)])
    d = max(4 * anchors.radius, 0.1)
    for i, (aid, p) in enumerate(zip(anchors.ids, anchors.positions, strict=True)):
        out.markers.append(_sphere(header, "anchors", i, p, d, ANCHOR_RGBA))
        out.markers.append(_text(header, "anchor_ids", i, p, aid))
    return out


def pose_and_target_markers(base_in_map: Transform, targets: Sequence, header: Header) -> MarkerArray:
    """The robot as an arrow along base_link x, targets as spheres with their ids."""
    robot = Marker(header=header, ns="robot", id=0, type=Marker.ARROW, action=Marker.ADD, lifetime=LIFETIME)
    robot.pose = transform_to_pose(base_in_map)
    robot.scale = Vector3(x=0.6, y=0.12, z=0.12)
    robot.color = ROBOT_RGBA
    out = MarkerArray(markers=[robot])
    for i, t in enumerate(targets):
        out.markers.append(_sphere(header, "targets", i, t.position, 0.2, TARGET_RGBA, LIFETIME))
        out.markers.append(_text(header, "target_ids", i, t.position, t.id, LIFETIME))
    return out
