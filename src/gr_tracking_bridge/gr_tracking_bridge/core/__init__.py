"""ROS-free core of gr_tracking_bridge: pure Python, numpy and scipy; never imports rclpy."""
