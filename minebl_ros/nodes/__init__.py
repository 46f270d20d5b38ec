"""One rclpy Node class per file, each with a main() installed as a console script."""
