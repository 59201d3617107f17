"""ROS-free core of gr_membrane_model: pure Python, numpy and scipy; never imports rclpy."""
