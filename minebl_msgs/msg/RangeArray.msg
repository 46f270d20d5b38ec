std_msgs/Header header
NodePoint[] nodes
NodeRange[] ranges
