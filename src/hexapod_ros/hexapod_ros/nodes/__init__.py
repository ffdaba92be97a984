"""rclpy nodes: thin adapters (message in -> core call -> message out). Only this package imports rclpy."""
