"""ROS messages <-> rtm3d_core types. No torch, no rclpy.Node.

Plain functions, callable from tests without DDS (image_pipeline style): the node only wires them
to topics. One concept per module:

* :mod:`.image` -- ``sensor_msgs/Image`` / ``CompressedImage`` <-> BGR numpy images;
* :mod:`.camera_info` -- ``sensor_msgs/CameraInfo`` <-> 3x4 P of the delivered image;
* :mod:`.detections` -- Detections -> ``vision_msgs`` Detection3DArray / Detection2DArray;
* :mod:`.markers` -- Detections -> rviz ``MarkerArray``;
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
from .common import bgr_to_rgba, copy_header, seconds_to_duration
from .debug_image import make_debug_image
from .detections import (
    detection_pose,
    detections_to_detection2d_array,
    detections_to_detection3d_array,
    rotation_y_to_quaternion,
    tracks_to_detection3d_array,
)
from .image import SUPPORTED_ENCODINGS, ImageConversionError, bgr_to_image_msg, image_to_bgr
from .markers import LINE_LIST_INDICES, detection_label, detections_to_marker_array

__all__ = [
    "CameraInfoError",
    "CameraInfoWarning",
    "ImageConversionError",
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
    "projection_to_camera_info",
    "optical_frame_offset",
    "rotation_y_to_quaternion",
    "seconds_to_duration",
    "tracks_to_detection3d_array",
]
