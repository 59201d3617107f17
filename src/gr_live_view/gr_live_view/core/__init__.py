"""ROS-free core of gr_live_view: pure Python, numpy and scipy; never imports rclpy."""
