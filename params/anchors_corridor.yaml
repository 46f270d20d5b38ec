# Anchor map for the `corridor` scenario: indoor corridor 30 m long, 2.4 m wide, 2.8 m high
# (x along it in [0, 30], y left in [-1.2, 1.2], z up, floor at 0). Balls 5 cm off the walls
# (y = +-1.15, heights 0.8..2.4) and the ceiling (z = 2.75), one every 0.95 m along x in the order
# left, right, left, right, ceiling, as params/anchors.yaml does for the 5 m tunnel.
/**:
  ros__parameters:
    anchor_ids: [
      "C01", "C02", "C03", "C04", "C05", "C06", "C07", "C08", "C09", "C10",
      "C11", "C12", "C13", "C14", "C15", "C16", "C17", "C18", "C19", "C20",
      "C21", "C22", "C23", "C24", "C25", "C26", "C27", "C28", "C29", "C30"
    ]
    anchor_positions: [  # x, y, z per anchor
        1.00,   1.15,  0.80,  # C01 left wall
        1.95,  -1.15,  1.90,  # C02 right wall
        2.90,   1.15,  2.40,  # C03 left wall
        3.85,  -1.15,  1.30,  # C04 right wall
        4.80,   0.00,  2.75,  # C05 ceiling
        5.75,   1.15,  1.00,  # C06 left wall
        6.70,  -1.15,  1.60,  # C07 right wall
        7.65,   1.15,  0.80,  # C08 left wall
        8.60,  -1.15,  0.80,  # C09 right wall
        9.55,  -0.50,  2.75,  # C10 ceiling
       10.50,   1.15,  2.40,  # C11 left wall
       11.45,  -1.15,  1.30,  # C12 right wall
       12.40,   1.15,  2.20,  # C13 left wall
       13.35,  -1.15,  1.00,  # C14 right wall
       14.30,   0.50,  2.75,  # C15 ceiling
       15.25,   1.15,  0.80,  # C16 left wall
       16.20,  -1.15,  0.80,  # C17 right wall
       17.15,   1.15,  1.90,  # C18 left wall
       18.10,  -1.15,  2.40,  # C19 right wall
       19.05,   0.00,  2.75,  # C20 ceiling
       20.00,   1.15,  2.20,  # C21 left wall
       20.95,  -1.15,  1.00,  # C22 right wall
       21.90,   1.15,  1.60,  # C23 left wall
       22.85,  -1.15,  0.80,  # C24 right wall
       23.80,  -0.50,  2.75,  # C25 ceiling
       24.75,   1.15,  1.90,  # C26 left wall
       25.70,  -1.15,  2.40,  # C27 right wall
       26.65,   1.15,  1.30,  # C28 left wall
       27.60,  -1.15,  2.20,  # C29 right wall
       28.55,   0.50,  2.75   # C30 ceiling
    ]
    anchor_radius: 0.035
