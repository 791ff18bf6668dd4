# One confirmed track of rtm3d's tracker (rtm3d_core.tracking) after one image. Every field is in the
# frame of the TrackedObject3DArray's header: the camera's optical frame, the image's frame_id
# (x right, y down, z forward). SI units: metres, seconds, radians.
#
# Why a message of our own: vision_msgs/Detection3D has no velocity. Autoware's
# autoware_perception_msgs/TrackedObjects is the closest standard message, but it is not on pip and
# brings Autoware's packages with it (unique_identifier_msgs, its shape and classification types).
# This one is made only of vision_msgs and geometry_msgs types, so any consumer that reads those reads
# this; the pose, box and class fields are the 'tracks' Detection3DArray's, field for field.

# The track id: stable over the track's life, never reused while the node runs; the same text as this
# track's Detection3D.id in the 'tracks' Detection3DArray of the same image.
string id

# One hypothesis: class_id = the class name ("Car"), score = the track score (= existence_score).
# pose.pose = the filtered box centre (m) and orientation (rotation_y about the optical y axis);
# pose.covariance = its 6x6 covariance over (x, y, z, rotation about X, Y, Z), as in 'tracks'.
vision_msgs/ObjectHypothesisWithPose[] results

# The filtered box: center = results[0].pose.pose; size = (length, height, width) in m along the box's
# own axes after the rotation (x = length, the heading direction; y = height; z = width).
vision_msgs/BoundingBox3D bbox

# Velocity of the box centre along the header frame's axes.
# twist.linear (m/s): over ground when the array's velocity_over_ground is true (ego motion compensated
#   with odometry), else relative to the camera. The filter estimates motion on the ground plane: y is 0
#   up to the camera's tilt against the road.
# twist.angular (rad/s): y = the yaw rate (d rotation_y / dt, about the optical y axis, over ground or
#   relative as the linear part); x and z are 0 (not estimated).
# covariance: 6x6 row-major over (vx, vy, vz, wx, wy, wz): (vx, vz) and wy from the filter; vy, wx and wz
#   are not estimated and have variance 1e6 with no correlations (REP 105's "unknown" for a twist).
geometry_msgs/TwistWithCovariance velocity

uint32 age              # images since the track was born (0 in its first)
uint32 hits             # images in which a detection was matched to it, in all
uint32 misses           # consecutive images without a match up to this one (0: matched in this one)
bool coasting           # no detection matched in this image: the box is the filter's prediction
float32 existence_score # [0, 1]: the smoothed detection score times the fraction of images matched
