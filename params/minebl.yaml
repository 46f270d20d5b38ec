# Pipeline parameters shared by the nodes (ros__parameters under the /** wildcard, so one file
# serves all four). Pass with: --ros-args --params-file params/anchors.yaml --params-file params/minebl.yaml
/**:
  ros__parameters:
    # Pose of the camera optical frame in base_link: x y z qx qy qz qw.
    # 0.2 m forward, 0.5 m up, looking along base x and pitched 5 degrees up.
    camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]
    map_frame: map

camera_node:
  ros__parameters:
    scenario: default
    loop: true

detector_node:
  ros__parameters:
    detector: classical
    min_score: 0.2

ranging_node:
  ros__parameters:
    # base_link in map before the first pose: the robot's dock at the tunnel mouth.
    initial_pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    ball_radius: 0.035
    gate_probability: 0.9999
    # guarded: raw depth, each node averaged over frames only with a pose (BENCHMARKS.md, held-out
    # families: the paper's per_node chain was worse than raw in every range bin).
    denoise_mode: guarded

pose_solver_node:
  ros__parameters:
    solver_method: robust
    pose_method: rigid
    min_anchors: 4
    # The estimator beside Nav2 (issue 19): map->odom on /tf; false when robot_localization owns it
    # (params/robot_localization_ekf.yaml).
    odom_frame: odom
    base_frame: base_link
    publish_tf: true
    transform_tolerance: 0.1
    tf_rate: 20.0
