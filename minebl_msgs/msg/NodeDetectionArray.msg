std_msgs/Header header
NodeDetection[] detections
