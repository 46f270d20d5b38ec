# Many distractors in the 40 x 5 x 3 m tunnel: lamps on the roof and walls, workers and targets
# with retroreflective safety strips, puddles mirroring the lamps, a shiny pipe, cables and dust.
# Anchor map: params/anchors.yaml.
name: clutter
seed: 61
rate_hz: 30.0
duration_s: 20.0
anchor_map: anchors.yaml
width: 848
height: 480
hfov_deg: 90.0
infra: true

tunnel: {length: 40.0, width: 5.0, height: 3.0}
ball_radius: 0.035
robot: {start_x: 1.0, start_y: 0.0, speed: 0.5, yaw_amplitude_deg: 4.0, yaw_period_s: 8.0, dwell_s: 3.0, bump_deg: 0.5}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:
  - {id: 101, start_x: 4.0, start_y: 0.9, height: 1.40, speed: 0.45, strips: true, bob_amplitude: 0.02}
  - {id: 102, start_x: 7.0, start_y: -1.0, height: 1.45, speed: 0.55, sway_amplitude: 0.15, strips: true, bob_amplitude: 0.02}

lighting: {lux: 250.0, ambient: led, lamp_cd: 1500.0}

distractors:
  lamps: {spacing_m: 4.0, offset_m: 2.5, mount: both, shape: bulkhead, radius: 0.07, luminance_nits: 20000.0, light: led}
  workers:
    - {start_x: 5.5, start_y: -1.8, height: 1.65, speed: 0.3, strips: true, walk_min_x: 4.0, walk_max_x: 12.0}
    - {start_x: 9.0, start_y: 1.7, height: 1.55, speed: 0.4, strips: true, walk_min_x: 6.0, walk_max_x: 16.0}
    - {start_x: 14.0, start_y: 0.0, height: 1.70, speed: 0.5, strips: true}
  pipes:
    - {y: -2.25, z: 2.5, radius: 0.12, specular: 0.6, shininess: 400}
    - {y: 2.30, z: 2.7, radius: 0.08, rgb: [0.6, 0.6, 0.62], specular: 0.6, shininess: 400}
  cables:
    - {y: 2.44, z: 2.2, radius: 0.015}
    - {y: -2.44, z: 2.0, radius: 0.012}
    - {y: 2.43, z: 0.6, radius: 0.02, rgb: [0.55, 0.35, 0.05]}
  wet_patches: {count: 40, size_m: [0.6, 2.0]}
  dust: {extinction_per_m: 0.03, particles: 400, max_range_m: 3.0}

noise:   # the same D455 in every scene: a calibration error of 0.05 px (-2.5 cm at 4.5 m, -10 cm at 9 m)
  disparity_offset_px: 0.05
