"""ROS-free core of gr_bringup: pure Python, numpy and scipy; never imports rclpy."""
