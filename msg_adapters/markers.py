"""``rtm3d_core`` Detections -> ``visualization_msgs/MarkerArray`` for rviz.

Conventions (they go into the README):

* The array starts with one ``DELETEALL`` marker (empty namespace, so it clears every marker
  previously published on the topic); a frame with fewer boxes than the last leaves no stale boxes
  behind, without having to remember the previous frame's ids.
* Per detection ``i`` (in the order given), in namespace ``"<ns_prefix>/<class>"`` (default
  ``"rtm3d/Car"``, ``"rtm3d/Pedestrian"``, ...), so rviz can toggle classes separately:

  - id ``2*i``: a ``LINE_LIST`` with the box's 12 edges (24 points, ``BOX_EDGES`` order, corners from
    ``Detection.corners()``) followed by the two diagonals of the front face (the heading side,
    corners 0-5 and 1-4: 4 more points), the same cross the debug image draws; 28 points in all,
    identity pose, ``scale.x`` = line width in metres;
  - id ``2*i + 1``: a ``TEXT_VIEW_FACING`` with ``"<class> <score:.2f>"`` (e.g. ``"Car 0.87"``),
    placed ``text_height`` above the top face's centre (``-y`` is up in the optical frame).

  Ids are therefore unique within each namespace (they are unique in the whole array) and
  deterministic for a given detection order.
* Header (stamp and ``frame_id``) = a copy of the image's header: the camera optical frame.
* Colour per class from ``rtm3d_core.inference.visualize.class_color`` (BGR 0-255 -> RGBA floats, alpha 1),
  so rviz and the debug image agree.
* ``lifetime`` is configurable (seconds; 0 = until replaced, which the next DELETEALL does anyway).
  A non-zero lifetime makes boxes vanish if the detector stops publishing.
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
from geometry_msgs.msg import Point, Pose, Vector3
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from rtm3d_core.core.detection import Detection, detections_to_boxes
from rtm3d_core.core.geometry import BOX_EDGES, FRONT_FACE
from rtm3d_core.inference.visualize import class_color

from .common import bgr_to_rgba, copy_header, seconds_to_duration

__all__ = ["LINE_LIST_INDICES", "detection_label", "detections_to_marker_array"]

# Corner indices of the LINE_LIST's points, in order: 12 edges, then the front face's two diagonals.
LINE_LIST_INDICES = np.concatenate(
    [BOX_EDGES.reshape(-1), np.array([FRONT_FACE[0], FRONT_FACE[2], FRONT_FACE[1], FRONT_FACE[3]])]
)


def detection_label(detection: Detection) -> str:
    """``"<class> <score>"`` with two decimals, the text shown in rviz and on the debug image."""
    return f"{detection.class_name} {float(detection.score):.2f}"


def _points(xyz: np.ndarray) -> List[Point]:
    return [Point(x=x, y=y, z=z) for x, y, z in xyz.tolist()]


def detections_to_marker_array(
    detections: Sequence[Detection],
    header: Header,
    lifetime_s: float = 0.0,
    ns_prefix: str = "rtm3d",
    line_width: float = 0.05,
    text_height: float = 0.5,
) -> MarkerArray:
    """rviz markers of the detections' 3D boxes and labels (conventions in the module docstring)."""
    seconds_to_duration(lifetime_s)  # validate once, before building anything
    out = MarkerArray()
    clear = Marker(header=copy_header(header), action=Marker.DELETEALL)
    out.markers.append(clear)
    if not detections:
        return out
    # All boxes' corners in one call, then one fancy-index for every line endpoint.
    corners = detections_to_boxes(detections).keypoints()[:, :8]  # [N, 8, 3]
    line_points = corners[:, LINE_LIST_INDICES]  # [N, 28, 3]
    label_at = corners[:, 4:8].mean(axis=1).tolist()  # top faces' centres
    # Every field is passed to the constructor: a rosidl message builds a default for each field it
    # is not given (a Marker has eight sub-messages), which was half of this function's time.
    for i, det in enumerate(detections):
        ns = f"{ns_prefix}/{det.class_name}"
        color = class_color(det.class_name)
        out.markers.append(Marker(
            header=copy_header(header), ns=ns, id=2 * i, type=Marker.LINE_LIST, action=Marker.ADD,
            pose=Pose(), scale=Vector3(x=float(line_width)), color=bgr_to_rgba(color),
            lifetime=seconds_to_duration(lifetime_s), points=_points(line_points[i])))
        x, y, z = label_at[i]
        out.markers.append(Marker(
            header=copy_header(header), ns=ns, id=2 * i + 1, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD,
            pose=Pose(position=Point(x=x, y=y - float(text_height), z=z)), scale=Vector3(z=float(text_height)),
            color=bgr_to_rgba(color), lifetime=seconds_to_duration(lifetime_s), text=detection_label(det)))
    return out
