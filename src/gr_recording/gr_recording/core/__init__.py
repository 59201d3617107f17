"""ROS-free core of gr_recording: pure Python, numpy and scipy; never imports rclpy."""
