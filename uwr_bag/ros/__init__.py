"""ROS 2 side of uwr_bag: QoS profiles from bag metadata."""
