# Anchor map for the `far` scenario: the 40 x 5 x 3 m tunnel of params/anchors.yaml, but the
# robot stands at its dock (camera at x = 1.2, y = 0, z = 0.5) and every anchor is 8 to 10 m away
# (walls y = +-2.45, roof z = 2.95). Eight anchors, not coplanar.
/**:
  ros__parameters:
    anchor_ids: [
      "F01", "F02", "F03", "F04", "F05", "F06", "F07", "F08"
    ]
    anchor_positions: [  # x, y, z per anchor
        9.20,   2.45,  1.00,  # F01 left wall
        9.60,  -2.45,  2.20,  # F02 right wall
        9.00,   0.00,  2.95,  # F03 roof
       10.10,   2.45,  2.40,  # F04 left wall
       10.40,  -2.45,  0.90,  # F05 right wall
       10.00,  -0.80,  2.95,  # F06 roof
       10.80,   2.45,  1.60,  # F07 left wall
       10.60,   0.90,  2.95   # F08 roof
    ]
    anchor_radius: 0.035
