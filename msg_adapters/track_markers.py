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

from typing import List, Sequence, Tuple

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from rtm3d_core.inference.visualize import class_color

from .common import copy_header, seconds_to_duration

__all__ = ["MIN_ARROW_SPEED", "track_label", "tracks_to_marker_array"]

#: m/s below which a track gets no velocity arrow.
MIN_ARROW_SPEED = 0.1


def track_label(track) -> str:
    """``"<class> <id> <speed:.1f> m/s"``, the text rviz shows above a track."""
    speed = float(np.linalg.norm(np.asarray(track.velocity, dtype=np.float64)))
    return f"{track.class_name} {int(track.id)} {speed:.1f} m/s"


def _points(xyz: np.ndarray) -> List[Point]:
    return [Point(x=x, y=y, z=z) for x, y, z in np.asarray(xyz, dtype=np.float64).reshape(-1, 3).tolist()]


def _marker(header: Header, ns: str, marker_id: int, kind: int, rgba: Tuple[float, float, float], lifetime) -> Marker:
    """A Marker filled in place (a rosidl constructor builds a default for every sub-message even when it is
    given one: a Marker has eight, and replacing them doubled this module's time)."""
    m = Marker()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = header.stamp.sec, header.stamp.nanosec, \
        header.frame_id
    m.ns, m.id, m.type, m.action = ns, marker_id, kind, Marker.ADD
    m.color.r, m.color.g, m.color.b, m.color.a = rgba[0], rgba[1], rgba[2], 1.0
    m.lifetime.sec, m.lifetime.nanosec = lifetime.sec, lifetime.nanosec
    return m


def _track_markers(track, header: Header, ns_prefix: str, lifetime, text_height: float, width: float) -> List[Marker]:
    """The label, arrow and trail of one track (the ones it has); no sub-message is shared between them."""
    box, track_id = track.box, int(track.id)
    h = float(box.dimensions[0])
    lift = np.array([0.0, -0.5 * h, 0.0])  # bottom-face centre -> box centre (y is down)
    centre = np.asarray(box.location, dtype=np.float64) + lift
    b, g, r = (float(c) / 255.0 for c in class_color(track.class_name))
    label = _marker(header, f"{ns_prefix}/labels", track_id, Marker.TEXT_VIEW_FACING, (r, g, b), lifetime)
    position = label.pose.position
    position.x, position.y, position.z = float(centre[0]), float(centre[1] - 0.5 * h - text_height), float(centre[2])
    label.scale.z, label.text = text_height, track_label(track)
    out = [label]
    velocity = np.asarray(track.velocity, dtype=np.float64).reshape(3)
    if np.linalg.norm(velocity) >= MIN_ARROW_SPEED:
        arrow = _marker(header, f"{ns_prefix}/velocity", track_id, Marker.ARROW, (r, g, b), lifetime)
        arrow.points = _points(np.stack([centre, centre + velocity]))
        # ARROW with two points: scale.x = shaft diameter, y = head diameter, z = head length.
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 2.0 * width, 4.0 * width, 6.0 * width
        out.append(arrow)
    trail = getattr(track, "trail", None)
    if trail is not None and len(trail) >= 2:
        line = _marker(header, f"{ns_prefix}/trails", track_id, Marker.LINE_STRIP, (r, g, b), lifetime)
        line.points = _points(np.asarray(trail, dtype=np.float64) + lift)
        line.scale.x = width
        out.append(line)
    return out


def tracks_to_marker_array(tracks: Sequence, header: Header, lifetime_s: float = 0.0, ns_prefix: str = "rtm3d_tracks",
                           text_height: float = 0.5, line_width: float = 0.05) -> MarkerArray:
    """rviz markers of the tracks: labels, velocity arrows and trails (conventions in the module docstring)."""
    lifetime = seconds_to_duration(lifetime_s)  # validated once, before building anything; copied per marker
    out = MarkerArray()
    out.markers.append(Marker(header=copy_header(header), action=Marker.DELETEALL))
    for track in tracks:
        out.markers.extend(_track_markers(track, header, ns_prefix, lifetime, float(text_height), float(line_width)))
    return out
