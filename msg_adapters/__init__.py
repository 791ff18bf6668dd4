"""ROS messages <-> rtm3d_core types. No torch, no rclpy.Node.

Plain functions, callable from tests without DDS (image_pipeline style): the node only wires them
to topics. One concept per module:

* :mod:`.image` -- ``sensor_msgs/Image`` / ``CompressedImage`` <-> BGR numpy images;
* :mod:`.camera_info` -- ``sensor_msgs/CameraInfo`` <-> 3x4 P of the delivered image;
* :mod:`.detections` -- Detections -> ``vision_msgs`` Detection3DArray / Detection2DArray;
* :mod:`.tracks` -- Tracks -> ``vision_msgs`` Detection3DArray / ``rtm3d_msgs`` TrackedObject3DArray;
* :mod:`.markers` -- Detections -> rviz ``MarkerArray``;
* :mod:`.track_markers` -- Tracks -> rviz ``MarkerArray`` (labels, velocity arrows, trails);
* :mod:`.odometry` -- ``nav_msgs/Odometry`` <-> 4x4 pose;
* :mod:`.debug_image` -- the image with the boxes drawn on it.
"""
from .camera_info import (
    CameraInfoError,
    CameraInfoWarning,
    camera_info_size,
    camera_info_warnings,
    camera_info_to_projection,
    optical_frame_offset,
    projection_to_camera_info,
)
from .common import bgr_to_rgba, copy_header, seconds_to_duration, stamp_to_seconds
from .debug_image import make_debug_image
from .detections import (
    detection_pose,
    detections_to_detection2d_array,
    detections_to_detection3d_array,
    rotation_y_to_quaternion,
)
from .image import SUPPORTED_ENCODINGS, ImageConversionError, bgr_to_image_msg, image_to_bgr
from .markers import LINE_LIST_INDICES, detection_label, detections_to_marker_array
from .odometry import OdometryError, OdometryPose, odometry_to_pose, pose_to_odometry, quaternion_to_matrix
from .track_markers import track_label, tracks_to_marker_array
from .tracks import track_twist, tracks_to_detection3d_array, tracks_to_tracked_objects, twist_covariance

__all__ = [
    "CameraInfoError",
    "CameraInfoWarning",
    "ImageConversionError",
    "OdometryError",
    "OdometryPose",
    "LINE_LIST_INDICES",
    "SUPPORTED_ENCODINGS",
    "bgr_to_image_msg",
    "bgr_to_rgba",
    "camera_info_size",
    "camera_info_to_projection",
    "camera_info_warnings",
    "copy_header",
    "detection_label",
    "detection_pose",
    "detections_to_detection2d_array",
    "detections_to_detection3d_array",
    "detections_to_marker_array",
    "image_to_bgr",
    "make_debug_image",
    "odometry_to_pose",
    "pose_to_odometry",
    "projection_to_camera_info",
    "quaternion_to_matrix",
    "optical_frame_offset",
    "rotation_y_to_quaternion",
    "seconds_to_duration",
    "stamp_to_seconds",
    "track_label",
    "track_twist",
    "tracks_to_detection3d_array",
    "tracks_to_marker_array",
    "tracks_to_tracked_objects",
    "twist_covariance",
]
