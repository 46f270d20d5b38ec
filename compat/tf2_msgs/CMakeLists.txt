# tf2_msgs for the PyPI-wheel workspace only: there is no tf2_msgs wheel, so /tf and /tf_static
# need this package.  TFMessage.msg is byte-identical to ros2/geometry2's (jazzy), so its RIHS01
# type hash equals real tf2's (test/test_tf2_msgs.py checks it against rosbags' Jazzy typestore).
# The Makefile adds this package to the colcon build only when no other prefix on
# AMENT_PREFIX_PATH (an apt Jazzy, /opt/ros/jazzy) already provides tf2_msgs.
cmake_minimum_required(VERSION 3.21)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

# Same fix as minebl_msgs: the wheels' CMake exports name their build machine's Python includes.
include("${CMAKE_CURRENT_SOURCE_DIR}/../../minebl_msgs/cmake/minebl_fix_imported_python_includes.cmake")
minebl_fix_imported_python_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
