# Indoor corridor (the paper's first scene): painted walls, polished floor, LED tube lights on the
# ceiling, people walking. D455 colour distortion. Anchor map: params/anchors_corridor.yaml.
name: corridor
seed: 21
rate_hz: 30.0
duration_s: 20.0
anchor_map: anchors_corridor.yaml
width: 848
height: 480
hfov_deg: 90.0
distortion: [-0.0555, 0.0654, -0.0007, 0.0006, -0.0209]  # k1 k2 p1 p2 k3, typical D455 colour
infra: true

tunnel:
  shape: box
  length: 30.0
  width: 2.4
  height: 2.8
  wall_rgb: [0.74, 0.73, 0.69]   # matt paint
  floor_rgb: [0.40, 0.37, 0.33]
  roof_rgb: [0.80, 0.80, 0.78]
  end_rgb: [0.60, 0.58, 0.55]
  texture_contrast: 0.35

ball_radius: 0.035
robot: {start_x: 1.0, start_y: 0.0, speed: 0.5, yaw_amplitude_deg: 3.0, yaw_period_s: 8.0, dwell_s: 3.0}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:
  - {id: 101, start_x: 4.0, start_y: 0.45, height: 1.45, speed: 0.45, sway_amplitude: 0.08, bob_amplitude: 0.02}
  - {id: 102, start_x: 8.0, start_y: -0.5, height: 1.40, speed: 0.55, sway_amplitude: 0.08, bob_amplitude: 0.02}

lighting: {lux: 250.0, ambient: led, lamp_cd: 1500.0}

distractors:
  lamps: {spacing_m: 3.0, offset_m: 2.0, mount: roof, shape: tube, radius: 0.04, length: 1.2, luminance_nits: 8000.0, light: led}
  wet_patches: {count: 3, size_m: [0.3, 0.8], depth_loss: 0.3}   # freshly mopped spots

noise:   # the same D455 in every scene: a calibration error of 0.05 px (-2.5 cm at 4.5 m, -10 cm at 9 m)
  disparity_offset_px: 0.05
