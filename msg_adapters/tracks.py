"""``rtm3d_core.tracking`` Tracks -> ``vision_msgs`` Detection3DArray and ``rtm3d_msgs`` TrackedObject3DArray.

Conventions (they go into the README):

* **Frame.** Everything is in the frame of the image the tracks were updated with: the header is a
  copy of the image's, ``frame_id`` its optical frame (x right, y down, z forward), as for
  detections (msg_adapters.detections). The tracker's boxes are already in that frame.
* **Detection3DArray** (topic ``tracks``): one Detection3D per track, the detections' conventions
  (pose = filtered box centre, covariance, size), ``id`` = the track id as text, the same in every
  frame the track lives; ``results[0].hypothesis.score`` = the track score.
* **TrackedObject3DArray** (topic ``tracked_objects``): the same ``id``, ``results`` and ``bbox``, and
  the track's velocity and bookkeeping:

  - ``velocity.twist.linear`` = ``Track.velocity`` (m/s along the optical frame's axes): over ground
    when the array's ``velocity_over_ground`` is true (the tracker had ego poses), else relative to the
    camera; ``angular.y`` = the yaw rate (rad/s about the optical y axis, d rotation_y / dt).
  - ``velocity.covariance`` (6x6 row-major over vx, vy, vz, wx, wy, wz): the track's reported (vx, vz)
    block (``Track.velocity_covariance``) in rows/columns 0 and 2 and the yaw rate's variance at [4, 4]; the
    filter does not estimate vy, wx or wz: their variance is ``UNESTIMATED_VARIANCE`` (1e6, "unknown",
    as for the pose's unestimated rotations; REP 105 uses no -1 flag for twists) with no correlations.
  - ``age``, ``hits``, ``misses``, ``coasting``, ``existence_score`` = the Track's (age in frames,
    existence_score = Track.score).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from geometry_msgs.msg import Twist, TwistWithCovariance, Vector3
from vision_msgs.msg import Detection3DArray, ObjectHypothesisWithPose
from rtm3d_msgs.msg import TrackedObject3D, TrackedObject3DArray
from std_msgs.msg import Header

from .common import copy_header
from .detections import UNESTIMATED_VARIANCE, detections_to_detection3d_array, pose_covariance

__all__ = ["track_twist", "tracks_to_detection3d_array", "tracks_to_tracked_objects", "twist_covariance"]

# Track.velocity_covariance's axes (vx, vz) -> indices of the twist's 6x6 (vx, vy, vz, wx, wy, wz).
_VELOCITY_SLOTS = np.array([0, 2])
_YAW_RATE_SLOT = 4  # angular velocity about the optical y axis


def tracks_to_detection3d_array(tracks: Sequence, header: Header) -> Detection3DArray:
    """One ``Detection3D`` per track (rtm3d_core.tracking.Track: its filtered box, covariance and score, which
    ``Track.box`` carries), ``id`` = the track id as text, the same in every frame the track lives."""
    out = detections_to_detection3d_array([t.box for t in tracks], header)
    for msg, track in zip(out.detections, tracks):
        msg.id = str(int(track.id))
    return out


def twist_covariance(track) -> np.ndarray:
    """The 6x6 twist covariance of one track (see the module docstring)."""
    out = np.zeros((6, 6))
    out[np.diag_indices(6)] = UNESTIMATED_VARIANCE
    vcov = np.asarray(track.velocity_covariance, dtype=np.float64).reshape(2, 2)
    if np.isfinite(vcov).all():
        out[np.ix_(_VELOCITY_SLOTS, _VELOCITY_SLOTS)] = vcov
    yaw_rate_var = float(getattr(track, "yaw_rate_variance", math.nan))
    if math.isfinite(yaw_rate_var):
        out[_YAW_RATE_SLOT, _YAW_RATE_SLOT] = yaw_rate_var
    return out


def track_twist(track) -> TwistWithCovariance:
    """The track's velocity and yaw rate with their covariance, along the header frame's axes."""
    vx, vy, vz = (float(v) for v in np.asarray(track.velocity, dtype=np.float64).reshape(3))
    twist = Twist(linear=Vector3(x=vx, y=vy, z=vz), angular=Vector3(y=float(track.yaw_rate)))
    return TwistWithCovariance(twist=twist, covariance=twist_covariance(track).reshape(36))


def _set_pose(pose, centre: np.ndarray, rotation_y: float) -> None:
    """``pose`` (a geometry_msgs/Pose, in place) = the box centre and the quaternion of rotation_y
    (detections.detection_pose's values without building new sub-messages)."""
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in centre)
    pose.orientation.y, pose.orientation.w = math.sin(0.5 * rotation_y), math.cos(0.5 * rotation_y)


def _tracked_object(track) -> TrackedObject3D:
    """One track's message. Filled in place: a rosidl constructor builds a default for every sub-message
    even when it is given one, so replacing them would build each twice (measured: 3x the time)."""
    box, out = track.box, TrackedObject3D()
    out.id = str(int(track.id))
    centre, rotation_y = box.center, float(box.rotation_y)
    hypothesis = ObjectHypothesisWithPose()
    hypothesis.hypothesis.class_id, hypothesis.hypothesis.score = str(box.class_name), float(box.score)
    _set_pose(hypothesis.pose.pose, centre, rotation_y)
    hypothesis.pose.covariance = pose_covariance(box).reshape(36)
    out.results.append(hypothesis)
    _set_pose(out.bbox.center, centre, rotation_y)
    h, w, length = (float(v) for v in np.asarray(box.dimensions, dtype=np.float64).reshape(3))
    out.bbox.size.x, out.bbox.size.y, out.bbox.size.z = length, h, w
    twist = out.velocity.twist
    twist.linear.x, twist.linear.y, twist.linear.z = (float(v) for v in np.asarray(track.velocity, np.float64))
    twist.angular.y = float(track.yaw_rate)
    out.velocity.covariance = twist_covariance(track).reshape(36)
    out.age, out.hits, out.misses = int(track.age), int(track.hits), int(track.misses)
    out.coasting, out.existence_score = bool(track.coasting), float(track.score)
    return out


def tracks_to_tracked_objects(tracks: Sequence, header: Header, velocity_over_ground: bool) -> TrackedObject3DArray:
    """One ``TrackedObject3D`` per track, in the image's frame and stamp (conventions above);
    ``velocity_over_ground``: whether the tracker had ego poses (the velocities are absolute)."""
    out = TrackedObject3DArray(header=copy_header(header), velocity_over_ground=bool(velocity_over_ground))
    out.objects = [_tracked_object(track) for track in tracks]
    return out
