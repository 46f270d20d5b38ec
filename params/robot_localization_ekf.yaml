# robot_localization owning map->odom instead of MineBL (README "Beside Nav2", issue 19).
#
# Run pose_solver_node with `publish_tf: false`; this ekf_node then fuses the wheel odometry
# (/odom, its velocities), the camera gyro (/camera/camera/imu) and MineBL's anchor pose
# (/minebl/pose, base_link in map with its covariance, at every camera frame) and publishes
# map->odom itself. The wheel odometry driver keeps publishing odom->base_link.
#
#   ros2 run robot_localization ekf_node --ros-args -r __node:=ekf_filter_node_map \
#     --params-file params/robot_localization_ekf.yaml
#   minebl run ... -p pose_solver_node:publish_tf:=false
ekf_filter_node_map:
  ros__parameters:
    frequency: 30.0
    sensor_timeout: 0.5
    two_d_mode: false
    transform_time_offset: 0.1      # future-dated as nav2_amcl's transform_tolerance
    transform_timeout: 0.0
    publish_tf: true
    map_frame: map
    odom_frame: odom
    base_link_frame: base_link      # base_footprint works the same (set MineBL's base_frame to match)
    world_frame: map                # this instance publishes map->odom

    # Wheel odometry: velocities only (its pose drifts; robot_localization's recommendation).
    odom0: /odom
    odom0_config: [false, false, false,
                   false, false, false,
                   true,  true,  false,
                   false, false, true,
                   false, false, false]
    odom0_differential: false
    odom0_queue_size: 10

    # MineBL: the full 6-DoF pose with its covariance, already future-free and at the camera's stamp.
    pose0: /minebl/pose
    pose0_config: [true,  true,  true,
                   true,  true,  true,
                   false, false, false,
                   false, false, false,
                   false, false, false]
    pose0_differential: false
    pose0_rejection_threshold: 5.0  # Mahalanobis; MineBL's own per-anchor gates come first
    pose0_queue_size: 5

    # Camera IMU (realsense-ros unite_imu_method): angular velocity; its frame must be on /tf_static.
    imu0: /camera/camera/imu
    imu0_config: [false, false, false,
                  false, false, false,
                  false, false, false,
                  true,  true,  true,
                  false, false, false]
    imu0_differential: false
    imu0_remove_gravitational_acceleration: true
    imu0_queue_size: 50
