"""``rtm3d_core`` Detections -> ``vision_msgs`` 4.x Detection3DArray / Detection2DArray.

Conventions (they go into the README):

* **Frame.** Everything is in the frame of the image the detections came from: the array's header
  (and each Detection3D/Detection2D header) is a copy of the image's header, so ``frame_id`` is the
  camera's *optical* frame (x right, y down, z forward), which is KITTI's camera frame. No TF is
  applied here.
* **Pose** (``results[0].pose.pose`` and ``bbox.center``, identical): position = the geometric
  centre of the box, i.e. KITTI's bottom-face centre ``location`` raised by h/2 (``y - h/2``,
  because y points down); orientation = the quaternion of ``rotation_y`` about the optical y axis,
  ``(x, y, z, w) = (0, sin(ry/2), 0, cos(ry/2))``.
* **Pose covariance** (``results[0].pose.covariance``, 6x6 row-major over x, y, z and the rotations
  about the optical frame's X, Y, Z axes, ROS's fixed-axis order): the solver's covariance of the
  box centre and rotation_y (``Detection.covariance``). rotation_y is a rotation about the optical
  *Y* axis, so its variance is element [4, 4] (the "pitch" slot of the optical frame) and its
  correlations with x, y, z are row/column 4. The rotations about X and Z are not estimated (boxes
  are upright): their diagonal elements [3, 3] and [5, 5] are ``UNESTIMATED_VARIANCE`` (1e6 rad^2,
  "unknown" as robot_localization and most drivers read it) with zero correlations. A detection
  without a covariance (the paper's energy) leaves all 36 elements zero, the message's "unknown".
* **Size** (``bbox.size``) is measured along the box's own axes after that rotation:
  ``x = l`` (length, the heading direction: ``rotation_y = 0`` means the length points along +x
  of the optical frame), ``y = h`` (height, along the optical y axis, i.e. down), ``z = w`` (width).
  So the 8 corners are ``centre + R(q) @ (+-l/2, +-h/2, +-w/2)``; the front face (heading side,
  keypoints 0, 1, 5, 4) is the ``+x`` face of the box.
* **Hypothesis.** One result per detection: ``class_id`` = the class name (e.g. ``"Car"``),
  ``score`` = the detection score.
* **id** = the detection's index within the frame, as a string (``"0"``, ``"1"``, ...). The 2D
  array uses the same ids, so a 2D and a 3D detection with the same id are the same object.
* **Detection2DArray** carries the projected 3D box's 2D extent (``Detection.box2d``, clipped to the
  image): ``bbox.center.position`` = box centre in pixels, ``size_x/size_y`` = width/height in
  pixels, ``theta = 0``. Its ``results[0].pose`` is the *3D* pose above (in the optical frame),
  so a consumer of only the 2D topic still gets the object's position. Detections whose box2d is
  not finite (box entirely behind the camera) are left out of the 2D array; ids keep the 3D index.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import Header
from vision_msgs.msg import (
    BoundingBox2D,
    BoundingBox3D,
    Detection2D,
    Detection2DArray,
    Detection3D,
    Detection3DArray,
    ObjectHypothesisWithPose,
)

from rtm3d_core.core.detection import Detection

from .common import copy_header

__all__ = [
    "rotation_y_to_quaternion",
    "detection_pose",
    "pose_covariance",
    "detections_to_detection3d_array",
    "detections_to_detection2d_array",
]


def rotation_y_to_quaternion(rotation_y: float) -> Quaternion:
    """Quaternion of a rotation by ``rotation_y`` about the (optical) y axis.

    Matches ``rtm3d_core.core.geometry.rotation_y_matrix``: ``[[c, 0, s], [0, 1, 0], [-s, 0, c]]``.
    """
    half = 0.5 * float(rotation_y)
    return Quaternion(x=0.0, y=math.sin(half), z=0.0, w=math.cos(half))


def detection_pose(detection: Detection) -> Pose:
    """Box-centre pose of one detection in the camera optical frame (see the module docstring)."""
    c = detection.center
    return Pose(
        position=Point(x=float(c[0]), y=float(c[1]), z=float(c[2])),
        orientation=rotation_y_to_quaternion(detection.rotation_y),
    )


#: Variance written for the rotations the solver does not estimate (about optical X and Z).
UNESTIMATED_VARIANCE = 1.0e6
# Detection.covariance axes (x, y, z, rotation_y) -> indices of the 6x6 (x, y, z, rot X, rot Y, rot Z).
_POSE_SLOTS = (0, 1, 2, 4)


def pose_covariance(detection: Detection) -> np.ndarray:
    """The 6x6 pose covariance of one detection (see the module docstring); zeros without one."""
    out = np.zeros((6, 6))
    cov = detection.covariance
    if cov is None or not np.isfinite(cov).all():
        return out
    slots = np.array(_POSE_SLOTS)
    out[np.ix_(slots, slots)] = np.asarray(cov, dtype=np.float64).reshape(4, 4)
    out[3, 3] = out[5, 5] = UNESTIMATED_VARIANCE
    return out


def _hypothesis(detection: Detection, pose: Pose) -> ObjectHypothesisWithPose:
    result = ObjectHypothesisWithPose()
    result.hypothesis.class_id = str(detection.class_name)
    result.hypothesis.score = float(detection.score)
    result.pose.pose = pose
    result.pose.covariance = pose_covariance(detection).reshape(36)
    return result


def _copy_pose(pose: Pose) -> Pose:
    # Messages are mutable; share no sub-message between fields.
    p, q = pose.position, pose.orientation
    return Pose(position=Point(x=p.x, y=p.y, z=p.z), orientation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w))


def detections_to_detection3d_array(detections: Sequence[Detection], header: Header) -> Detection3DArray:
    """One ``Detection3D`` per detection, in the image's frame and stamp (conventions above)."""
    out = Detection3DArray()
    out.header = copy_header(header)
    for i, det in enumerate(detections):
        h, w, length = (float(v) for v in np.asarray(det.dimensions, dtype=np.float64).reshape(3))
        pose = detection_pose(det)
        msg = Detection3D()
        msg.header = copy_header(header)
        msg.id = str(i)
        msg.results.append(_hypothesis(det, _copy_pose(pose)))
        msg.bbox = BoundingBox3D(center=pose, size=Vector3(x=length, y=h, z=w))
        out.detections.append(msg)
    return out


def detections_to_detection2d_array(detections: Sequence[Detection], header: Header) -> Detection2DArray:
    """One ``Detection2D`` per detection with a finite ``box2d`` (pixels of the delivered image)."""
    out = Detection2DArray()
    out.header = copy_header(header)
    for i, det in enumerate(detections):
        x1, y1, x2, y2 = (float(v) for v in np.asarray(det.box2d, dtype=np.float64).reshape(4))
        if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
            continue
        msg = Detection2D()
        msg.header = copy_header(header)
        msg.id = str(i)
        msg.results.append(_hypothesis(det, detection_pose(det)))
        bbox = BoundingBox2D()
        bbox.center.position.x = 0.5 * (x1 + x2)
        bbox.center.position.y = 0.5 * (y1 + y2)
        bbox.center.theta = 0.0
        bbox.size_x = x2 - x1
        bbox.size_y = y2 - y1
        msg.bbox = bbox
        out.detections.append(msg)
    return out
