# diagnostic_aggregator analyzers for the MineBL nodes' /diagnostics, e.g.
#   ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file \
#     $(ros2 pkg prefix minebl_ros)/share/minebl_ros/params/diagnostic_analyzers.yaml
# Each node publishes one status named "<node>: <stage>" with hardware_id the node name; the
# aggregator groups them under /MineBL/<stage> on /diagnostics_agg (rqt_robot_monitor shows it),
# and the group is as bad as its worst node (STALE when a node stops reporting).
analyzers:
  ros__parameters:
    path: Aggregation
    minebl:
      type: diagnostic_aggregator/AnalyzerGroup
      path: MineBL
      analyzers:
        camera:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Camera
          startswith: ["camera_node: camera"]
          timeout: 2.0
        detector:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Detector
          startswith: ["detector_node: detector"]
          timeout: 2.0
        ranging:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Ranging
          startswith: ["ranging_node: ranging"]
          timeout: 2.0
        pose:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Pose
          startswith: ["pose_solver_node: pose"]
          timeout: 2.0
