# Anchor map for the HELD-OUT `sparse_heldout` scenario (params/scenarios/sparse_heldout.yaml):
# a rectangular drift 45 m long, 4 m wide, 3 m high. Balls 5 cm off the walls (y = +-1.95,
# heights 0.9..2.0) and the ceiling (z = 2.95). Not to be looked at while tuning.
#   x 3.5..8     dock: six anchors 0.8..1.2 m apart (5 or 6 in view at the start)
#   x 10.5..26   one every 2.5..3.5 m; the right wall has none between 11.8 and 16.7 m, where the
#                robot turns to face it
#   x 26..38     none: no anchor in view for about 4 s of driving
#   x 38..44     one every 3 m again
/**:
  ros__parameters:
    anchor_ids: [
      "H01", "H02", "H03", "H04", "H05", "H06", "H07", "H08", "H09", "H10",
      "H11", "H12", "H13", "H14", "H15"
    ]
    anchor_positions: [  # x, y, z per anchor
        3.50,   1.95,  1.10,  # H01 left wall
        4.30,  -1.95,  1.70,  # H02 right wall
        5.10,   0.50,  2.95,  # H03 ceiling
        6.00,   1.95,  2.00,  # H04 left wall
        6.80,  -1.95,  0.90,  # H05 right wall
        8.00,  -0.60,  2.95,  # H06 ceiling
       10.50,   1.95,  1.30,  # H07 left wall
       13.50,   0.40,  2.95,  # H08 ceiling
       16.00,   1.95,  1.80,  # H09 left wall
       19.00,  -1.95,  1.20,  # H10 right wall
       22.50,  -0.50,  2.95,  # H11 ceiling
       26.00,  -1.95,  1.50,  # H12 right wall
       38.00,   1.95,  1.40,  # H13 left wall
       41.00,  -1.95,  1.00,  # H14 right wall
       44.00,   0.00,  2.95,  # H15 ceiling
    ]
    anchor_radius: 0.035
