# A 2D box that can be rotated about its centre; sizes in pixels.
vision_msgs/Pose2D center
float64 size_x
float64 size_y
