"""The nodes' topic names are relative: in namespace "/" they resolve to the documented names (the
realsense-ros camera topics, /minebl/...), and a namespace moves all of them except /diagnostics, /tf and /tf_static."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter

from minebl_ros.nodes.detector_node import DetectorNode
from minebl_ros.nodes.pose_solver_node import PoseSolverNode
from minebl_ros.nodes.ranging_node import RangingNode

EXPECTED = {
    DetectorNode: (
        {"/camera/camera/color/image_raw"},
        {"/minebl/detections", "/diagnostics"},
    ),
    RangingNode: (
        {
            "/minebl/detections",
            "/camera/camera/aligned_depth_to_color/image_raw",
            "/camera/camera/aligned_depth_to_color/camera_info",
            "/camera/camera/color/camera_info",
            "/minebl/pose",
            "/minebl/pose/latest",
            "/minebl/anchors",
        },
        {"/minebl/ranges", "/minebl/depth/denoised", "/diagnostics"},
    ),
    PoseSolverNode: (
        {"/minebl/ranges", "/odom", "/camera/camera/imu", "/initialpose", "/tf", "/tf_static"},
        {
            "/minebl/anchors",
            "/minebl/pose",
            "/minebl/pose/latest",
            "/minebl/odometry",
            "/tf",
            "/minebl/targets",
            "/minebl/markers",
            "/minebl/markers/anchors",
            "/diagnostics",
        },
    ),
}


ABSOLUTE = ("/diagnostics", "/tf", "/tf_static")
"""Stay absolute in a namespace, as in tf2_ros and diagnostic_updater (remap them per robot)."""


def _names(ros, node, kind: str, expected: set[str]) -> set[str]:
    """The node's topics as the ROS graph shows them, once it shows all of `expected` (discovery of a
    node's own endpoints arrives one by one, late on a loaded machine), or what it shows at the deadline."""
    get = node.get_subscriber_names_and_types_by_node if kind == "sub" else node.get_publisher_names_and_types_by_node
    own = node.get_fully_qualified_name() + "/"  # the lifecycle node's transition_event
    names: set[str] = set()

    def seen() -> bool:
        names.clear()
        names.update(
            n
            for n, _ in get(node.get_name(), node.get_namespace())
            if n not in ("/parameter_events", "/rosout") and not n.startswith(own)
        )
        return expected <= names

    ros.spin_until(seen)
    return names


@pytest.mark.parametrize("cls", list(EXPECTED), ids=lambda c: c.__name__)
@pytest.mark.parametrize("namespace", ["/", "/robot1"])
def test_topics_resolve_relative_to_the_namespace(ros, cls, namespace) -> None:
    overrides = [Parameter("autostart", value=True)] if cls is PoseSolverNode else []
    node = ros.add(cls(context=ros.context, namespace=namespace, parameter_overrides=overrides))
    subs, pubs = EXPECTED[cls]

    def moved(topics: set[str]) -> set[str]:
        prefix = "" if namespace == "/" else namespace
        return {t if t in ABSOLUTE else prefix + t for t in topics}

    assert _names(ros, node, "sub", moved(subs)) == moved(subs)
    assert _names(ros, node, "pub", moved(pubs)) == moved(pubs)
