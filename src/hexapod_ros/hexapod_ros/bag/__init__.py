"""rosbag2-compatible MCAP bags: writer, reader, recovery, metadata.yaml, message definitions,
info and report. Pure Python (no rclpy), so the offline tools run without ROS."""
