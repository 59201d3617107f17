"""The node kit: what every node of the stack is built from (rclpy; no executables)."""
