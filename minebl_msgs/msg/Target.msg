# A located target node, map frame.
string id
geometry_msgs/Point position
float64[9] covariance           # row-major 3x3 (m^2)
float64 residual                # RMS range residual of the fit (m)
uint32 num_anchors              # anchors used in the fit
