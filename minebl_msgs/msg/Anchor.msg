# A base station: a reflective ball at a surveyed map position.
string id
geometry_msgs/Point position    # map frame (m)
float64 radius                  # ball radius (m)
