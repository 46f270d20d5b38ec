# Anchor map for the `sparse` scenario (params/scenarios/sparse.yaml): the arched roadway of the
# `tunnel` scene, 50 m long, with the anchors a real installation has. Balls 5 cm off the rock:
# walls at y = +-2.45 (heights 1.0..1.8), arch anchors at y = 0 (z 3.35) or y = +-1.18 (z 3.12).
#   x 4..9.5     dock: six anchors 1..1.5 m apart (5 to 7 in view at the start: a cold start without odometry)
#   x 11.5..22.5 one every 2.5..3 m, walls and roof in turn (2 or 3 in view); the left wall has none
#                between 10.3 and 15.1 m, where the robot turns to face it (none in view for 2.5 s)
#   x 22.5..30.5 one every 2..3 m, but fewer seen (1 or 2 in view)
#   x 30.5..42   none (dirty or hidden anchors): no anchor in view for about 4.5 s of driving
#   x 42..49.5   one every 2.5 m again
/**:
  ros__parameters:
    anchor_ids: [
      "S01", "S02", "S03", "S04", "S05", "S06", "S07", "S08", "S09", "S10",
      "S11", "S12", "S13", "S14", "S15", "S16", "S17", "S18"
    ]
    anchor_positions: [  # x, y, z per anchor
        4.00,   2.45,  1.20,  # S01 left wall
        5.00,  -2.45,  1.60,  # S02 right wall
        6.00,   0.00,  3.35,  # S03 arch crown
        7.00,   2.45,  1.80,  # S04 left wall
        8.00,  -2.45,  1.00,  # S05 right wall
        9.50,   1.18,  3.12,  # S06 arch
       11.50,  -2.45,  1.40,  # S07 right wall
       14.00,  -1.18,  3.12,  # S08 arch
       16.50,   2.45,  1.00,  # S09 left wall
       19.50,  -2.45,  1.80,  # S10 right wall
       22.50,   2.45,  1.30,  # S11 left wall
       25.50,   0.00,  3.35,  # S12 arch crown
       27.50,   2.45,  1.60,  # S13 left wall
       30.50,  -2.45,  1.50,  # S14 right wall
       42.00,   2.45,  1.20,  # S15 left wall
       44.50,  -2.45,  1.70,  # S16 right wall
       47.00,   0.00,  3.35,  # S17 arch crown
       49.50,   2.45,  1.00,  # S18 left wall
    ]
    anchor_radius: 0.035
