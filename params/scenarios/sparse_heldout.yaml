# HELD OUT (issue 19): sparse anchors in a rectangular mine drift, for figures only; never tune on
# it (nor on seeds 51..55). A different family from `sparse`: box section 4 m wide, white LED
# light, the robot at 0.5 m/s turning right to face the right wall at x = 14.25 m, a 12 m stretch
# without anchors (about 4 s with none in view), wheel odometry and the camera IMU.
# Anchor map: params/anchors_sparse_heldout.yaml.
name: sparse_heldout
held_out: true
seed: 51
rate_hz: 30.0
duration_s: 75.0        # 2250 frames; the robot ends at x = 33.5 m
anchor_map: anchors_sparse_heldout.yaml
width: 848
height: 480
hfov_deg: 90.0
distortion: [-0.0555, 0.0654, -0.0007, 0.0006, -0.0209]
infra: true

tunnel:
  shape: box
  length: 45.0
  width: 4.0
  height: 3.0
  wall_rgb: [0.55, 0.53, 0.50]
  floor_rgb: [0.30, 0.28, 0.25]
  roof_rgb: [0.52, 0.52, 0.50]
  end_rgb: [0.35, 0.33, 0.30]
  texture_contrast: 1.0

ball_radius: 0.035
robot:
  start_x: 1.0
  start_y: 0.0
  speed: 0.5
  yaw_amplitude_deg: 3.0
  yaw_period_s: 10.0
  dwell_s: 3.0
  bump_deg: 0.4
  turns:                # stop at x = 14.25 m, face the right wall for 2.5 s, turn back
    - {at_s: 30.0, yaw_deg: -90.0, turn_s: 2.0, hold_s: 2.5, ramp_s: 1.0}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:
  - {id: 101, start_x: 5.0, start_y: -0.7, height: 1.45, speed: 0.5, sway_amplitude: 0.1, bob_amplitude: 0.02}
  - {id: 201, kind: equipment, start_x: 20.0, start_y: 1.0, height: 1.3, speed: 0.0, body_radius: 0.45, body_length: 1.6, strips: true}

lighting: {lux: 120.0, ambient: led, lamp_cd: 1500.0}

distractors:
  lamps: {spacing_m: 8.0, offset_m: 4.0, mount: roof, shape: bulkhead, radius: 0.08, luminance_nits: 20000.0, light: led}
  wet_patches: {count: 4, size_m: [0.4, 1.2]}
  dust: {extinction_per_m: 0.01, particles: 60, max_range_m: 3.0}

noise:
  disparity_offset_px: 0.05

odometry: {rate_hz: 50.0, scale_error: 0.03, yaw_rate_bias_deg_s: 0.5, speed_noise: 0.02, yaw_rate_noise_deg_s: 0.3}
imu: {rate_hz: 200.0, gyro_bias_deg_s: 0.2, gyro_noise_deg_s: 0.15, accel_bias: 0.05, accel_noise: 0.02}
