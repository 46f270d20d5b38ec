std_msgs/Header header
Target[] targets
