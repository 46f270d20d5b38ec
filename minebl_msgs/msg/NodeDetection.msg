# One position node (retroreflective ball) found in an image.
float64 u          # pixel centre, column (px)
float64 v          # pixel centre, row (px)
float64 radius     # apparent radius (px)
float64 score      # detector confidence in [0, 1]
string label       # class label, "node" for a reflective ball
