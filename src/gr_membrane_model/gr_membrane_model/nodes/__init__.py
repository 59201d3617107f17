"""Thin rclpy nodes: message in, core call, message out."""
