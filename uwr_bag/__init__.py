"""uwr_bag: rosbag2 MCAP bags written, read, repaired and analysed without rosbag2.

The pure modules (metadata, writer, reader, decode, analysis, regression) never import rclpy;
`nodes/` (recorder, player) and `ros/` (QoS profiles) are the ROS side.
"""
