"""uwr_bag: rosbag2 MCAP bags written, read, repaired and analysed without rosbag2.

The pure modules (metadata, writer, reader, decode, analysis, regression) never import rclpy;
`recorder_node` and `player_node` are the ROS side.
"""
