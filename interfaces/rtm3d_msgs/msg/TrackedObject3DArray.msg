# The confirmed tracks after one image (rtm3d node, topic 'tracked_objects', with tracking:=true).

# The image's header: stamp = the image's, frame_id = the camera's optical frame every field is in.
std_msgs/Header header

# true: the ego's motion is compensated (odometry in use, parameter odom_topic): the velocities are over
# ground; false: they are relative to the camera (a parked car seen from a moving car moves).
bool velocity_over_ground

TrackedObject3D[] objects
