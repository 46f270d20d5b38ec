# The paper's darkest level: 1 lux ambient. Auto exposure runs out of exposure time and gain; the
# colour image is dark and noisy except where the robot's lamp reaches, and the retroreflectors
# still return the lamp's light. Depth does not care. Anchor map: params/anchors.yaml.
name: dark
seed: 51
rate_hz: 30.0
duration_s: 20.0
anchor_map: anchors.yaml
width: 848
height: 480
hfov_deg: 90.0
infra: true

tunnel: {length: 40.0, width: 5.0, height: 3.0}
ball_radius: 0.035
robot: {start_x: 1.0, start_y: 0.0, speed: 0.5, yaw_amplitude_deg: 4.0, yaw_period_s: 8.0, dwell_s: 3.0}
camera_in_base: [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]

targets:
  - {id: 101, start_x: 4.0, start_y: 0.9, height: 1.40, speed: 0.45}
  - {id: 102, start_x: 7.0, start_y: -1.0, height: 1.45, speed: 0.55, sway_amplitude: 0.15}

lighting: {lux: 1.0, ambient: led, lamp_cd: 200.0}   # a cap-lamp-like 200 cd: auto exposure runs out

noise:   # the same D455 in every scene: a calibration error of 0.05 px (-2.5 cm at 4.5 m, -10 cm at 9 m)
  disparity_offset_px: 0.05
