"""ROS-free core of gr_common: pure Python; never imports rclpy."""
