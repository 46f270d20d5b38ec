rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    minebl.anchors_file: anchors_corridor.yaml
    minebl.camera_in_base: 0.2 0.0 0.5 -0.4777144 0.4777144 -0.5213338 0.5213338
    minebl.first_frame: '6'
    minebl.frames: '12'
    minebl.generator: minebl_ros.bag.simbag
    minebl.rate_hz: '3.0'
    minebl.scenario: corridor
    minebl.scenario_file: corridor.yaml
    minebl.scenario_name: corridor
    minebl.scenario_yaml: "anchor_map: anchors_corridor.yaml\nball_radius: 0.035\n\
      camera_in_base:\n- 0.2\n- 0.0\n- 0.5\n- -0.4777144\n- 0.4777144\n- -0.5213338\n\
      - 0.5213338\ndistortion:\n- -0.0555\n- 0.0654\n- -0.0007\n- 0.0006\n- -0.0209\n\
      distractors:\n  lamps:\n    length: 1.2\n    light: led\n    luminance_nits:
      8000.0\n    mount: roof\n    offset_m: 2.0\n    radius: 0.04\n    shape: tube\n\
      \    spacing_m: 3.0\n  wet_patches:\n    count: 3\n    depth_loss: 0.3\n   \
      \ size_m:\n    - 0.3\n    - 0.8\nduration_s: 6.0\nheight: 480\nhfov_deg: 90.0\n\
      infra: true\nlighting:\n  ambient: led\n  lamp_cd: 1500.0\n  lux: 250.0\nname:
      corridor\nnoise:\n  disparity_offset_px: 0.05\nrate_hz: 3.0\nrobot:\n  dwell_s:
      3.0\n  speed: 0.5\n  start_x: 1.0\n  start_y: 0.0\n  yaw_amplitude_deg: 3.0\n\
      \  yaw_period_s: 8.0\nseed: 21\ntargets:\n- bob_amplitude: 0.02\n  height: 1.45\n\
      \  id: 101\n  speed: 0.45\n  start_x: 4.0\n  start_y: 0.45\n  sway_amplitude:
      0.08\n- bob_amplitude: 0.02\n  height: 1.4\n  id: 102\n  speed: 0.55\n  start_x:
      8.0\n  start_y: -0.5\n  sway_amplitude: 0.08\ntunnel:\n  end_rgb:\n  - 0.6\n\
      \  - 0.58\n  - 0.55\n  floor_rgb:\n  - 0.4\n  - 0.37\n  - 0.33\n  height: 2.8\n\
      \  length: 30.0\n  roof_rgb:\n  - 0.8\n  - 0.8\n  - 0.78\n  shape: box\n  texture_contrast:
      0.35\n  wall_rgb:\n  - 0.74\n  - 0.73\n  - 0.69\n  width: 2.4\nwidth: 848\n"
    minebl.seed: '21'
    minebl.start_s: '2.0'
    minebl.start_time_ns: '1735689600000000000'
  duration:
    nanoseconds: 3666666667
  files:
  - duration:
      nanoseconds: 3666666667
    message_count: 97
    path: corridor.mcap
    starting_time:
      nanoseconds_since_epoch: 1735689600000000000
  message_count: 97
  relative_file_paths:
  - corridor.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1735689600000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /minebl/anchors
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: minebl_msgs/msg/AnchorMap
      type_description_hash: 
        RIHS01_388784dee66ec8acfae506ed96ea89c22503eded70a4e644c17dc6abd89cf8d3
  - message_count: 12
    topic_metadata:
      name: /camera/camera/color/image_raw
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 5
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: best_effort
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 12
    topic_metadata:
      name: /camera/camera/color/camera_info
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 5
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: best_effort
      serialization_format: cdr
      type: sensor_msgs/msg/CameraInfo
      type_description_hash: 
        RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
  - message_count: 12
    topic_metadata:
      name: /camera/camera/aligned_depth_to_color/image_raw
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 5
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: best_effort
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 12
    topic_metadata:
      name: /camera/camera/aligned_depth_to_color/camera_info
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 5
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: best_effort
      serialization_format: cdr
      type: sensor_msgs/msg/CameraInfo
      type_description_hash: 
        RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
  - message_count: 12
    topic_metadata:
      name: /camera/camera/infra1/image_rect_raw
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 5
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: best_effort
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 12
    topic_metadata:
      name: /minebl/ground_truth/pose
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 12
    topic_metadata:
      name: /minebl/ground_truth/targets
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: minebl_msgs/msg/TargetArray
      type_description_hash: 
        RIHS01_96cd38f735ddb46169a78899db6d2372d42db6fcb61072655bc398bc001c694f
  - message_count: 12
    topic_metadata:
      name: /minebl/ground_truth/detections
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: system_default
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: minebl_msgs/msg/NodeDetectionArray
      type_description_hash: 
        RIHS01_79881760612d49829ac89d035a0cc3c956d32ea3207a396b2cc3a7c1d90e5264
  version: 9
