# Sparse anchors on the arched coal-mine roadway of `tunnel` (issue 19): what a real installation
# looks like, with the wheel odometry and camera IMU a robot records. Anchor map:
# params/anchors_sparse.yaml (an anchor every 2.5..4 m after a denser dock, an 11 m stretch
# without any). The robot drives at 0.6 m/s, stops at x = 12.7 m and turns to face the left
# wall (no anchor in view there) and back, drives on through the stretch with none in view for
# about 5 s, and finds anchors again. TUNING family: seeds 41..45 (`sparse_heldout` is held out).
name: sparse
seed: 41
rate_hz: 30.0
duration_s: 75.0        # 2250 frames; the robot ends at x = 40.6 m
anchor_map: anchors_sparse.yaml
width: 848
height: 480
hfov_deg: 90.0
distortion: [-0.0555, 0.0654, -0.0007, 0.0006, -0.0209]
infra: true

tunnel:
  shape: arch
  length: 50.0
  width: 5.0
  wall_height: 2.2
  height: 3.4
  wall_rgb: [0.42, 0.41, 0.39]
  floor_rgb: [0.16, 0.15, 0.14]
  roof_rgb: [0.40, 0.40, 0.38]
  end_rgb: [0.12, 0.12, 0.12]
  texture_contrast: 1.3

ball_radius: 0.035
robot:
  start_x: 1.0
  start_y: 0.0
  speed: 0.6
  yaw_amplitude_deg: 4.0
  yaw_period_s: 8.0
  dwell_s: 2.0
  bump_deg: 0.5
  turns:                # stop at x = 12.7 m, face the left wall for 2 s, turn back
    - {at_s: 22.0, yaw_deg: 90.0, turn_s: 2.0, hold_s: 2.0, ramp_s: 1.0}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:
  - {id: 101, start_x: 6.0, start_y: 0.9, height: 1.40, speed: 0.55, strips: true, bob_amplitude: 0.02}

lighting: {lux: 50.0, ambient: sodium, lamp_cd: 1500.0}

distractors:
  lamps: {spacing_m: 10.0, offset_m: 5.0, mount: walls, shape: bulkhead, radius: 0.09, luminance_nits: 15000.0, light: led}
  pipes:
    - {y: -2.22, z: 1.45, radius: 0.15, rgb: [0.35, 0.36, 0.38], specular: 0.5, shininess: 300}
  cables:
    - {y: 2.44, z: 1.55, radius: 0.015}
  dust: {extinction_per_m: 0.02, particles: 100, max_range_m: 3.0}

noise:
  disparity_offset_px: 0.05

# What the robot records besides the camera (minebl_ros/sim/odometry.py): /odom and
# odom->base_link on /tf at 50 Hz, the camera IMU at 200 Hz on /camera/camera/imu.
odometry: {rate_hz: 50.0, scale_error: 0.03, yaw_rate_bias_deg_s: 0.5, speed_noise: 0.02, yaw_rate_noise_deg_s: 0.3}
imu: {rate_hz: 200.0, gyro_bias_deg_s: 0.2, gyro_noise_deg_s: 0.15, accel_bias: 0.05, accel_noise: 0.02}
