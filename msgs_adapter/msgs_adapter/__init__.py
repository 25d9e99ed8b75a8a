"""Wire format of fednpg-ros. ``envelope`` is pure numpy; the ROS parts import rclpy."""
