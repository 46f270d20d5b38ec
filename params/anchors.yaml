# Anchor map for the 40 m test tunnel: ball centres in the map frame (m).
# Tunnel: x along the axis in [0, 40], y left in [-2.5, 2.5], z up in [0, 3] (floor at 0).
# Balls sit 5 cm off the rock: side walls at y = +-2.45 (heights 0.8..2.6), roof at z = 2.95.
# One anchor every 0.95 m along x in the repeating order left, right, left, right, roof, so each
# wall carries one about every 2.4 m and the roof one every 4.75 m. That density keeps at least 5
# anchors, not coplanar, 0.5..9 m from the camera inside its 90 x 59 degree view for base_link
# anywhere in x in [0, 30] (|y| <= 0.3 m, |yaw| <= 4 deg) with the optical frame 0.5 m up and
# pitched up 5..10 deg; test/test_anchors.py checks it. Sparser maps drop to 3 or 4 in view.
/**:
  ros__parameters:
    anchor_ids: [
      "A01", "A02", "A03", "A04", "A05", "A06", "A07", "A08", "A09", "A10",
      "A11", "A12", "A13", "A14", "A15", "A16", "A17", "A18", "A19", "A20",
      "A21", "A22", "A23", "A24", "A25", "A26", "A27", "A28", "A29", "A30",
      "A31", "A32", "A33", "A34", "A35", "A36", "A37", "A38", "A39", "A40",
      "A41"
    ]
    anchor_positions: [  # x, y, z per anchor
       1.00,  2.45, 0.80,  # A01 left wall
       1.95, -2.45, 1.90,  # A02 right wall
       2.90,  2.45, 2.60,  # A03 left wall
       3.85, -2.45, 1.30,  # A04 right wall
       4.80,  0.00, 2.95,  # A05 roof
       5.75,  2.45, 2.20,  # A06 left wall
       6.70, -2.45, 1.00,  # A07 right wall
       7.65,  2.45, 1.60,  # A08 left wall
       8.60, -2.45, 0.80,  # A09 right wall
       9.55, -1.00, 2.95,  # A10 roof
      10.50,  2.45, 1.90,  # A11 left wall
      11.45, -2.45, 2.60,  # A12 right wall
      12.40,  2.45, 1.30,  # A13 left wall
      13.35, -2.45, 2.20,  # A14 right wall
      14.30,  1.00, 2.95,  # A15 roof
      15.25,  2.45, 1.00,  # A16 left wall
      16.20, -2.45, 1.60,  # A17 right wall
      17.15,  2.45, 0.80,  # A18 left wall
      18.10, -2.45, 1.90,  # A19 right wall
      19.05,  0.00, 2.95,  # A20 roof
      20.00,  2.45, 2.60,  # A21 left wall
      20.95, -2.45, 1.30,  # A22 right wall
      21.90,  2.45, 2.20,  # A23 left wall
      22.85, -2.45, 1.00,  # A24 right wall
      23.80, -1.00, 2.95,  # A25 roof
      24.75,  2.45, 1.60,  # A26 left wall
      25.70, -2.45, 0.80,  # A27 right wall
      26.65,  2.45, 1.90,  # A28 left wall
      27.60, -2.45, 2.60,  # A29 right wall
      28.55,  1.00, 2.95,  # A30 roof
      29.50,  2.45, 1.30,  # A31 left wall
      30.45, -2.45, 2.20,  # A32 right wall
      31.40,  2.45, 1.00,  # A33 left wall
      32.35, -2.45, 1.60,  # A34 right wall
      33.30,  0.00, 2.95,  # A35 roof
      34.25,  2.45, 0.80,  # A36 left wall
      35.20, -2.45, 1.90,  # A37 right wall
      36.15,  2.45, 2.60,  # A38 left wall
      37.10, -2.45, 1.30,  # A39 right wall
      38.05, -1.00, 2.95,  # A40 roof
      39.00,  2.45, 2.20   # A41 left wall
    ]
    anchor_radius: 0.035
