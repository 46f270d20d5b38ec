# Anchor map for the `tunnel` scenario: arched coal-mine roadway 40 m long, 5 m wide, vertical
# walls to 2.2 m and a segmental arch with its crown at 3.4 m (radius 3.204 m about z = 0.196).
# Balls 5 cm off the rock: walls at y = +-2.45 (heights 0.8..2.0), arch anchors 5 cm inside the
# arch at y = 0 and +-1.2; one every 0.95 m along x in the order left, right, left, right, arch.
/**:
  ros__parameters:
    anchor_ids: [
      "T01", "T02", "T03", "T04", "T05", "T06", "T07", "T08", "T09", "T10",
      "T11", "T12", "T13", "T14", "T15", "T16", "T17", "T18", "T19", "T20",
      "T21", "T22", "T23", "T24", "T25", "T26", "T27", "T28", "T29", "T30",
      "T31", "T32", "T33", "T34", "T35", "T36", "T37", "T38", "T39", "T40",
      "T41"
    ]
    anchor_positions: [  # x, y, z per anchor
        1.00,   2.45,  0.80,  # T01 left wall
        1.95,  -2.45,  1.90,  # T02 right wall
        2.90,   2.45,  1.40,  # T03 left wall
        3.85,  -2.45,  1.20,  # T04 right wall
        4.80,   0.00,  3.35,  # T05 arch
        5.75,   2.45,  1.00,  # T06 left wall
        6.70,  -2.45,  1.60,  # T07 right wall
        7.65,   2.45,  0.90,  # T08 left wall
        8.60,  -2.45,  0.80,  # T09 right wall
        9.55,  -1.18,  3.12,  # T10 arch
       10.50,   2.45,  1.40,  # T11 left wall
       11.45,  -2.45,  1.20,  # T12 right wall
       12.40,   2.45,  2.00,  # T13 left wall
       13.35,  -2.45,  1.00,  # T14 right wall
       14.30,   1.18,  3.12,  # T15 arch
       15.25,   2.45,  0.90,  # T16 left wall
       16.20,  -2.45,  0.80,  # T17 right wall
       17.15,   2.45,  1.90,  # T18 left wall
       18.10,  -2.45,  1.40,  # T19 right wall
       19.05,   0.00,  3.35,  # T20 arch
       20.00,   2.45,  2.00,  # T21 left wall
       20.95,  -2.45,  1.00,  # T22 right wall
       21.90,   2.45,  1.60,  # T23 left wall
       22.85,  -2.45,  0.90,  # T24 right wall
       23.80,  -1.18,  3.12,  # T25 arch
       24.75,   2.45,  1.90,  # T26 left wall
       25.70,  -2.45,  1.40,  # T27 right wall
       26.65,   2.45,  1.20,  # T28 left wall
       27.60,  -2.45,  2.00,  # T29 right wall
       28.55,   1.18,  3.12,  # T30 arch
       29.50,   2.45,  1.60,  # T31 left wall
       30.45,  -2.45,  0.90,  # T32 right wall
       31.40,   2.45,  0.80,  # T33 left wall
       32.35,  -2.45,  1.90,  # T34 right wall
       33.30,   0.00,  3.35,  # T35 arch
       34.25,   2.45,  1.20,  # T36 left wall
       35.20,  -2.45,  2.00,  # T37 right wall
       36.15,   2.45,  1.00,  # T38 left wall
       37.10,  -2.45,  1.60,  # T39 right wall
       38.05,  -1.18,  3.12,  # T40 arch
       39.00,   2.45,  0.80   # T41 left wall
    ]
    anchor_radius: 0.035
