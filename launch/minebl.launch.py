"""Launch the MineBL nodes: ros2 launch minebl_ros minebl.launch.py [argument:=value ...]

Arguments:
  params_files  comma-separated parameter files (default: the package's anchors.yaml,minebl.yaml)
  namespace     namespace of every node (their topics are relative, so it moves them all)
  use_sim_time  true to run on /clock (a bag played with --clock)
  nodes         comma-separated nodes to start (default: detector_node,ranging_node,pose_solver_node;
                add camera_node for the simulator instead of a RealSense driver)
  autostart     true: pose_solver_node (a lifecycle node) configures and activates itself; false: it
                waits unconfigured for a lifecycle manager (nav2_lifecycle_manager node_names:
                [pose_solver_node])

The camera topics are realsense-ros's (camera/camera/...): remap them with ros2 launch's usual
means, or start the driver with camera_namespace/camera_name to match.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "minebl_ros"
NODES = ("camera_node", "detector_node", "ranging_node", "pose_solver_node")
DEFAULT_NODES = ("detector_node", "ranging_node", "pose_solver_node")
DEFAULT_PARAM_FILES = ("anchors.yaml", "minebl.yaml")
LIFECYCLE_NODES = ("pose_solver_node",)
ARGUMENTS = {
    "params_files": "comma-separated parameter files (default: the package's anchors.yaml,minebl.yaml)",
    "namespace": "namespace of every node",
    "use_sim_time": "run on /clock",
    "nodes": "comma-separated nodes to start, of camera_node, detector_node, ranging_node, pose_solver_node",
    "autostart": "pose_solver_node configures and activates itself (false: a lifecycle manager does)",
}
DEFAULTS = {
    "params_files": "",
    "namespace": "",
    "use_sim_time": "false",
    "nodes": "detector_node,ranging_node,pose_solver_node",  # DEFAULT_NODES
    "autostart": "true",
}


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _true(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def _nodes(context, *_, **__) -> list[Node]:
    share = get_package_share_directory(PACKAGE)
    value = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    files = _split(value["params_files"]) or [os.path.join(share, "params", f) for f in DEFAULT_PARAM_FILES]
    missing = [f for f in files if not os.path.isfile(f)]
    if missing:
        raise RuntimeError(f"parameter file(s) {', '.join(missing)} do not exist")
    names = _split(value["nodes"])
    unknown = [n for n in names if n not in NODES]
    if unknown:
        raise RuntimeError(f"unknown node(s) {', '.join(unknown)}; known: {', '.join(NODES)}")
    out = []
    for name in names:
        params: list = [*files, {"use_sim_time": _true(value["use_sim_time"])}]
        if name in LIFECYCLE_NODES:
            params.append({"autostart": _true(value["autostart"])})
        out.append(
            Node(
                package=PACKAGE,
                executable=name,
                name=name,
                namespace=value["namespace"],
                parameters=params,
                output="screen",
                emulate_tty=True,
            )
        )
    return out


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(k, default_value=DEFAULTS[k], description=d) for k, d in ARGUMENTS.items()]
    return LaunchDescription([*args, OpaqueFunction(function=_nodes)])
