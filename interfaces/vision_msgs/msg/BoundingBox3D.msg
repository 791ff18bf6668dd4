# A 3D box: pose of its centre and its full extents along its own axes.
geometry_msgs/Pose center
geometry_msgs/Vector3 size
