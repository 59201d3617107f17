"""ROS-free core of gr_robot_control: pure Python, numpy and scipy; never imports rclpy."""
