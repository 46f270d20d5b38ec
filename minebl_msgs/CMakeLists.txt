cmake_minimum_required(VERSION 3.21)
project(minebl_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

set(msg_files
  "msg/Anchor.msg"
  "msg/AnchorMap.msg"
  "msg/NodeDetection.msg"
  "msg/NodeDetectionArray.msg"
  "msg/NodePoint.msg"
  "msg/NodeRange.msg"
  "msg/RangeArray.msg"
  "msg/Target.msg"
  "msg/TargetArray.msg"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${msg_files}
  DEPENDENCIES std_msgs geometry_msgs
)

# PyPI ros-jazzy-* wheels record their build machine's Python include dirs in
# their CMake exports; rewrite only those that do not exist here (no-op on an
# apt-installed Jazzy).
include("${CMAKE_CURRENT_SOURCE_DIR}/cmake/minebl_fix_imported_python_includes.cmake")
minebl_fix_imported_python_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
