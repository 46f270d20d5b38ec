# Underground coal-mine roadway (the paper's second scene): straight walls with a segmental arch,
# shotcrete and coal dust, wall lamps, a water main, cables, puddles, dust, workers with
# reflective strips, a mine car. Anchor map: params/anchors_tunnel.yaml.
name: tunnel
seed: 31
rate_hz: 30.0
duration_s: 20.0
anchor_map: anchors_tunnel.yaml
width: 848
height: 480
hfov_deg: 90.0
distortion: [-0.0555, 0.0654, -0.0007, 0.0006, -0.0209]
infra: true

tunnel:
  shape: arch
  length: 40.0
  width: 5.0
  wall_height: 2.2      # springing line
  height: 3.4           # crown: rise 1.2 m, segmental arch
  wall_rgb: [0.42, 0.41, 0.39]   # shotcrete
  floor_rgb: [0.16, 0.15, 0.14]  # coal-dusty floor
  roof_rgb: [0.40, 0.40, 0.38]
  end_rgb: [0.12, 0.12, 0.12]    # coal face
  texture_contrast: 1.3

ball_radius: 0.035
robot: {start_x: 1.0, start_y: 0.0, speed: 0.5, yaw_amplitude_deg: 4.0, yaw_period_s: 8.0, dwell_s: 3.0, bump_deg: 0.6}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:
  - {id: 101, start_x: 4.0, start_y: 0.9, height: 1.40, speed: 0.45, strips: true, bob_amplitude: 0.02}
  - {id: 102, start_x: 7.0, start_y: -1.0, height: 1.45, speed: 0.55, sway_amplitude: 0.15, strips: true, bob_amplitude: 0.02}
  - {id: 201, kind: equipment, start_x: 12.0, start_y: 1.3, height: 1.3, speed: 0.3, body_radius: 0.45, body_length: 1.6, strips: true}

lighting: {lux: 50.0, ambient: sodium, lamp_cd: 1500.0}

distractors:
  lamps: {spacing_m: 10.0, offset_m: 5.0, mount: walls, shape: bulkhead, radius: 0.09, luminance_nits: 15000.0, light: led}
  workers:
    - {start_x: 15.0, start_y: -1.6, height: 1.6, speed: 0.2, strips: true, walk_min_x: 13.0, walk_max_x: 18.0}
  pipes:
    - {y: -2.22, z: 1.45, radius: 0.15, rgb: [0.35, 0.36, 0.38], specular: 0.5, shininess: 300}
  cables:
    - {y: 2.44, z: 1.55, radius: 0.015}
    - {y: 2.44, z: 1.66, radius: 0.012}
    - {y: 2.43, z: 1.78, radius: 0.02, rgb: [0.55, 0.35, 0.05]}
  wet_patches: {count: 8, size_m: [0.4, 1.6]}
  dust: {extinction_per_m: 0.02, particles: 150, max_range_m: 3.0}

noise:   # the same D455 in every scene: a calibration error of 0.05 px (-2.5 cm at 4.5 m, -10 cm at 9 m)
  disparity_offset_px: 0.05
