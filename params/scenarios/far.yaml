# Far nodes: the robot stands at its dock and every anchor and target is 8 to 10 m away, where a
# 7 cm ball is about 1.5 px in radius and the depth noise is 15 to 20 cm.
# Anchor map: params/anchors_far.yaml (the 40 x 5 x 3 m tunnel).
name: far
seed: 41
rate_hz: 30.0
duration_s: 20.0
anchor_map: anchors_far.yaml
width: 848
height: 480
hfov_deg: 90.0
infra: true

tunnel: {length: 40.0, width: 5.0, height: 3.0}
ball_radius: 0.035
robot: {start_x: 1.0, start_y: 0.0, speed: 0.0, yaw_amplitude_deg: 0.0, dwell_s: 20.0}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:   # walking to and fro 8.3 to 10 m ahead of the camera
  - {id: 101, start_x: 9.5, start_y: 0.9, height: 1.40, speed: 0.3, walk_min_x: 9.3, walk_max_x: 10.6}
  - {id: 102, start_x: 10.2, start_y: -1.0, height: 1.45, speed: 0.25, walk_min_x: 9.3, walk_max_x: 10.6}

lighting: {lux: 250.0, ambient: led, lamp_cd: 1500.0}

noise:   # the same D455 in every scene: a calibration error of 0.05 px (-2.5 cm at 4.5 m, -10 cm at 9 m)
  disparity_offset_px: 0.05
