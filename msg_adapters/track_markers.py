"""``rtm3d_core.tracking`` Tracks -> rviz ``MarkerArray`` (topic ``track_markers``).

Conventions (they go into the README):

* The array starts with one ``DELETEALL`` (empty namespace: it clears what the topic showed before),
  so a track that ended leaves nothing behind, whatever the lifetime.
* Per track, marker ``id`` = the track id (stable while the track lives), in three namespaces so rviz
  can toggle them: ``"<ns_prefix>/labels"`` a ``TEXT_VIEW_FACING`` ``"<class> <id> <speed> m/s"``
  (e.g. ``"Car 12 7.3 m/s"``, the speed over ground or relative to the camera as the tracks'
  velocities are) ``text_height`` above the filtered box's top face; ``"<ns_prefix>/velocity"`` an
  ``ARROW`` from the box centre to where the velocity takes it in 1 s (left out below
  ``MIN_ARROW_SPEED``: a zero-length arrow draws as a stray head); ``"<ns_prefix>/trails"`` a
  ``LINE_STRIP`` through the track's last filtered centres (``Track.trail``, oldest first; left out
  with fewer than two points or without trails).
* Header = a copy of the image's: the camera optical frame. Colour per class (class_color), as the
  detection markers; ``lifetime`` configurable (0 = until the next array replaces them).
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
from geometry_msgs.msg import Point, Pose, Vector3
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from rtm3d_core.inference.visualize import class_color

from .common import bgr_to_rgba, copy_header, seconds_to_duration

__all__ = ["MIN_ARROW_SPEED", "track_label", "tracks_to_marker_array"]

#: m/s below which a track gets no velocity arrow.
MIN_ARROW_SPEED = 0.1


def track_label(track) -> str:
    """``"<class> <id> <speed:.1f> m/s"``, the text rviz shows above a track."""
    speed = float(np.linalg.norm(np.asarray(track.velocity, dtype=np.float64)))
    return f"{track.class_name} {int(track.id)} {speed:.1f} m/s"


def _point(xyz) -> Point:
    x, y, z = (float(v) for v in xyz)
    return Point(x=x, y=y, z=z)


def _track_markers(track, header: Header, ns_prefix: str, lifetime_s: float, text_height: float,
                   width: float) -> List[Marker]:
    """The label, arrow and trail of one track (the ones it has); no sub-message is shared between them."""
    box = track.box
    h = float(box.dimensions[0])
    lift = np.array([0.0, -0.5 * h, 0.0])  # bottom-face centre -> box centre (y is down)
    centre = np.asarray(box.location, dtype=np.float64) + lift
    bgr = class_color(track.class_name)

    def common():
        return dict(id=int(track.id), action=Marker.ADD, color=bgr_to_rgba(bgr),
                    lifetime=seconds_to_duration(lifetime_s))

    label_at = centre + np.array([0.0, -0.5 * h - float(text_height), 0.0])
    out = [Marker(header=copy_header(header), ns=f"{ns_prefix}/labels", type=Marker.TEXT_VIEW_FACING,
                  pose=Pose(position=_point(label_at)), scale=Vector3(z=float(text_height)), text=track_label(track),
                  **common())]
    velocity = np.asarray(track.velocity, dtype=np.float64).reshape(3)
    if np.linalg.norm(velocity) >= MIN_ARROW_SPEED:
        # ARROW with two points: scale.x = shaft diameter, y = head diameter, z = head length.
        out.append(Marker(header=copy_header(header), ns=f"{ns_prefix}/velocity", type=Marker.ARROW, pose=Pose(),
                          points=[_point(centre), _point(centre + velocity)],
                          scale=Vector3(x=2.0 * width, y=4.0 * width, z=6.0 * width), **common()))
    trail = getattr(track, "trail", None)
    if trail is not None and len(trail) >= 2:
        points = np.asarray(trail, dtype=np.float64) + lift
        out.append(Marker(header=copy_header(header), ns=f"{ns_prefix}/trails", type=Marker.LINE_STRIP, pose=Pose(),
                          points=[Point(x=x, y=y, z=z) for x, y, z in points.tolist()], scale=Vector3(x=width),
                          **common()))
    return out


def tracks_to_marker_array(tracks: Sequence, header: Header, lifetime_s: float = 0.0, ns_prefix: str = "rtm3d_tracks",
                           text_height: float = 0.5, line_width: float = 0.05) -> MarkerArray:
    """rviz markers of the tracks: labels, velocity arrows and trails (conventions in the module docstring)."""
    seconds_to_duration(lifetime_s)  # validate once, before building anything
    out = MarkerArray()
    out.markers.append(Marker(header=copy_header(header), action=Marker.DELETEALL))
    for track in tracks:
        out.markers.extend(_track_markers(track, header, ns_prefix, float(lifetime_s), float(text_height),
                                          float(line_width)))
    return out
