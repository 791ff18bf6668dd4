"""ROS messages <-> rtm3d_core types. No torch, no rclpy.Node."""
