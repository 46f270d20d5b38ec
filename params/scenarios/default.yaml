# Default simulation scenario: the easy one (see minebl_ros/sim/scenario.py for every key
# and its default). The anchor map is not part of the scenario: it comes from params/anchors.yaml.
name: default
seed: 7
rate_hz: 30.0
duration_s: 20.0        # 600 frames
anchor_map: anchors.yaml

# D455 colour stream (depth is published aligned to it).
width: 848
height: 480
hfov_deg: 90.0
infra: false            # no left infrared image

tunnel:                 # rectangular: x in [0, length], y in [-width/2, width/2], z in [0, height]
  length: 40.0
  width: 5.0
  height: 3.0

ball_radius: 0.035      # retroreflective balls, 7 cm diameter

robot:                  # drives along +x on the floor, weaving gently
  start_x: 1.0
  start_y: 0.0
  speed: 0.5            # m/s
  yaw_amplitude_deg: 4.0
  yaw_period_s: 8.0
  dwell_s: 3.0          # stands at its dock first, while the localization starts

# Pose of the camera OPTICAL frame in base_link: x, y, z, qx, qy, qz, qw.
# 0.2 m forward, 0.5 m up, optical axis along base x pitched up 5 degrees.
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:                # people walking ahead of the robot, ball on the helmet
  - id: 101
    start_x: 4.0
    start_y: 0.9
    height: 1.4
    speed: 0.45
  - id: 102
    start_x: 7.0
    start_y: -1.0
    height: 1.45
    speed: 0.55
    sway_amplitude: 0.15

lighting:
  lux: 250.0            # ambient, white LED
  ambient: led
  lamp_cd: 1500.0       # the robot's LED lamp beside the lens

noise:
  sigma_d_px: 0.08      # stereo disparity noise; depth sigma = z^2 sigma_d / (f B), B = 0.095 m
  disparity_corr_px: 1.0
  depth_dropout: 0.002
