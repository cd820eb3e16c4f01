"""ROS 2 side of the contract: rclpy node support and message objects."""
