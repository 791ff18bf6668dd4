"""The rclpy node: a thin shell wiring topics, parameters and QoS to rtm3d_core."""
