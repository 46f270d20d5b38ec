rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    minebl.anchors_file: anchors_tunnel.yaml
    minebl.camera_in_base: 0.2 0.0 0.5 -0.4777144 0.4777144 -0.5213338 0.5213338
    minebl.first_frame: '6'
    minebl.frames: '12'
    minebl.generator: minebl_ros.bag.simbag
    minebl.rate_hz: '3.0'
    minebl.scenario: tunnel
    minebl.scenario_file: tunnel.yaml
    minebl.scenario_name: tunnel
    minebl.scenario_yaml: "anchor_map: anchors_tunnel.yaml\nball_radius: 0.035\ncamera_in_base:\n\
      - 0.2\n- 0.0\n- 0.5\n- -0.4777144\n- 0.4777144\n- -0.5213338\n- 0.5213338\n\
      distortion:\n- -0.0555\n- 0.0654\n- -0.0007\n- 0.0006\n- -0.0209\ndistractors:\n\
      \  cables:\n  - radius: 0.015\n    y: 2.44\n    z: 1.55\n  - radius: 0.012\n\
      \    y: 2.44\n    z: 1.66\n  - radius: 0.02\n    rgb:\n    - 0.55\n    - 0.35\n\
      \    - 0.05\n    y: 2.43\n    z: 1.78\n  dust:\n    extinction_per_m: 0.02\n\
      \    max_range_m: 3.0\n    particles: 150\n  lamps:\n    light: led\n    luminance_nits:
      15000.0\n    mount: walls\n    offset_m: 5.0\n    radius: 0.09\n    shape: bulkhead\n\
      \    spacing_m: 10.0\n  pipes:\n  - radius: 0.15\n    rgb:\n    - 0.35\n   \
      \ - 0.36\n    - 0.38\n    shininess: 300\n    specular: 0.5\n    y: -2.22\n\
      \    z: 1.45\n  wet_patches:\n    count: 8\n    size_m:\n    - 0.4\n    - 1.6\n\
      \  workers:\n  - height: 1.6\n    speed: 0.2\n    start_x: 15.0\n    start_y:
      -1.6\n    strips: true\n    walk_max_x: 18.0\n    walk_min_x: 13.0\nduration_s:
      6.0\nheight: 480\nhfov_deg: 90.0\ninfra: true\nlighting:\n  ambient: sodium\n\
      \  lamp_cd: 1500.0\n  lux: 50.0\nname: tunnel\nnoise:\n  disparity_offset_px:
      0.05\nrate_hz: 3.0\nrobot:\n  bump_deg: 0.6\n  dwell_s: 3.0\n  speed: 0.5\n\
      \  start_x: 1.0\n  start_y: 0.0\n  yaw_amplitude_deg: 4.0\n  yaw_period_s: 8.0\n\
      seed: 31\ntargets:\n- bob_amplitude: 0.02\n  height: 1.4\n  id: 101\n  speed:
      0.45\n  start_x: 4.0\n  start_y: 0.9\n  strips: true\n- bob_amplitude: 0.02\n\
      \  height: 1.45\n  id: 102\n  speed: 0.55\n  start_x: 7.0\n  start_y: -1.0\n\
      \  strips: true\n  sway_amplitude: 0.15\n- body_length: 1.6\n  body_radius:
      0.45\n  height: 1.3\n  id: 201\n  kind: equipment\n  speed: 0.3\n  start_x:
      12.0\n  start_y: 1.3\n  strips: true\ntunnel:\n  end_rgb:\n  - 0.12\n  - 0.12\n\
      \  - 0.12\n  floor_rgb:\n  - 0.16\n  - 0.15\n  - 0.14\n  height: 3.4\n  length:
      40.0\n  roof_rgb:\n  - 0.4\n  - 0.4\n  - 0.38\n  shape: arch\n  texture_contrast:
      1.3\n  wall_height: 2.2\n  wall_rgb:\n  - 0.42\n  - 0.41\n  - 0.39\n  width:
      5.0\nwidth: 848\n"
    minebl.seed: '31'
    minebl.start_s: '2.0'
    minebl.start_time_ns: '1735689600000000000'
  duration:
    nanoseconds: 3666666667
  files:
  - duration:
      nanoseconds: 3666666667
    message_count: 97
    path: tunnel.mcap
    starting_time:
      nanoseconds_since_epoch: 1735689600000000000
  message_count: 97
  relative_file_paths:
  - tunnel.mcap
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
