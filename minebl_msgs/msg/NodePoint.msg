# One measured node in the camera optical frame.
string id                       # anchor id, target id, or empty while unidentified
geometry_msgs/Point position    # ball centre (m), camera optical frame
float64[9] covariance           # row-major 3x3 covariance of position (m^2)
float64 u                       # pixel centre, column (px)
float64 v                       # pixel centre, row (px)
uint32 num_pixels               # valid depth pixels used for the estimate
